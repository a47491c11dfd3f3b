"""Helpers for the GCS flight tests: a real `mockpx4` process on free loopback ports, the
GCS over real UDP MAVLink (MAVSDK 4) and real Zenoh, and a short figure-eight."""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# A short figure-eight (about 8 s per trial) that still shows the lag ILC removes; everything
# else is the shipped defaults.
SHORT = {
    "trajectory.scale": 0.8,
    "trajectory.omega": 1.2,
    "trajectory.spline_time": 1.5,
    "gate.timeout": 20.0,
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


@contextlib.asynccontextmanager
async def flying(tmp_path, n_trials: int, **overrides):
    """A connected `gcs fly --sim` campaign on the short figure-eight (the mock's log in
    `tmp_path / "mockpx4.log"`), shut down (landed unless a pilot has control) on exit."""
    from gcs.runner import FlyOptions, open_campaign

    opts = FlyOptions(
        sim=True,
        trials=n_trials,
        out=str(tmp_path / "sessions"),
        overrides=short_overrides(**overrides),
        sim_log=str(tmp_path / "mockpx4.log"),
    )
    async with open_campaign(opts) as campaign:
        await campaign.connect()
        yield campaign


def phases(campaign) -> list[str]:
    return [e.data["phase"] for e in campaign.events.history if e.kind == "phase"]


def mock_mavlink_port(log_path: Path, timeout: float = 5.0) -> int:
    """The UDP port the mock's MAVLink socket is bound to (from its start-up log line)."""
    deadline = time.monotonic() + timeout
    while True:
        text = Path(log_path).read_text(errors="replace") if Path(log_path).exists() else ""
        m = re.search(r"MAVLink from udp [\d.]+:(\d+) to", text)
        if m:
            return int(m.group(1))
        if time.monotonic() > deadline:
            raise AssertionError(f"no 'MAVLink from udp' line in {log_path}")
        time.sleep(0.05)


def send_set_mode(port: int, main_mode: int, sub_mode: int = 0) -> None:
    """A second ground station (sysid 200) on its own UDP socket sends MAV_CMD_DO_SET_MODE with
    a PX4 custom mode (e.g. main 3 = POSCTL) to the autopilot at 127.0.0.1:`port`, as a pilot's
    ground station or RC switch would change the mode under the GCS's feet."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    enc = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    msg = enc.command_long_encode(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main_mode), float(sub_mode),
        0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(msg.pack(enc), ("127.0.0.1", port))


@contextlib.asynccontextmanager
async def standalone_mock(tmp_path, **sim):
    """A `mockpx4` process that outlives single `gcs` commands (as a real vehicle does), with
    the `[sim]` values `sim` (e.g. profile="fresh"); yields the path of a GCS config file
    pointing at it (plus the short trajectory)."""
    import tomli_w

    from gcs.simproc import SimProcess

    proc = SimProcess(sim, log_path=tmp_path / "mockpx4.log")
    ep = await proc.start()
    doc: dict = {
        "vehicle": {"url": ep.mavlink_url},
        "mocap": {"endpoints": [ep.zenoh_endpoint], "key": ep.mocap_key},
        "session": {"root": str(tmp_path / "sessions")},
    }
    for key, value in SHORT.items():
        table, name = key.split(".")
        doc.setdefault(table, {})[name] = value
    path = tmp_path / "gcs.toml"
    path.write_text(tomli_w.dumps(doc))
    try:
        yield path
    finally:
        await proc.stop()


async def run_gcs_async(*args: str, timeout: float = 120.0, stdin: str = ""):
    """`python -m gcs ARGS` without blocking the event loop: (returncode, stdout, stderr)."""
    import asyncio

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = await asyncio.create_subprocess_exec(
        *gcs_cmd(*args), cwd=REPO, env=env, stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    try:
        out, err = await asyncio.wait_for(proc.communicate(stdin.encode()), timeout)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise
    return proc.returncode, out.decode(errors="replace"), err.decode(errors="replace")


def table_row(text: str, item: str) -> list[str]:
    """The cells of the row of `gcs px4 check`'s table whose item is `item` (split on 2+
    spaces)."""
    for line in text.splitlines():
        if line.startswith(item + " "):
            return re.split(r"\s{2,}", line.strip())
    raise AssertionError(f"no row {item!r} in:\n{text}")
