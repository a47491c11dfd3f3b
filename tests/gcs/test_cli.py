"""`gcs fly` and `gcs config show` as a user runs them (subprocesses). The SIGINT/resume test
flies against a real `mockpx4` (slow, about a minute); the configuration tests are fast."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest
from fly_helpers import (
    REPO,
    gcs_cmd,
    only_session,
    read_summary,
    run_gcs,
    set_args,
    short_overrides,
)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("args", "key"),
    [
        (["--set", "learner.sigma=-1"], "learner.sigma"),
        (["--set", 'gate.radius="wide"'], "gate.radius"),
        (["--set", 'trajectory.axes="xyz"'], "trajectory.axes"),
        (["--set", "safety.unknown_key=1"], "safety.unknown_key"),
        (["--set", "trajectory.scale=5.0"], "trajectory.scale"),  # leaves the geofence
    ],
)
def test_bad_config_values_are_rejected_naming_the_key(tmp_path, args, key):
    t0 = time.monotonic()
    proc = run_gcs("fly", "--sim", "--out", str(tmp_path), *args, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert key in proc.stderr
    assert time.monotonic() - t0 < 30
    assert not any(tmp_path.iterdir()), "nothing may be created for a bad configuration"


@pytest.mark.timeout(60)
def test_bad_config_file_is_rejected_naming_the_key(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[geofence]\nmargin = 0.3\nmax_step = -0.1\n")
    proc = run_gcs("fly", "--config", str(cfg), "--out", str(tmp_path / "s"), timeout=60)
    assert proc.returncode == 2
    assert "geofence.max_step" in proc.stderr
    proc = run_gcs("config", "show", "--config", str(cfg), timeout=60)
    assert proc.returncode == 2 and "geofence.max_step" in proc.stderr


@pytest.mark.timeout(60)
def test_config_show_prints_the_effective_configuration(tmp_path):
    import tomllib

    cfg = tmp_path / "c.toml"
    cfg.write_text("[learner]\nsigma = 0.25\n")
    proc = run_gcs("config", "show", "--config", str(cfg), "--set", "gate.dwell=0.5")
    assert proc.returncode == 0, proc.stderr
    doc = tomllib.loads(proc.stdout)
    assert doc["learner"]["sigma"] == 0.25
    assert doc["gate"]["dwell"] == 0.5
    assert doc["vehicle"]["url"] == "udpin://127.0.0.1:14540"


def _wait_for_line(proc: subprocess.Popen, prefix: str, timeout: float) -> list[str]:
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith(prefix):
            return lines
    raise AssertionError(f"no line starting with {prefix!r} in {lines}")


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_sigint_mid_trial_lands_keeps_trials_and_resume_continues(tmp_path):
    out = tmp_path / "sessions"
    args = ["fly", "--sim", "--trials", "3", "--out", str(out), *set_args(short_overrides())]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        gcs_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
        env=env,
    )  # fmt: skip
    try:
        _wait_for_line(proc, "j=0", 120)
        time.sleep(4.0)  # gate (>= 1 s dwell) and a few seconds into trial 1
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    session = only_session(out)
    summary = read_summary(session)
    assert [t["j"] for t in summary["trials"]] == [0]
    events = [json.loads(x) for x in (session / "events.jsonl").read_text().splitlines()]
    messages = [e.get("message", "") for e in events]
    assert any(e["kind"] == "partial" for e in events), "the interrupted trial is kept"
    assert any("interrupted" in m for m in messages)
    assert "landed and disarmed" in messages
    assert "disarmed" in messages

    proc2 = run_gcs("fly", "--sim", "--trials", "2", "--resume", str(session), timeout=150)
    assert proc2.returncode == 0, proc2.stderr
    summary = read_summary(session)
    assert [t["j"] for t in summary["trials"]] == [0, 1]
    assert all(t["status"] == "ok" for t in summary["trials"])
    # resumed learner: j=1 is flown with U_1 learned from trial 0, so the error falls
    assert summary["trials"][1]["ratio"] < 0.6
    assert "j=1" in proc2.stdout and "j=0 " not in proc2.stdout.split("\n\n")[0]
