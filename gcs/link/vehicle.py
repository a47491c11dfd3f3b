"""The MAVSDK 4 adapter: one PX4 vehicle over MAVLink (connect, health, parameters, actions,
offboard setpoints, telemetry, external-vision forwarding).

Everything here speaks NED metres and seconds; degrees appear only where MAVSDK asks for them
(yaw of offboard setpoints). The adapter holds no flight logic: the campaign engine decides.
:class:`Vehicle` is made of parts, one job each: the status kept from telemetry
(`gcs.link.status`), offboard setpoints (`gcs.link.offboard`), pose forwarding
(`gcs.link.forwarding`) and raw MAVLink messages (`gcs.link.messages`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Coroutine
from typing import Any

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mocap import MocapAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.shell import ShellAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from gcs.link.events import EventsMixin, combine_reasons
from gcs.link.forwarding import ForwardingMixin
from gcs.link.messages import MessagesMixin
from gcs.link.offboard import OffboardMixin
from gcs.link.status import CommandRefused, TelemetryMixin, VehicleError, VehicleStatus

log = logging.getLogger(__name__)

__all__ = ["CommandRefused", "Vehicle", "VehicleError", "VehicleStatus"]


_MAVSDK_LOG = logging.getLogger("mavsdk")
_routed = False

POSITION_TARGET_LOCAL_NED = 85
TARGET_RATE_HZ = 10.0
"""POSITION_TARGET_LOCAL_NED asked of the autopilot (PX4 streams it at 1.5 Hz by default on a
normal link, `mavlink_main.cpp`) for the takeover check (`gcs.engine.safety.takeover`) [Hz]."""


ONE_AUTOPILOT_S = 1.5
"""Seconds after the lock during which a second autopilot makes `connect` refuse the link
(PX4 sends HEARTBEAT at 1 Hz)."""

ARMING_COMMANDS = frozenset({"arm", "takeoff", "hold", "land", "offboard"})
"""Commands whose refusal PX4's health report explains (arming and mode checks); a refused
reboot or parameter write is not about it."""
REFUSALS = frozenset({"BUSY", "COMMAND_DENIED", "COMMAND_DENIED_LANDED_STATE_UNKNOWN",
                      "COMMAND_DENIED_NOT_LANDED", "UNSUPPORTED", "FAILED"})  # fmt: skip
"""MAVSDK action results that are the autopilot's answer (COMMAND_ACK) refusing a command."""


def route_mavsdk_logs() -> None:
    """Send the MAVSDK library's own log lines to the `mavsdk` Python logger (once)."""
    global _routed
    if _routed:
        return
    from mavsdk import log_subscribe

    levels = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:  # a LogLevel
        _MAVSDK_LOG.log(levels.get(int(level), logging.INFO), "%s", message)
        return True

    log_subscribe(handler)
    _routed = True


class Vehicle(TelemetryMixin, EventsMixin, OffboardMixin, ForwardingMixin, MessagesMixin):
    """One autopilot reached through MAVSDK 4.

    Listeners registered with `add_listener(cb)` are called on the event loop as
    `cb(kind, value)` with kind in {"connected", "armed", "flight_mode", "landed_state",
    "status_text"} whenever that value changes.

    `yaw_deg` is the heading held by every offboard setpoint (degrees, NED, 0 = north).

    External vision (`gcs.link.forwarding`): `forward_pose` queues mocap poses, sent at
    `forward_rate_hz` [Hz]; `timestamp` "arrival" or "capture" says which time they carry.

    Other ground stations (`gcs.link.relay`): `forward` their udpout:// / udpin:// URLs, which
    get what the autopilot sends; `forward_commands` lets them command it (else only their reads
    pass, and each dropped frame is reported as kind "forward_dropped", text for people).
    """

    def __init__(
        self,
        url: str,
        *,
        yaw_deg: float = 0.0,
        telemetry_rate_hz: float = 50.0,
        forward_rate_hz: float = 50.0,
        timestamp: str = "arrival",
        forward: tuple[str, ...] = (),
        forward_commands: bool = False,
    ):
        if timestamp not in ("arrival", "capture"):
            raise ValueError(f"timestamp: expected 'arrival' or 'capture', got {timestamp!r}")
        super().__init__()  # status, status_texts, listeners
        EventsMixin.__init__(self)  # px4_events, readiness (PX4's events protocol)
        self.url = url
        self.yaw_deg = float(yaw_deg)
        self.telemetry_rate_hz = float(telemetry_rate_hz)
        self.forward_rate_hz = float(forward_rate_hz)
        self.timestamp = timestamp
        self.forward, self.forward_commands = tuple(forward), bool(forward_commands)
        self.sender_lock = None  # gcs.link.lock.SenderLock (every URL but tcpin://)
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
        self._forward_latest: tuple[float, np.ndarray, np.ndarray] | None = None
        self._forward_task: asyncio.Task | None = None
        self.forwarded = 0
        self.forward_errors = 0
        self.forward_times: list[float] = []  # monotonic send times of the last poses (<= 500)

    @classmethod
    def from_config(cls, vehicle: Any, mocap: Any) -> Vehicle:
        """The Vehicle of a campaign: `vehicle` its [vehicle] table (url, forward,
        forward_commands), `mocap` its [mocap] table (forward_rate, timestamp)."""
        return cls(vehicle.url, forward_rate_hz=mocap.forward_rate, timestamp=mocap.timestamp,
                   forward=vehicle.forward, forward_commands=vehicle.forward_commands)  # fmt: skip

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
        await self._one_autopilot()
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
        self._start_px4_events(system)

    def _lock_sender(self) -> str:
        """The URL MAVSDK connects to: a udpin://, udpout://, tcpout:// or serial:// link goes
        through `gcs.link.lock`, which believes only the autopilot first heard (impostors and
        second autopilots reported as kind "impostor"); any other URL goes to MAVSDK as it
        is."""
        from gcs.link.lock import SenderLock, lockable
        from gcs.link.relay import StationRelay

        if self.sender_lock is not None:
            return self.sender_lock.inner_url
        try:
            if not lockable(self.url):
                if self.forward:
                    raise ValueError(f"vehicle.forward: the GCS cannot relay {self.url}")
                return self.url
        except ValueError as exc:
            raise VehicleError(str(exc)) from exc
        loop = asyncio.get_running_loop()

        def dropped(text: str) -> None:  # on the lock's thread
            loop.call_soon_threadsafe(self._notify, "forward_dropped", text)

        try:
            relay = (
                StationRelay(self.forward, self.forward_commands, dropped) if self.forward else None
            )
        except ValueError as exc:
            raise VehicleError(str(exc)) from exc

        def impostor(who: str, sysid: int) -> None:  # on the lock's thread
            why = f"{who} claims system {sysid}: ignored (not the autopilot)"
            loop.call_soon_threadsafe(self._notify, "impostor", why)

        def other(who: str, sysid: int) -> None:  # on the lock's thread
            st = self.sender_lock.stats if self.sender_lock is not None else None
            locked = "" if st is None else f" (the GCS talks to system {st.sysid})"
            why = f"{who} is a second autopilot, system {sysid}: ignored{locked}"
            loop.call_soon_threadsafe(self._notify, "impostor", why)

        self.sender_lock = SenderLock(self.url, on_impostor=impostor, on_other=other, relay=relay)
        try:
            return self.sender_lock.start()
        except OSError as exc:
            self.sender_lock = None
            raise VehicleError(str(exc)) from exc

    async def _one_autopilot(self) -> None:
        """Refuse (VehicleError naming every system heard and the one locked) a link on which a
        second autopilot spoke while connecting: the GCS cannot tell which vehicle is meant.
        Waits until a heartbeat period and a margin (ONE_AUTOPILOT_S) have passed since the
        lock. Heard later, a second autopilot is only ignored and reported (`gcs.link.lock`)."""
        lock = self.sender_lock
        if lock is None:
            return
        wait = lock.stats.t_locked + ONE_AUTOPILOT_S - time.monotonic()
        if wait > 0:
            await asyncio.sleep(wait)
        heard = lock.others_heard()
        if heard:
            st = lock.stats
            others = ", ".join(f"system {sysid} at {who}" for sysid, who in heard)
            raise VehicleError(
                f"more than one autopilot on {self.url}: the GCS locked onto system {st.sysid} "
                f"at {_addr_name(st.locked)} (the first heard) and also heard {others}; it flies "
                "one autopilot per link: stop the other one or give it its own port"
            )

    async def close(self) -> None:
        """Stop telemetry tasks and release MAVSDK (safe to call twice)."""
        with contextlib.suppress(Exception):
            await self._stop_px4_events()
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
        relay = getattr(self.sender_lock, "relay", None)
        if relay is not None and relay.summary():  # what the stations sent, dropped
            self._notify(
                "forward_dropped", f"dropped from other ground stations: {relay.summary()}"
            )
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()
            self._mavsdk = None
        self._listeners.clear()
        self._set(connected=False)
        if self.sender_lock is not None:
            self.sender_lock.close()
            self.sender_lock = None

    def _start_streams(self) -> None:
        """One task per telemetry stream (`gcs.link.status`) and the forwarding task."""
        for subscribe, handle in self._telemetry_streams():
            self._tasks.append(asyncio.create_task(self._pump_stream(subscribe, handle)))
        self._forward_task = asyncio.create_task(self._forward_loop())
        self._tasks.append(self._forward_task)

    async def _ask_stream_rates(self) -> None:
        """Ask the autopilot for the telemetry this GCS reads at its rates (after connecting
        and after a reboot: PX4 starts again from its defaults)."""
        with contextlib.suppress(MavsdkError):
            await self._telemetry.set_rate_position_velocity_ned(self.telemetry_rate_hz)
        with contextlib.suppress(MavsdkError):
            await self._telemetry.set_rate_attitude_quaternion(self.telemetry_rate_hz)
        await self.set_message_rate(POSITION_TARGET_LOCAL_NED, TARGET_RATE_HZ)

    # ------------------------------------------------------------------ parameters
    async def set_param(self, name: str, value: float | int) -> None:
        """Write one parameter: an int (not bool) as INT32, anything else as REAL32 (PX4
        ignores a PARAM_SET of the other type, `mavlink_parameters.cpp`). MAVSDK waits for
        the autopilot's PARAM_VALUE echo; without one (after its retries) VehicleError."""
        assert self._param is not None
        try:
            if isinstance(value, int) and not isinstance(value, bool):
                await self._param.set_param_int(name, value)
            else:
                await self._param.set_param_float(name, float(value))
        except MavsdkError as exc:
            why = _result_name(exc)
            raise VehicleError(f"setting parameter {name}={value} failed: {why}") from exc

    async def get_param(self, name: str, kind: type = float) -> float | int:
        """Read one parameter as `kind` (int: INT32, float: REAL32). Always asked of the
        autopilot: MAVSDK sends a PARAM_REQUEST_READ for every read (its parameter cache is
        cleared first, `mavlink_parameter_client.cpp`) and returns the PARAM_VALUE answering."""
        assert self._param is not None
        try:
            if kind is int:
                return await self._param.get_param_int(name)
            return await self._param.get_param_float(name)
        except MavsdkError as exc:
            raise VehicleError(f"reading parameter {name} failed: {_result_name(exc)}") from exc

    # ------------------------------------------------------------------ actions
    async def reboot(self, timeout_s: float = 45.0) -> None:
        """Reboot the autopilot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) and wait until it has gone
        silent and is back with telemetry (VehicleError on timeout). CommandRefused when the
        autopilot denies it (PX4 on POSIX, SITL, has no board reset and denies it)."""
        assert self._action is not None and self._telemetry is not None
        await self._act("reboot", self._action.reboot())
        await self.wait_for(lambda s: not s.connected, min(timeout_s, 15.0), "the reboot to start")
        if not await self.wait_restart(timeout_s, silent=True):
            raise VehicleError(f"timed out after {timeout_s:.1f} s waiting for the autopilot")

    async def wait_restart(self, timeout_s: float, silent: bool = False) -> bool:
        """Wait up to `timeout_s` [s] for the autopilot to go silent (MAVSDK's heartbeat
        timeout; `silent`: it already is) and come back with telemetry, as after a reboot or a
        power cycle; then ask for the telemetry rates again. False when it did not."""
        deadline = time.monotonic() + timeout_s

        def left() -> float:
            return max(0.0, deadline - time.monotonic())

        try:
            if not silent:
                await self.wait_for(lambda s: not s.connected, left(), "the autopilot to stop")
            await self.wait_for(lambda s: s.connected, left(), "the autopilot to come back")
            t_back = time.monotonic()
            await self.wait_for(
                lambda s: math.isfinite(s.t_attitude) and s.t_attitude > t_back,
                max(left(), min(15.0, timeout_s)), "telemetry after the restart",
            )  # fmt: skip
        except VehicleError:
            return False
        await self._ask_stream_rates()
        return True

    async def _act(self, what: str, coro: Coroutine[Any, Any, Any]) -> None:
        """Run one MAVSDK action; a refusal (CommandRefused) names the autopilot's reason: its
        STATUSTEXT and its events (`gcs.link.events`: PX4 1.14 sends most arming-check reasons
        only there)."""
        t0 = time.monotonic() - 0.05
        try:
            await coro
        except MavsdkError as exc:
            reason = await self._reason_since(t0, report=what in ARMING_COMMANDS)
            result = _result_name(exc)
            kind = "refused" if isinstance(exc, ActionError) else "failed"
            msg = f"{what} {kind}: {result}" + (f" (autopilot: {reason})" if reason else "")
            if isinstance(exc, ActionError) and result in REFUSALS:
                raise CommandRefused(msg, result, reason) from exc
            raise VehicleError(msg) from exc

    async def _reason_since(self, t0: float, wait_s: float = 2.0, report: bool = True) -> str:
        """The autopilot's reason for a refusal of a command sent at `t0` (monotonic s): its
        STATUSTEXTs and events since, and with `report` the health report's problems,
        waited for up to `wait_s` (PX4 sends them beside the ack; its health report comes
        once MAVSDK has its event metadata)."""
        deadline = time.monotonic() + wait_s
        await asyncio.sleep(0.3)
        while True:
            texts = [t for ts, t in self.status_texts if ts >= t0]
            reason = combine_reasons(texts, self.events_reasons(t0, report))
            if reason or time.monotonic() > deadline:
                return reason
            await asyncio.sleep(0.1)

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


def _result_name(exc: BaseException) -> str:
    """A MAVSDK error as its result's name (COMMAND_DENIED, TIMEOUT, ...), else its text."""
    result = getattr(exc, "result", None)
    return str(getattr(result, "name", None) or exc)


def _addr_name(addr: object) -> str:
    """'host:port' of a UDP address, the link's name otherwise."""
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
