"""Start mockpx4 as a subprocess on free ports and talk to it with MAVSDK 4 and Zenoh."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mocap import MocapAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mocap import (
    AngleBody,
    AngularVelocityBody,
    Covariance,
    Odometry,
    PositionBody,
    Quaternion,
    SpeedBody,
    VisionPositionEstimate,
)

from gcs.link.forwarding import euler_321
from tools.mockpx4.mocap import decode_pose_stamped
from tools.sim import enu_to_ned, q_enu_flu_to_ned_frd

REPO = Path(__file__).resolve().parents[2]
READY = re.compile(r"^mockpx4 ready mavlink=(\S+):(\d+) zenoh=(\S+) key=(\S+)$")
BOUND = re.compile(r"MAVLink from udp (\S+):(\d+) to")


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free loopback port (UDP by default, TCP with SOCK_STREAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class MockProcess:
    """A running mockpx4: its ports, key, and the lines it logged."""

    proc: subprocess.Popen
    udp_port: int
    zenoh_endpoint: str
    key: str
    ready: str
    stderr: list[str] = field(default_factory=list)

    def bound_addr(self, timeout: float = 5.0) -> tuple[str, int]:
        """The UDP address mockpx4 sends from (read from its log)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in list(self.stderr):
                m = BOUND.search(line)
                if m:
                    return m.group(1), int(m.group(2))
            time.sleep(0.05)
        raise AssertionError("mockpx4 did not log its bound UDP address")

    def log_text(self) -> str:
        """Everything logged so far."""
        return "".join(self.stderr)


def start_mock(
    tmp_path: Path,
    config: str = "",
    faults: tuple[str, ...] = (),
    seed: int = 1,
    extra: tuple[str, ...] = (),
    timeout: float = 30.0,
    profile: str = "lab",
) -> MockProcess:
    """Start ``python -m tools.mockpx4 --profile PROFILE`` on free ports and wait for its ready
    line."""
    udp = free_port()
    zport = free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zport}"
    key = f"test/mocap{udp}/pose"
    args = [
        sys.executable,
        "-m",
        "tools.mockpx4",
        "--mavlink-out",
        f"127.0.0.1:{udp}",
        "--zenoh-listen",
        endpoint,
        "--mocap-key",
        key,
        "--seed",
        str(seed),
        "--exit-with-parent",
        "--profile",
        profile,
        *extra,
    ]
    if config:
        path = tmp_path / f"mock{udp}.toml"
        path.write_text(config)
        args += ["--config", str(path)]
    for f in faults:
        args += ["--fault", f]
    proc = subprocess.Popen(
        args,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    mp = MockProcess(proc, udp, endpoint, key, "")
    threading.Thread(
        target=lambda: mp.stderr.extend(iter(proc.stderr.readline, "")), daemon=True
    ).start()
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    if not lines or not READY.match(lines[0].strip()):
        proc.kill()
        raise AssertionError(f"no ready line from mockpx4: {lines!r}\n{mp.log_text()}")
    mp.ready = lines[0].strip()
    return mp


def stop_mock(mp: MockProcess, timeout: float = 10.0) -> int:
    """SIGTERM and wait; returns the exit code."""
    if mp.proc.poll() is None:
        mp.proc.send_signal(signal.SIGTERM)
    try:
        return mp.proc.wait(timeout)
    except subprocess.TimeoutExpired:
        mp.proc.kill()
        mp.proc.wait()
        raise AssertionError("mockpx4 did not stop on SIGTERM") from None


def zenoh_session(endpoint: str) -> zenoh.Session:
    """A client-side peer session connecting to ``endpoint``, multicast scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


@dataclass
class MocapLog:
    """Mocap poses as received: wall time [s monotonic], stamp [s], NED pos (3,), q NED/FRD."""

    t: list[float] = field(default_factory=list)
    stamp: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    frames: set[str] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, payload: bytes) -> None:
        stamp, p_enu, q_enu, frame = decode_pose_stamped(payload)
        with self.lock:
            self.t.append(time.monotonic())
            self.stamp.append(stamp)
            self.pos.append(enu_to_ned(p_enu))
            self.q.append(q_enu_flu_to_ned_frd(q_enu))
            self.frames.add(frame)

    def latest(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        with self.lock:
            return (self.t[-1], self.pos[-1], self.q[-1]) if self.t else None

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            return np.array(self.t), np.array(self.pos)


def frd_odometry(p: np.ndarray, q: np.ndarray) -> Odometry:
    """ODOMETRY (LOCAL_FRD, VISION) of a pose: position (3,) [m], quaternion (4,) w-first."""
    nan = [math.nan]
    return Odometry(
        time_usec=0,
        frame_id=Odometry.MavFrame.LOCAL_FRD,
        position_body=PositionBody(float(p[0]), float(p[1]), float(p[2])),
        q=Quaternion(*(float(v) for v in q)),
        speed_body=SpeedBody(math.nan, math.nan, math.nan),
        angular_velocity_body=AngularVelocityBody(math.nan, math.nan, math.nan),
        pose_covariance=Covariance(nan),
        velocity_covariance=Covariance(nan),
        reset_counter=0,
        estimator_type=Odometry.MavEstimatorType.VISION,
    )


class Vehicle:
    """MAVSDK 4 plugins on one system, plus a Zenoh mocap subscriber. ``frd`` forwards the
    mocap pose as ODOMETRY in LOCAL_FRD (a frame not aligned with north, which EKF2 rotates
    into its heading when it does not fuse the vision yaw) instead of
    VISION_POSITION_ESTIMATE."""

    def __init__(self, mp: MockProcess, frd: bool = False) -> None:
        self.mp = mp
        self.mocap = MocapLog()
        self.forward_vision = True
        self.frd = frd

    @contextlib.asynccontextmanager
    async def connect(self) -> AsyncIterator[Vehicle]:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        session = zenoh_session(self.mp.zenoh_endpoint)
        sub = session.declare_subscriber(
            self.mp.key, lambda s: self.mocap.add(s.payload.to_bytes())
        )
        self.session = session
        try:
            async with Mavsdk(cfg) as m:
                await m.add_any_connection(f"udpin://127.0.0.1:{self.mp.udp_port}")
                system = await m.first_autopilot(timeout_s=15)
                assert system is not None, "no autopilot"
                self.action = ActionAsync(system)
                self.offboard = OffboardAsync(system)
                self.telemetry = TelemetryAsync(system)
                self.param = ParamAsync(system)
                self.vision = MocapAsync(system)
                self.direct = MavlinkDirectAsync(system)
                task = asyncio.create_task(self._forward())
                try:
                    yield self
                finally:
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await task
        finally:
            sub.undeclare()
            session.close()

    async def set_origin(
        self, lat: float = 47.397742, lon: float = 8.545594, alt: float = 488.0
    ) -> None:
        """SET_GPS_GLOBAL_ORIGIN (as a GCS does for a GPS-free vehicle), lat/lon deg, alt m."""
        fields = {
            "target_system": 1,
            "latitude": round(lat * 1e7),
            "longitude": round(lon * 1e7),
            "altitude": round(alt * 1000),
            "time_usec": 0,
        }
        msg = MavlinkMessage(
            message_name="SET_GPS_GLOBAL_ORIGIN",
            target_system_id=1,
            target_component_id=1,
            fields_json=json.dumps(fields),
        )
        await self.direct.send_message(msg)

    async def messages(self, name: str, seconds: float) -> list[dict]:
        """Every ``name`` message received for ``seconds`` [s], as field dicts."""
        out: list[dict] = []

        async def collect():
            async for m in self.direct.subscribe_message(name):
                out.append(json.loads(m.fields_json))

        task = asyncio.create_task(collect())
        await asyncio.sleep(seconds)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        return out

    def status_texts(self) -> list[str]:
        """STATUSTEXTs received since ``collect_status_texts``."""
        return list(self._texts)

    def collect_status_texts(self) -> None:
        """Start recording STATUSTEXTs (``status_texts``)."""
        self._texts: list[str] = []

        async def run():
            async for st in self.telemetry.subscribe_status_text():
                self._texts.append(st.text)

        self._text_task = asyncio.create_task(run())

    def control(self, command: dict) -> None:
        """Send a JSON command on the control key (sibling of the mocap key)."""
        key = self.mp.key.rsplit("/", 1)[0] + "/control"
        self.session.put(key, json.dumps(command))

    async def _forward(self) -> None:
        """Forward fresh mocap poses as VISION_POSITION_ESTIMATE (a NED pose, which aligns
        EKF2's heading) at ~50 Hz, as the GCS does (`gcs.link.forwarding`)."""
        nan = [math.nan]
        last = None
        while True:
            await asyncio.sleep(0.02)
            sample = self.mocap.latest()
            if not self.forward_vision or sample is None or sample[0] == last:
                continue
            last = sample[0]
            _, p, q = sample
            if self.frd:
                with contextlib.suppress(Exception):
                    await self.vision.set_odometry(frd_odometry(p, q))
                continue
            roll, pitch, yaw = euler_321(np.asarray(q, dtype=float))
            vpe = VisionPositionEstimate(
                time_usec=0,
                position_body=PositionBody(float(p[0]), float(p[1]), float(p[2])),
                angle_body=AngleBody(roll, pitch, yaw),
                pose_covariance=Covariance(nan),
                reset_counter=0,
            )
            with contextlib.suppress(Exception):
                await self.vision.set_vision_position_estimate(vpe)

    async def wait_for(
        self, stream: Callable[[], AsyncIterator], pred: Callable, timeout: float, what: str
    ):
        """The first item of ``stream()`` for which ``pred`` is true, within ``timeout`` s."""

        async def run():
            async for item in stream():
                if pred(item):
                    return item
            return None

        try:
            return await asyncio.wait_for(run(), timeout)
        except TimeoutError:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None

    async def wait_mode(self, mode, timeout: float = 10.0):
        return await self.wait_for(
            self.telemetry.subscribe_flight_mode,
            lambda m: m == mode,
            timeout,
            f"flight mode {mode.name}",
        )

    async def wait_armed(self, armed: bool, timeout: float = 10.0):
        return await self.wait_for(
            self.telemetry.subscribe_armed, lambda a: a == armed, timeout, f"armed={armed}"
        )

    async def wait_health(self, timeout: float = 15.0):
        return await self.wait_for(
            self.telemetry.subscribe_health,
            lambda h: h.is_local_position_ok and h.is_armable and h.is_home_position_ok,
            timeout,
            "health: local position, home position, armable",
        )

    async def ready_to_arm(self, timeout: float = 15.0):
        """Set the EKF origin (no GPS indoors) and wait until PX4 says it can arm in Hold."""
        await self.wait_for(
            self.telemetry.subscribe_position_velocity_ned,
            lambda _: True,
            timeout,
            "a local position",
        )
        await self.set_origin()
        return await self.wait_health(timeout)

    async def position(self):
        """The next LOCAL_POSITION_NED as (3,) NED."""
        async for pv in self.telemetry.subscribe_position_velocity_ned():
            p = pv.position
            return np.array([p.north_m, p.east_m, p.down_m])
