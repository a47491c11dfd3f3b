"""Every documented exit code (`gcs.exits.Exit`, the README's "Exit codes") walked by a real
command that ends with it, and every `gcs` command given bad input: one line, the documented
code, never a traceback. The two flights (a trial not learned, Ctrl-C) fly the simulated
vehicle for a few seconds each."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.exits import Exit, exit_table

REPO = Path(__file__).resolve().parents[2]
SHORT = [
    "--set", "trajectory.scale=0.8", "--set", "trajectory.omega=1.2",
    "--set", "trajectory.spline_time=1.5", "--set", "gate.fit_s=0",  # no hover measurement
]  # fmt: skip


def gcs(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], capture_output=True, text=True, timeout=timeout,
        cwd=REPO, env=env, stdin=subprocess.DEVNULL,
    )  # fmt: skip


def clean(proc: subprocess.CompletedProcess) -> str:
    """The output, checked to hold no traceback."""
    out = proc.stdout + proc.stderr
    assert "Traceback" not in out, out
    return out


def test_the_readme_lists_every_exit_code() -> None:
    readme = (REPO / "README.md").read_text()
    m = re.search(r"<!-- exit-codes -->\n(.*?)\n<!-- /exit-codes -->", readme, re.S)
    assert m, "README.md has no <!-- exit-codes --> table"
    assert m.group(1).strip() == exit_table()


def test_ok_and_bad_input(tmp_path) -> None:
    proc = gcs("config", "show")
    assert proc.returncode == Exit.OK and "[vehicle]" in clean(proc)
    proc = gcs("fly", "--sim", "--out", str(tmp_path), "--set", "gate.radius=-1")
    assert proc.returncode == Exit.BAD_INPUT and "gate.radius" in clean(proc)
    assert not any(tmp_path.iterdir())


def test_failed_when_the_vehicle_cannot_be_reached() -> None:
    """No mocap router and no autopilot at the configured addresses: one line, exit 1."""
    proc = gcs(
        "px4", "check", "--set", 'vehicle.url="udpin://127.0.0.1:45999"',
        "--set", "vehicle.connect_timeout=1", "--set", 'mocap.endpoints=["tcp/127.0.0.1:45998"]',
    )  # fmt: skip
    out = clean(proc)
    assert proc.returncode == Exit.FAILED, out
    assert len([line for line in proc.stderr.splitlines() if line.strip()]) <= 3, out


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_not_ready_when_the_vehicle_is_fresh_out_of_the_box() -> None:
    """`gcs px4 check` on the simulated PX4 with PX4's defaults: the table says what to change,
    exit 4."""
    proc = gcs("px4", "check", "--sim", "--set", 'sim.profile="fresh"', timeout=110)
    out = clean(proc)
    assert proc.returncode == Exit.NOT_READY, out
    assert "NOT READY" in out and "EKF2_EV_CTRL" in out


def test_bad_input_when_the_session_root_cannot_be_written(tmp_path) -> None:
    """No write access for the session (a root under a file): exit 2 before anything flies."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    proc = gcs("fly", "--sim", "--out", str(blocker / "sessions"))
    out = clean(proc)
    assert proc.returncode == Exit.BAD_INPUT and "session root" in out, out


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_not_learned_when_a_trial_ends_aborted(tmp_path) -> None:
    """A gate that can never pass: the trial times out, returns to the start, is not flown
    again; the campaign ends landed with exit 3 and the reason in the table. No hover
    measurement (SHORT's gate.fit_s 0): it would widen the gate to the measured hover."""
    proc = gcs("fly", "--sim", "--trials", "1", "--out", str(tmp_path), *SHORT,
               "--set", "gate.radius=0.0001", "--set", "gate.timeout=2", timeout=170)  # fmt: skip
    out = clean(proc)
    assert proc.returncode == Exit.NOT_LEARNED, out
    assert "aborted: gate timeout" in out


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_interrupted_exits_130(tmp_path) -> None:
    """Ctrl-C as the campaign starts (a Ctrl-C in flight, landed, is `tests/gcs/test_cli.py`)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "fly", "--sim", "--trials", "2", "--out", str(tmp_path),
         *SHORT], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # interrupted once the simulator is up
            line = proc.stdout.readline()
            if not line or line.startswith("session:"):
                break
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in out + err, err
    assert proc.returncode == Exit.INTERRUPTED, err


BAD_INPUT = [
    ("fly", "--set", "gate.radius=-1"),
    ("fly", "--resume", "/nonexistent/session"),
    ("fly", "--config", "/nonexistent.toml"),
    ("tui", "--set", "learner.sigma=-1"),
    ("config", "show", "--set", "nope.key=1"),
    ("identify", "--from", "/nonexistent", "--out", "/nonexistent/model.toml"),
    ("report", "/nonexistent/session"),
    ("export", "/nonexistent/session", "--mcap", "/nonexistent/x.mcap"),
    ("study", "--out", "/nonexistent/study", "--set", "nope=1"),
    ("mocap", "echo", "--set", 'mocap.format="nope"'),
    ("px4", "check", "--set", "safety.max_speed=-3"),
    ("px4", "setup", "--set", 'vehicle.url="nope"'),
    ("px4", "restore", "/nonexistent/backup.json"),
    ("px4", "logs", "/nonexistent/session"),
]


@pytest.mark.parametrize("args", BAD_INPUT, ids=lambda a: " ".join(a[:2]))
def test_every_command_refuses_bad_input_without_a_traceback(args) -> None:
    proc = gcs(*args, timeout=60)
    out = clean(proc)
    assert proc.returncode in (Exit.BAD_INPUT, Exit.FAILED), out
    assert proc.stderr.strip(), "the refusal is said"
