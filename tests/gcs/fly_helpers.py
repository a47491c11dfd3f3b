"""Helpers for the GCS flight tests: a real `mockpx4` process on free loopback ports, the
GCS over real UDP MAVLink (MAVSDK 4) and real Zenoh, and a short figure-eight."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# A short figure-eight (about 8 s per trial) that still shows the lag ILC removes.
SHORT = {
    "trajectory.scale": 0.8,
    "trajectory.omega": 1.2,
    "trajectory.spline_time": 1.5,
    "vehicle.takeoff_altitude": 1.5,
    "gate.timeout": 20.0,
    # the tuned learner defaults (see the README), pinned so these tests do not move with them
    "learner.w_du": 0.1,
    "learner.first_equality": True,
    "geofence.max_step": 0.25,
    # a shared, loaded test machine stalls the mock's mocap now and then for ~0.25 s
    "mocap.max_age_s": 0.5,
}


def short_overrides(**extra) -> dict:
    out = dict(SHORT)
    out.update(extra)
    return out


def set_args(overrides: dict) -> list[str]:
    """`--set KEY=VALUE` arguments (TOML values) for `gcs fly`."""
    args = []
    for key, value in overrides.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    return args


def gcs_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs", *args]


def run_gcs(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        gcs_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env
    )


def read_summary(session_dir: Path) -> dict:
    return json.loads((Path(session_dir) / "summary.json").read_text())


def only_session(root: Path) -> Path:
    dirs = [p for p in Path(root).iterdir() if p.is_dir()]
    assert len(dirs) == 1, f"expected one session folder in {root}, found {dirs}"
    return dirs[0]
