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

# A short figure-eight (about 8 s per trial) that still shows the lag ILC removes, and no hover
# measurement before the first trial (gate.fit_s 0: the mock holds its hover to millimetres;
# the measurement has its own tests, tests/mission/test_hover_fit.py and the conformance
# flights); everything else is the shipped defaults.
SHORT = {
    "trajectory.scale": 0.8,
    "trajectory.omega": 1.2,
    "trajectory.spline_time": 1.5,
    "gate.timeout": 20.0,
    "gate.fit_s": 0.0,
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


@contextlib.asynccontextmanager
async def relayed_mock(tmp_path, sim: dict | None = None, **overrides):
    """A `mockpx4` on the short figure-eight (with the `[sim]` values `sim`) and a
    `MavlinkRelay` between it and the GCS: yields (relay, the GCS's configuration pointing
    through it, with `overrides`)."""
    from gcs.simproc import SimProcess, free_udp_port
    from mission.config import config_to_dict, load_config

    sim_keys = {f"sim.{k}": v for k, v in (sim or {}).items()}
    cfg0 = load_config(None, {**SHORT, **sim_keys})
    async with SimProcess(config_to_dict(cfg0)["sim"], log_path=tmp_path / "mock.log") as ep:
        gcs_port = free_udp_port()
        relay = MavlinkRelay(int(ep.mavlink_url.rsplit(":", 1)[1]), gcs_port)
        await relay.start()
        try:
            yield relay, load_config(None, {
                **SHORT, "vehicle.url": f"udpin://127.0.0.1:{gcs_port}",
                "mocap.endpoints": [ep.zenoh_endpoint], "mocap.key": ep.mocap_key, **overrides,
            })  # fmt: skip
        finally:
            relay.close()


class MavlinkRelay:
    """A transparent UDP relay in front of the mock, on its side of the loopback (what the
    vehicle receives is what passes here): the mock sends to `mock_port` (bound here), which
    forwards to the GCS at `gcs_port`; the GCS's datagrams go back to the mock. `arrivals[name]`
    are the arrival times (monotonic s) of each MAVLink message type from the GCS. `rewrite`,
    when set, replaces each of the mock's datagrams on its way to the GCS (a man in the middle,
    or a forger sending from the autopilot's own address); `drop(msg)`, when set, drops each of
    the GCS's datagrams holding a message it is true for (a lossy or hostile path)."""

    def __init__(self, mock_port: int, gcs_port: int):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        self.mock_port, self.gcs = mock_port, ("127.0.0.1", gcs_port)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mock_addr = None
        self.arrivals: dict[str, list[float]] = {}
        self.rewrite = None  # Callable[[bytes], bytes] | None
        self.drop = None  # Callable[[MAVLink_message], bool] | None
        self.dropped: list[str] = []  # the types of the messages dropped
        self.transport = None

    async def start(self) -> None:
        import asyncio

        relay = self

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr) -> None:
                relay._on(data, addr)

        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            Proto, local_addr=("127.0.0.1", self.mock_port)
        )

    def _on(self, data: bytes, addr) -> None:
        if addr == self.gcs:
            now = time.monotonic()
            msgs = self.parser.parse_buffer(data) or []
            for msg in msgs:
                self.arrivals.setdefault(msg.get_type(), []).append(now)
            if self.drop is not None and any(self.drop(m) for m in msgs):
                self.dropped += [m.get_type() for m in msgs]
                return
            if self.mock_addr is not None:
                self.transport.sendto(data, self.mock_addr)
        else:
            self.mock_addr = addr
            self.transport.sendto(data if self.rewrite is None else self.rewrite(data), self.gcs)

    def rate(self, name: str, t0: float, t1: float) -> float:
        """Messages `name` per second that arrived in [t0, t1]."""
        n = sum(1 for t in self.arrivals.get(name, ()) if t0 <= t <= t1)
        return n / (t1 - t0)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
