"""The MAVSDK 4 adapter: one PX4 vehicle over MAVLink (connect, health, parameters, actions,
offboard setpoints, telemetry, external-vision forwarding).

Everything here speaks NED metres and seconds; degrees appear only where MAVSDK asks for them
(yaw of offboard setpoints). The adapter holds no flight logic: the campaign engine decides.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mocap import (
    AngularVelocityBody,
    Covariance,
    MocapAsync,
    Odometry,
    PositionBody,
    Quaternion,
    SpeedBody,
)
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    OffboardAsync,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.shell import ShellAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

log = logging.getLogger(__name__)

__all__ = ["Vehicle", "VehicleError", "VehicleStatus"]


_MAVSDK_LOG = logging.getLogger("mavsdk")
_PROMPT = re.compile(r"(?:nsh|pxh)> $")  # the shell's prompt at the end of its output (NuttX, SITL)
_routed = False


def route_mavsdk_logs() -> None:
    """Send the MAVSDK library's own log lines to the `mavsdk` Python logger (once)."""
    global _routed
    if _routed:
        return
    from mavsdk import log_subscribe

    levels = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}

    def handler(level, message, file, line) -> bool:
        _MAVSDK_LOG.log(levels.get(int(level), logging.INFO), "%s", message)
        return True

    log_subscribe(handler)
    _routed = True


class VehicleError(RuntimeError):
    """A vehicle operation failed; the message says which and why."""


@dataclass(frozen=True)
class VehicleStatus:
    """What the GCS knows about the vehicle (a snapshot; replaced, never mutated).

    `position`/`velocity` are the autopilot's own estimate (LOCAL_POSITION_NED), NED m and m/s,
    shape (3,), NaN until the first message. `t_position` is the monotonic receive time [s].
    `attitude` is the autopilot's attitude (ATTITUDE_QUATERNION), w x y z NED -> FRD, received
    at `t_attitude` [s, monotonic]. `target` is the position setpoint the autopilot's position
    controller flies (POSITION_TARGET_LOCAL_NED), NED m, NaN where the mode sets none, received
    at `t_target` [s, monotonic].
    """

    connected: bool = False
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    landed_state: str = "UNKNOWN"
    position: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    velocity: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    t_position: float = math.nan
    battery_percent: float = math.nan
    battery_voltage: float = math.nan
    health_all_ok: bool = False
    health: dict[str, bool] = field(default_factory=dict)
    last_status_text: str = ""
    attitude: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, math.nan)
    t_attitude: float = math.nan
    target: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    t_target: float = math.nan

    @property
    def in_air(self) -> bool:
        return self.landed_state in ("IN_AIR", "TAKING_OFF", "LANDING")

    @property
    def on_ground(self) -> bool:
        return self.landed_state == "ON_GROUND"


_HEALTH_FIELDS = (
    "is_gyrometer_calibration_ok",
    "is_accelerometer_calibration_ok",
    "is_magnetometer_calibration_ok",
    "is_local_position_ok",
    "is_global_position_ok",
    "is_home_position_ok",
    "is_armable",
)

Listener = Callable[[str, Any], None]

POSITION_TARGET_LOCAL_NED = 85
TARGET_RATE_HZ = 10.0
"""POSITION_TARGET_LOCAL_NED asked of the autopilot (PX4 streams it at 1.5 Hz by default on a
normal link, `mavlink_main.cpp`) for the takeover check (`gcs.engine.safety.takeover`) [Hz]."""


def _command_long(command: int, *params: float) -> MavlinkMessage:
    """A COMMAND_LONG to the autopilot (system 1, component 1); params 1.. (the rest 0)."""
    fields = {"target_system": 1, "target_component": 1, "command": command, "confirmation": 0}
    fields.update(
        {f"param{i}": float(v) for i, v in enumerate((*params, 0, 0, 0, 0, 0, 0, 0)[:7], 1)}
    )
    return MavlinkMessage(
        message_name="COMMAND_LONG", target_system_id=1, target_component_id=1,
        fields_json=json.dumps(fields),
    )  # fmt: skip


class Vehicle:
    """One autopilot reached through MAVSDK 4.

    Listeners registered with `add_listener(cb)` are called on the event loop as
    `cb(kind, value)` with kind in {"connected", "armed", "flight_mode", "landed_state",
    "status_text"} whenever that value changes.

    `yaw_deg` is the heading held by every offboard setpoint (degrees, NED, 0 = north).

    External vision: `forward_pose` queues mocap poses; one task sends the newest at
    `forward_rate_hz` (each pose at most once), so a 120-240 Hz mocap stream does not fill a
    telemetry radio. `timestamp` "arrival" sends ODOMETRY time_usec 0 (PX4 stamps the sample on
    arrival, EKF2_EV_DELAY covers the latency); "capture" sends the capture time as Unix time
    in microseconds and enables MAVSDK timesync, with which PX4 converts it to its own clock
    (`src/modules/mavlink/mavlink_receiver.cpp`, handle_message_odometry / sync_stamp).
    """

    def __init__(
        self,
        url: str,
        *,
        yaw_deg: float = 0.0,
        telemetry_rate_hz: float = 50.0,
        forward_rate_hz: float = 50.0,
        timestamp: str = "arrival",
    ):
        if timestamp not in ("arrival", "capture"):
            raise ValueError(f"timestamp: expected 'arrival' or 'capture', got {timestamp!r}")
        self.url = url
        self.yaw_deg = float(yaw_deg)
        self.telemetry_rate_hz = float(telemetry_rate_hz)
        self.forward_rate_hz = float(forward_rate_hz)
        self.timestamp = timestamp
        self.status_texts: list[tuple[float, str]] = []  # (monotonic s, text), the last 50
        self.sender_lock = None  # gcs.link.lock.SenderLock (every URL but tcpin://)
        self.status = VehicleStatus()
        self._mavsdk: Mavsdk | None = None
        self._system = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardAsync | None = None
        self._telemetry: TelemetryAsync | None = None
        self._mocap: MocapAsync | None = None
        self._param: ParamAsync | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._shell: ShellAsync | None = None
        self._tasks: list[asyncio.Task] = []
        self._listeners: list[Listener] = []
        self._forward_latest: tuple[float, np.ndarray, np.ndarray] | None = None
        self._forward_task: asyncio.Task | None = None
        self.forwarded = 0
        self.forward_errors = 0
        self.forward_times: list[float] = []  # monotonic send times of the last poses (<= 500)

    # ------------------------------------------------------------------ lifecycle
    async def connect(self, timeout_s: float = 20.0) -> None:
        """Open the MAVLink connection and wait for an autopilot (raises VehicleError)."""
        route_mavsdk_logs()
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(cfg)
        try:
            await self._mavsdk.add_any_connection(self._lock_sender())
        except MavsdkError as exc:
            raise VehicleError(f"cannot open MAVLink connection {self.url!r}: {exc}") from exc
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise VehicleError(
                f"no autopilot heard on {self.url!r} within {timeout_s:.0f} s "
                "(is PX4 running and sending to this port?)"
            )
        self._system = system
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        self._telemetry = TelemetryAsync(system)
        self._mocap = MocapAsync(system)
        self._param = ParamAsync(system)
        self._direct = MavlinkDirectAsync(system)
        self._shell = ShellAsync(system)
        if self.timestamp == "capture":
            with contextlib.suppress(Exception):
                await system.enable_timesync()
        self._set(connected=True)
        await self._ask_stream_rates()
        self._start_streams()

    def _lock_sender(self) -> str:
        """The URL MAVSDK connects to: a udpin://, udpout://, tcpout:// or serial:// link goes
        through `gcs.link.lock`, which believes only the autopilot first heard (impostors
        reported as kind "impostor"); any other URL goes to MAVSDK as it is."""
        from gcs.link.lock import SenderLock, lockable

        if self.sender_lock is not None:
            return self.sender_lock.inner_url
        try:
            if not lockable(self.url):
                return self.url
        except ValueError as exc:
            raise VehicleError(str(exc)) from exc
        loop = asyncio.get_running_loop()

        def impostor(who, sysid) -> None:  # on the lock's thread
            why = f"{who} claims system {sysid}: ignored (not the autopilot)"
            loop.call_soon_threadsafe(self._notify, "impostor", why)

        self.sender_lock = SenderLock(self.url, on_impostor=impostor)
        try:
            return self.sender_lock.start()
        except OSError as exc:
            self.sender_lock = None
            raise VehicleError(str(exc)) from exc

    def _notify(self, kind: str, value: Any) -> None:
        for cb in list(self._listeners):
            with contextlib.suppress(Exception):
                cb(kind, value)

    async def close(self) -> None:
        """Stop telemetry tasks and release MAVSDK (safe to call twice)."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()
        self._forward_task = None
        plugins = (self._offboard, self._mocap, self._action, self._telemetry, self._param,
                   self._direct, self._shell)  # fmt: skip
        for plugin in plugins:
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
        self._offboard = self._mocap = self._action = self._telemetry = self._param = None
        self._direct = self._shell = None
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()
            self._mavsdk = None
        self._listeners.clear()
        self._set(connected=False)
        if self.sender_lock is not None:
            self.sender_lock.close()
            self.sender_lock = None

    def add_listener(self, cb: Listener) -> None:
        self._listeners.append(cb)

    # ------------------------------------------------------------------ telemetry
    def _set(self, **changes: Any) -> None:
        old = self.status
        self.status = replace(old, **changes)
        watched = ("connected", "armed", "flight_mode", "landed_state", "last_status_text")
        for key, value in changes.items():
            if key in watched and getattr(old, key) != value:
                kind = "status_text" if key == "last_status_text" else key
                for cb in list(self._listeners):
                    try:
                        cb(kind, value)
                    except Exception:  # a view must never break telemetry
                        log.exception("vehicle listener failed")

    def _start_streams(self) -> None:
        tel = self._telemetry
        assert tel is not None and self._system is not None

        def pv(msg):
            p, v = msg.position, msg.velocity
            self._set(
                position=(p.north_m, p.east_m, p.down_m),
                velocity=(v.north_m_s, v.east_m_s, v.down_m_s),
                t_position=time.monotonic(),
            )

        def health(msg):
            self._set(health={name: bool(getattr(msg, name)) for name in _HEALTH_FIELDS})

        def attitude(q):
            self._set(attitude=(q.w, q.x, q.y, q.z), t_attitude=time.monotonic())

        def status_text(msg):
            text = str(msg.text)
            self.status_texts.append((time.monotonic(), text))
            del self.status_texts[:-50]
            self._set(last_status_text=text)

        def target(msg):  # POSITION_TARGET_LOCAL_NED; type_mask bits 0-2 flag x, y, z unset
            f = json.loads(msg.fields_json)
            mask = int(f.get("type_mask", 0))
            xyz = tuple(
                math.nan if mask & (1 << i) else float(f.get(k, math.nan))
                for i, k in enumerate(("x", "y", "z"))
            )
            self._set(target=xyz, t_target=time.monotonic())

        def battery(msg):
            self._set(battery_percent=float(msg.remaining_percent), battery_voltage=msg.voltage_v)

        streams = [
            (tel.subscribe_position_velocity_ned, pv),
            (tel.subscribe_armed, lambda m: self._set(armed=bool(m))),
            (tel.subscribe_flight_mode, lambda m: self._set(flight_mode=m.name)),
            (tel.subscribe_landed_state, lambda m: self._set(landed_state=m.name)),
            (tel.subscribe_health, health),
            (tel.subscribe_health_all_ok, lambda m: self._set(health_all_ok=bool(m))),
            (tel.subscribe_battery, battery),
            (tel.subscribe_status_text, status_text),
            (tel.subscribe_attitude_quaternion, attitude),
            (lambda: self._direct.subscribe_message("POSITION_TARGET_LOCAL_NED"), target),
            (self._system.is_connected_state, lambda m: self._set(connected=bool(m))),
        ]
        for subscribe, handle in streams:
            self._tasks.append(asyncio.create_task(self._pump_stream(subscribe, handle)))
        self._forward_task = asyncio.create_task(self._forward_loop())
        self._tasks.append(self._forward_task)

    @staticmethod
    async def _pump_stream(subscribe, handle) -> None:
        try:
            async for msg in subscribe():
                try:
                    handle(msg)
                except Exception:
                    log.exception("telemetry handler failed")
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("telemetry stream ended")

    async def wait_for(
        self,
        predicate: Callable[[VehicleStatus], bool],
        timeout_s: float,
        what: str,
        poll_s: float = 0.05,
    ) -> VehicleStatus:
        """Wait until `predicate(status)` holds; VehicleError naming `what` on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.status
            if predicate(status):
                return status
            if time.monotonic() > deadline:
                raise VehicleError(f"timed out after {timeout_s:.1f} s waiting for {what}")
            await asyncio.sleep(poll_s)

    async def refresh_flight_mode(self) -> str:
        """Read the cached flight mode (subscriptions only report changes after connect)."""
        assert self._telemetry is not None
        mode = await self._telemetry.flight_mode()
        landed = await self._telemetry.landed_state()
        armed = await self._telemetry.armed()
        self._set(flight_mode=mode.name, landed_state=landed.name, armed=bool(armed))
        return mode.name

    # ------------------------------------------------------------------ parameters
    async def set_param(self, name: str, value: float | int) -> None:
        """Write one parameter: an int (not bool) as INT32, anything else as REAL32."""
        assert self._param is not None
        try:
            if isinstance(value, int) and not isinstance(value, bool):
                await self._param.set_param_int(name, value)
            else:
                await self._param.set_param_float(name, float(value))
        except MavsdkError as exc:
            raise VehicleError(f"setting parameter {name}={value} failed: {exc}") from exc

    async def get_param(self, name: str, kind: type = float) -> float | int:
        """Read one parameter as `kind` (int: INT32, float: REAL32)."""
        assert self._param is not None
        try:
            if kind is int:
                return await self._param.get_param_int(name)
            return await self._param.get_param_float(name)
        except MavsdkError as exc:
            raise VehicleError(f"reading parameter {name} failed: {exc}") from exc

    # ------------------------------------------------------------------ raw MAVLink
    async def request_message(self, msg_id: int, name: str, timeout_s: float = 2.0) -> dict | None:
        """MAV_CMD_REQUEST_MESSAGE (512) for `msg_id`; the fields of the `name` message that
        answers within `timeout_s`, or None (refused or never sent, e.g. GPS_GLOBAL_ORIGIN
        while the autopilot has no origin)."""
        assert self._direct is not None
        got: asyncio.Future = asyncio.get_running_loop().create_future()

        async def listen() -> None:
            async for msg in self._direct.subscribe_message(name):
                if not got.done():
                    got.set_result(json.loads(msg.fields_json))
                return

        task = asyncio.create_task(listen())
        try:
            await asyncio.sleep(0.05)  # subscribed before the request goes out
            cmd = _command_long(512, float(msg_id))
            with contextlib.suppress(MavsdkError, TimeoutError):
                await asyncio.wait_for(self._direct.send_command(cmd), timeout_s)
            try:
                return await asyncio.wait_for(asyncio.shield(got), timeout_s)
            except TimeoutError:
                return None
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def _ask_stream_rates(self) -> None:
        """Ask the autopilot for the telemetry this GCS reads at its rates (after connecting
        and after a reboot: PX4 starts again from its defaults)."""
        with contextlib.suppress(MavsdkError):
            await self._telemetry.set_rate_position_velocity_ned(self.telemetry_rate_hz)
        with contextlib.suppress(MavsdkError):
            await self._telemetry.set_rate_attitude_quaternion(self.telemetry_rate_hz)
        await self.set_message_rate(POSITION_TARGET_LOCAL_NED, TARGET_RATE_HZ)

    async def set_message_rate(self, msg_id: int, rate_hz: float, timeout_s: float = 2.0) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511) for `msg_id` at `rate_hz` [Hz]; False when it
        was not sent (the autopilot's answer is not awaited: PX4 acks it)."""
        assert self._direct is not None
        cmd = _command_long(511, float(msg_id), 1e6 / rate_hz)
        try:
            await asyncio.wait_for(self._direct.send_message(cmd), timeout_s)
        except (MavsdkError, TimeoutError):
            return False
        return True

    async def shell(self, command: str, timeout_s: float = 6.0) -> str | None:
        """Run one command in the autopilot's MAVLink shell (SERIAL_CONTROL, device 10) and
        return what the shell printed (greeting, echo, output, screen codes) until its prompt
        is back after the echoed command; what it printed so far when that takes longer than
        `timeout_s` [s]; None when no shell answers."""
        assert self._shell is not None
        out: list[str] = []
        done = asyncio.Event()

        async def listen() -> None:
            async for msg in self._shell.subscribe_receive():
                out.append(str(getattr(msg, "data", msg)))
                text = "".join(out)
                echo = text.find(command)
                if echo >= 0 and _PROMPT.search(text, echo + len(command)):
                    done.set()

        task = asyncio.create_task(listen())
        try:
            await asyncio.sleep(0.05)  # subscribed before sending: PX4 replies only then
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._shell.send(command + "\n", 10), timeout_s)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done.wait(), timeout_s)
            return "".join(out) or None
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    # ------------------------------------------------------------------ origin, reboot
    async def origin(self, timeout_s: float = 2.0) -> tuple[float, float, float] | None:
        """The EKF origin (lat, lon [deg], alt [m AMSL]) from GPS_GLOBAL_ORIGIN; None if unset."""
        f = await self.request_message(49, "GPS_GLOBAL_ORIGIN", timeout_s)
        if not f:
            return None
        return (f["latitude"] * 1e-7, f["longitude"] * 1e-7, f["altitude"] * 1e-3)

    async def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN (message 48, which PX4's mavlink_receiver.cpp hands to EKF2):
        the global position of the local origin, so the modes that need a global position
        (Hold, RTL) work without GPS. PX4 does not acknowledge it: read `origin()` after."""
        assert self._direct is not None
        fields = {
            "target_system": 1, "latitude": round(lat_deg * 1e7),
            "longitude": round(lon_deg * 1e7), "altitude": round(alt_m * 1e3), "time_usec": 0,
        }  # fmt: skip
        msg = MavlinkMessage(
            message_name="SET_GPS_GLOBAL_ORIGIN", target_system_id=1, target_component_id=1,
            fields_json=json.dumps(fields),
        )  # fmt: skip
        try:
            await self._direct.send_message(msg)
        except MavsdkError as exc:
            raise VehicleError(f"setting the EKF origin failed: {exc}") from exc

    async def reboot(self, timeout_s: float = 45.0) -> None:
        """Reboot the autopilot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) and wait until it has gone
        silent and is back with telemetry (VehicleError on timeout)."""
        assert self._action is not None and self._telemetry is not None
        await self._act("reboot", self._action.reboot())
        await self.wait_for(lambda s: not s.connected, min(timeout_s, 15.0), "the reboot to start")
        await self.wait_for(lambda s: s.connected, timeout_s, "the autopilot to come back")
        t_back = time.monotonic()
        await self.wait_for(
            lambda s: math.isfinite(s.t_attitude) and s.t_attitude > t_back, 15.0,
            "telemetry after the reboot",
        )  # fmt: skip
        await self._ask_stream_rates()

    # ------------------------------------------------------------------ actions
    def refusal_reason(self, since: float) -> str:
        """The autopilot's STATUSTEXT messages received since `since` (monotonic s), joined."""
        return "; ".join(dict.fromkeys(t for ts, t in self.status_texts if ts >= since))

    async def _act(self, what: str, coro) -> None:
        """Run one MAVSDK action; a refusal names the autopilot's reason (its STATUSTEXT)."""
        t0 = time.monotonic() - 0.05
        try:
            await coro
        except MavsdkError as exc:
            kind = "refused" if isinstance(exc, ActionError) else "failed"
            await asyncio.sleep(0.3)  # PX4 sends its reason as STATUSTEXT beside the ack
            reason = self.refusal_reason(t0)
            msg = f"{what} {kind}: {exc}" + (f" (autopilot: {reason})" if reason else "")
            raise VehicleError(msg) from exc

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        assert self._action is not None
        await self._act("set takeoff altitude", self._action.set_takeoff_altitude(altitude_m))

    async def arm(self) -> None:
        assert self._action is not None
        await self._act("arm", self._action.arm())

    async def disarm(self) -> None:
        assert self._action is not None
        await self._act("disarm", self._action.disarm())

    async def takeoff(self) -> None:
        assert self._action is not None
        await self._act("takeoff", self._action.takeoff())

    async def land(self) -> None:
        assert self._action is not None
        await self._act("land", self._action.land())

    async def hold(self) -> None:
        assert self._action is not None
        await self._act("hold", self._action.hold())

    async def kill(self) -> None:
        """Motors off immediately, even in the air."""
        assert self._action is not None
        await self._act("kill", self._action.kill())

    # ------------------------------------------------------------------ offboard
    # Feed-forward and per-setpoint heading (trajectory.feedforward, trajectory.yaw = "follow"):
    # one SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration, yaw in rad.
    def _setpoint(self, pos, vel, acc, yaw_deg) -> tuple:
        """The MAVSDK method name and arguments of one setpoint: position (3,) NED m, velocity
        (3,) m/s and acceleration (3,) m/s^2 feed-forward or None, heading [deg] (None: the
        held `yaw_deg`). Acceleration needs a velocity (MAVSDK has no position+acceleration)."""
        yaw = self.yaw_deg if yaw_deg is None else float(yaw_deg)
        p = PositionNedYaw(float(pos[0]), float(pos[1]), float(pos[2]), yaw)
        if vel is None:
            return "set_position_ned", (p,)
        v = VelocityNedYaw(float(vel[0]), float(vel[1]), float(vel[2]), yaw)
        if acc is None:
            return "set_position_velocity_ned", (p, v)
        a = AccelerationNed(float(acc[0]), float(acc[1]), float(acc[2]))
        return "set_position_velocity_acceleration_ned", (p, v, a)

    def _pos(self, pos: np.ndarray) -> PositionNedYaw:
        return PositionNedYaw(float(pos[0]), float(pos[1]), float(pos[2]), self.yaw_deg)

    async def set_position(
        self,
        pos: np.ndarray,
        vel: np.ndarray | None = None,
        acc: np.ndarray | None = None,
        yaw_deg: float | None = None,
    ) -> None:
        """Send one offboard setpoint: position (3,) NED m, optional velocity (3,) m/s and
        acceleration (3,) m/s^2 feed-forward, heading [deg] (None: `yaw_deg`)."""
        assert self._offboard is not None
        name, args = self._setpoint(pos, vel, acc, yaw_deg)
        try:
            await getattr(self._offboard, name)(*args)
        except MavsdkError as exc:
            raise VehicleError(f"offboard setpoint failed: {exc}") from exc

    def send_position_now(
        self,
        pos: np.ndarray,
        vel: np.ndarray | None = None,
        acc: np.ndarray | None = None,
        yaw_deg: float | None = None,
    ) -> None:
        """`set_position` without leaving the calling thread: the MAVSDK C call that packs and
        sends the SET_POSITION_TARGET_LOCAL_NED (microseconds; ctypes releases the GIL) is made
        directly instead of through the default executor, whose thread hop (shared with every
        other MAVSDK call) shows as interval jitter at the vehicle. For the setpoint streamer."""
        plugin = getattr(self._offboard, "_plugin", None)
        if plugin is None:  # another MAVSDK build: no synchronous plugin underneath
            raise VehicleError("offboard: no synchronous plugin (use set_position)")
        name, args = self._setpoint(pos, vel, acc, yaw_deg)
        try:
            getattr(plugin, name)(*args)
        except Exception as exc:  # OffboardError, or a plugin already released
            raise VehicleError(f"offboard setpoint failed: {exc}") from exc

    async def start_offboard(self, pos: np.ndarray) -> None:
        """Set a first setpoint at `pos` and switch to offboard (raises VehicleError).

        A real PX4 only accepts the switch once setpoints have streamed for about a second,
        so the caller should already be streaming; this retries for up to 3 s.
        """
        assert self._offboard is not None
        t0 = time.monotonic()
        await self.set_position(pos)
        last: Exception | None = None
        for _ in range(6):
            try:
                await self._offboard.start()
                return
            except OffboardError as exc:
                last = exc
                await asyncio.sleep(0.5)
                await self.set_position(pos)
        reason = self.refusal_reason(t0)
        raise VehicleError(
            f"switching to offboard refused: {last}" + (f" (autopilot: {reason})" if reason else "")
        )

    def release_setpoints(self) -> None:
        """Stop every setpoint to the vehicle at once, without a mode command: MAVSDK's offboard
        plugin re-sends the last setpoint on its own (20 Hz) until stopped, which would take PX4
        back to offboard, at a stale point, the moment a lost link returns. The plugin is
        released and a fresh one (with no setpoint to repeat) takes its place."""
        if self._offboard is None or self._system is None:
            return
        old, self._offboard = self._offboard, OffboardAsync(self._system)
        with contextlib.suppress(Exception):
            old.destroy()

    async def stop_offboard(self) -> None:
        """Leave offboard for Hold."""
        assert self._offboard is not None
        try:
            await self._offboard.stop()
        except MavsdkError as exc:
            raise VehicleError(f"leaving offboard failed: {exc}") from exc

    async def offboard_active(self) -> bool:
        assert self._offboard is not None
        try:
            return bool(await self._offboard.is_active())
        except MavsdkError:
            return False

    # ------------------------------------------------------------------ external vision
    def forward_pose(self, t: float, pos_ned: np.ndarray, q_ned_frd: np.ndarray) -> None:
        """Queue one mocap pose for the vehicle (ODOMETRY, LOCAL_FRD, estimator VISION).

        Called from the event loop for every mocap sample; the forwarding task sends the newest
        queued pose every 1 / forward_rate_hz s (older ones are superseded, each is sent at
        most once). `t` monotonic capture time [s], `pos_ned` (3,) m, `q_ned_frd` (4,) w x y z.
        """
        self._forward_latest = (t, pos_ned, q_ned_frd)

    def forward_rate(self, window_s: float = 2.0) -> float:
        """Poses sent per second over the last `window_s` [Hz]."""
        now = time.monotonic()
        return sum(1 for t in self.forward_times if now - t <= window_s) / window_s

    async def _forward_loop(self) -> None:
        """Send the newest pose on absolute deadlines at forward_rate_hz."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.forward_rate_hz
        nxt = loop.time()
        while True:
            nxt += period
            delay = nxt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -period:  # fell behind (a stall): resynchronise, no burst
                nxt = loop.time()
            item, self._forward_latest = self._forward_latest, None
            if item is not None and self._mocap is not None:
                self._send_odometry(*item)

    def _send_odometry(self, t: float, p: np.ndarray, q: np.ndarray) -> None:
        nan = float("nan")
        time_usec = 0
        if self.timestamp == "capture":
            time_usec = int((t + time.time() - time.monotonic()) * 1e6)
        odom = Odometry(
            time_usec=time_usec,
            frame_id=Odometry.MavFrame.LOCAL_FRD,
            position_body=PositionBody(float(p[0]), float(p[1]), float(p[2])),
            q=Quaternion(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            speed_body=SpeedBody(nan, nan, nan),
            angular_velocity_body=AngularVelocityBody(nan, nan, nan),
            pose_covariance=Covariance([nan]),
            velocity_covariance=Covariance([nan]),
            reset_counter=0,
            estimator_type=Odometry.MavEstimatorType.VISION,
            quality_percent=100,
        )
        try:
            plugin = getattr(self._mocap, "_plugin", None)
            if plugin is None:
                raise VehicleError("mocap: no synchronous plugin")
            plugin.set_odometry(odom)  # the C call directly: no executor hop
            self.forwarded += 1
            self.forward_times.append(time.monotonic())
            if len(self.forward_times) > 500:
                del self.forward_times[:-250]
        except Exception as exc:  # MavsdkError or anything else: forwarding must not die
            self.forward_errors += 1
            if self.forward_errors in (1, 10, 100, 1000):
                log.warning(
                    "forwarding mocap to the vehicle failed (%d): %s", self.forward_errors, exc
                )
