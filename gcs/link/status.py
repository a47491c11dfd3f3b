"""What the GCS knows about the vehicle: :class:`VehicleStatus`, kept up to date from the
autopilot's telemetry by :class:`TelemetryMixin` (a part of `gcs.link.vehicle.Vehicle`), and
:class:`VehicleError`.

NED metres and m/s, quaternions w x y z, times in seconds of `time.monotonic`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field, replace
from typing import Any

log = logging.getLogger("gcs.link.vehicle")  # one logger for the whole adapter

Listener = Callable[[str, Any], None]
"""``cb(kind, value)``: a watched status value changed (see `TelemetryMixin.add_listener`)."""

_HEALTH_FIELDS = (
    "is_gyrometer_calibration_ok",
    "is_accelerometer_calibration_ok",
    "is_magnetometer_calibration_ok",
    "is_local_position_ok",
    "is_global_position_ok",
    "is_home_position_ok",
    "is_armable",
)
_WATCHED = ("connected", "armed", "flight_mode", "landed_state", "last_status_text")


class VehicleError(RuntimeError):
    """A vehicle operation failed; the message says which and why."""


class CommandRefused(VehicleError):
    """The autopilot answered a command with a refusal: `result` MAVSDK's name of it (e.g.
    COMMAND_DENIED), `reason` the autopilot's STATUSTEXT sent with it ("" when none)."""

    def __init__(self, message: str, result: str, reason: str = "") -> None:
        super().__init__(message)
        self.result = result
        self.reason = reason


@dataclass(frozen=True)
class VehicleStatus:
    """What the GCS knows about the vehicle (a snapshot; replaced, never mutated).

    `position`/`velocity` are the autopilot's own estimate (LOCAL_POSITION_NED), NED m and m/s,
    shape (3,), NaN until the first message. `t_position` is the monotonic receive time [s].
    `attitude` is the autopilot's attitude (ATTITUDE_QUATERNION), w x y z NED -> FRD, received
    at `t_attitude` [s, monotonic]. `target` is the position setpoint the autopilot's position
    controller flies (POSITION_TARGET_LOCAL_NED), NED m, NaN where the mode sets none, received
    at `t_target` [s, monotonic]. `t_global` is when the last GLOBAL_POSITION_INT arrived [s,
    monotonic]: PX4 sends it only with a valid global position (EKF2.cpp PublishGlobalPosition,
    `streams/GLOBAL_POSITION_INT.hpp`), GPS or an EKF origin alone; MAVSDK's
    `is_global_position_ok` follows the GPS sensor and is False in a lab without GPS.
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
    t_global: float = math.nan

    @property
    def in_air(self) -> bool:
        return self.landed_state in ("IN_AIR", "TAKING_OFF", "LANDING")

    @property
    def on_ground(self) -> bool:
        return self.landed_state == "ON_GROUND"


class TelemetryMixin:
    """The vehicle's `status`, its STATUSTEXT history and the listeners told of changes.

    Listeners registered with `add_listener(cb)` are called on the event loop as
    `cb(kind, value)` with kind in {"connected", "armed", "flight_mode", "landed_state",
    "status_text"} whenever that value changes (and "impostor", see `gcs.link.lock`).
    Reads the MAVSDK plugins `_telemetry`, `_direct` and the `_system` of the vehicle.
    """

    _telemetry: Any
    _direct: Any
    _system: Any

    def __init__(self) -> None:
        self.status_texts: list[tuple[float, str]] = []  # (monotonic s, text), the last 50
        self.status = VehicleStatus()
        self._listeners: list[Listener] = []

    def add_listener(self, cb: Listener) -> None:
        self._listeners.append(cb)

    def _notify(self, kind: str, value: Any) -> None:
        for cb in list(self._listeners):
            with contextlib.suppress(Exception):
                cb(kind, value)

    def _set(self, **changes: Any) -> None:
        """Replace `status` with `changes` applied; tell the listeners of watched changes."""
        old = self.status
        self.status = replace(old, **changes)
        for key, value in changes.items():
            if key in _WATCHED and getattr(old, key) != value:
                kind = "status_text" if key == "last_status_text" else key
                for cb in list(self._listeners):
                    try:
                        cb(kind, value)
                    except Exception:  # a view must never break telemetry
                        log.exception("vehicle listener failed")

    def refusal_reason(self, since: float) -> str:
        """The autopilot's STATUSTEXT messages received since `since` (monotonic s), joined."""
        return "; ".join(dict.fromkeys(t for ts, t in self.status_texts if ts >= since))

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

    # -- telemetry messages -> status ---------------------------------------------------------
    def _telemetry_streams(self) -> list[tuple[Callable[[], AsyncIterator], Callable]]:
        """(subscribe, handle) of every telemetry stream that updates `status`."""
        tel = self._telemetry
        assert tel is not None and self._system is not None
        return [
            (tel.subscribe_position_velocity_ned, self._on_position_velocity),
            (tel.subscribe_position, lambda _m: self._set(t_global=time.monotonic())),
            (tel.subscribe_armed, lambda m: self._set(armed=bool(m))),
            (tel.subscribe_flight_mode, lambda m: self._set(flight_mode=m.name)),
            (tel.subscribe_landed_state, lambda m: self._set(landed_state=m.name)),
            (tel.subscribe_health, self._on_health),
            (tel.subscribe_health_all_ok, lambda m: self._set(health_all_ok=bool(m))),
            (tel.subscribe_battery, self._on_battery),
            (tel.subscribe_status_text, self._on_status_text),
            (tel.subscribe_attitude_quaternion, self._on_attitude),
            (lambda: self._direct.subscribe_message("POSITION_TARGET_LOCAL_NED"), self._on_target),
            (self._system.is_connected_state, lambda m: self._set(connected=bool(m))),
        ]

    def _on_position_velocity(self, msg: Any) -> None:
        p, v = msg.position, msg.velocity
        self._set(
            position=(p.north_m, p.east_m, p.down_m),
            velocity=(v.north_m_s, v.east_m_s, v.down_m_s),
            t_position=time.monotonic(),
        )

    def _on_health(self, msg: Any) -> None:
        self._set(health={name: bool(getattr(msg, name)) for name in _HEALTH_FIELDS})

    def _on_attitude(self, q: Any) -> None:
        self._set(attitude=(q.w, q.x, q.y, q.z), t_attitude=time.monotonic())

    def _on_status_text(self, msg: Any) -> None:
        """A STATUSTEXT. PX4 ends with a tab the ones it also sends as an event (e.g.
        ``mavlink_log_info(..., "Takeoff detected\t")`` beside ``events::send`` in
        `src/modules/commander/Commander.cpp`): once its events are read (`px4_events`), such
        a text is kept for the reasons but not told again."""
        text = str(msg.text)
        also_event = text.endswith("\t")
        text = text.rstrip("\t")
        self.status_texts.append((time.monotonic(), text))
        del self.status_texts[:-50]
        if also_event and getattr(self, "px4_events", None):
            return
        self._set(last_status_text=text)

    def _on_target(self, msg: Any) -> None:
        """POSITION_TARGET_LOCAL_NED (MavlinkDirect JSON); type_mask bits 0-2 flag x, y, z unset."""
        f = json.loads(msg.fields_json)
        mask = int(f.get("type_mask", 0))
        xyz = tuple(
            math.nan if mask & (1 << i) else float(f.get(k, math.nan))
            for i, k in enumerate(("x", "y", "z"))
        )
        self._set(target=xyz, t_target=time.monotonic())

    def _on_battery(self, msg: Any) -> None:
        self._set(battery_percent=float(msg.remaining_percent), battery_voltage=msg.voltage_v)

    @staticmethod
    async def _pump_stream(subscribe: Callable[[], AsyncIterator], handle: Callable) -> None:
        """Feed every message of `subscribe()` to `handle` until cancelled (errors logged)."""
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
