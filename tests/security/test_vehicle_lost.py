"""The vehicle's process killed, or stopped for a while, in the middle of `gcs fly --sim`: one
clear line and a documented exit code, never a traceback, every completed trial kept."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.exits import Exit

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
SHORT = [
    "--set", "trajectory.scale=0.8", "--set", "trajectory.omega=1.2",
    "--set", "trajectory.spline_time=1.5", "--set", "gate.fit_s=0",  # no hover measurement
]  # fmt: skip


def start_fly(out: Path, trials: int, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "gcs", "fly", "--sim", "--trials", str(trials), "--out",
         str(out), *SHORT, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        cwd=REPO, env=env,
    )  # fmt: skip


def mock_of(proc: subprocess.Popen) -> int:
    """The pid of the simulated vehicle this `gcs` process started (its child mockpx4)."""
    for _ in range(100):
        kids = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        for pid in kids:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
            if b"mockpx4" in cmd:
                return int(pid)
        time.sleep(0.1)
    raise AssertionError("no mockpx4 child found")


def wait_line(proc: subprocess.Popen, prefix: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"gcs ended before a line {prefix!r}")
        if line.startswith(prefix):
            return
    raise AssertionError(f"no line {prefix!r} within {timeout} s")


@pytest.mark.timeout(200)
def test_the_vehicle_killed_mid_flight_is_one_line_exit_1_and_the_trials_kept(tmp_path) -> None:
    proc = start_fly(tmp_path, 3, "--set", "safety.link_wait_s=3")  # 3 s, not 30, for the test
    try:
        mock = mock_of(proc)
        wait_line(proc, "j=0", 120)
        time.sleep(3.0)  # into trial 1
        os.kill(mock, signal.SIGKILL)
        out, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in out + err, err
    assert proc.returncode == Exit.FAILED, err
    assert "vehicle lost" in err, err
    session = next(p for p in tmp_path.iterdir() if p.is_dir())
    summary = json.loads((session / "summary.json").read_text())
    rows = [(t["j"], t["status"].split(":")[0]) for t in summary["trials"]]
    assert rows[0] == (0, "ok"), rows  # the completed trial is kept
    assert all(status == "aborted" for _, status in rows[1:]), rows


@pytest.mark.timeout(240)
def test_the_vehicle_stopped_for_a_while_is_landed_once_it_answers_again(tmp_path) -> None:
    """Stopped for 4 s (SIGSTOP, SIGCONT): mocap and the link are lost; the GCS commands Land,
    waits for the link and lands the vehicle once it answers; the aborted trial is not learned
    (exit 3), the completed one kept."""
    proc = start_fly(tmp_path, 2)
    try:
        mock = mock_of(proc)
        wait_line(proc, "j=0", 120)
        time.sleep(3.0)
        os.kill(mock, signal.SIGSTOP)
        time.sleep(4.0)
        os.kill(mock, signal.SIGCONT)
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in out + err, err
    assert proc.returncode == Exit.NOT_LEARNED, err
    assert "link lost" in err and "vehicle lost" not in err, err
    session = next(p for p in tmp_path.iterdir() if p.is_dir())
    events = [json.loads(x) for x in (session / "events.jsonl").read_text().splitlines()]
    assert "landed and disarmed" in [e["message"] for e in events]
