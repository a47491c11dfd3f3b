"""One vehicle being flown: its phase, the setpoint stream, and the flight steps (offboard
entry with the heading, goto, take-off, hold, land, kill).

A step that cannot go on returns (or raises, for commands) and never decides: `goto` returns the
`Abort` that stopped it, and what is done about it is the policy's
(`gcs.engine.safety.policy`, `gcs.engine.safety.recovery`). Every setpoint goes through the
one pump (`gcs.engine.flight.pump`) and its one check (`mission.plan.Plan.check_setpoint`).

Frames: positions NED [m] in the mocap frame (the geofence's); headings [deg], PX4's frame
unless said otherwise (`yaw_offset` is PX4's heading minus mocap's, measured at entry).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.engine.clock import MONOTONIC, Clock
from gcs.engine.errors import CampaignError
from gcs.engine.events import EventBus
from gcs.engine.flight import landing
from gcs.engine.flight.pump import Program, SetpointPump
from gcs.engine.safety.monitor import FlightMonitor
from gcs.engine.safety.policy import Abort, Cause
from gcs.link.vehicle import VehicleError
from gcs.px4.gaps import yaw_deg

__all__ = ["YAW_RATE_DPS", "Flight", "wrap_deg"]

YAW_RATE_DPS = 30.0
"""Turn rate of the setpoints' heading towards a fixed `trajectory.yaw` [deg/s]."""
GOTO_SPEED = 0.5
"""Speed of the held setpoint's ramp to a new point [m/s]."""
SETTLED_M = 0.1
"""A goto is done once mocap is this close to the target [m]."""
GLOBAL_FRESH_S = 1.5
"""PX4 has a global position while GLOBAL_POSITION_INT is this recent (5 Hz or more) [s]."""


def wrap_deg(deg: float) -> float:
    """An angle in [-180, 180) [deg]."""
    return (deg + 180.0) % 360.0 - 180.0


def ramp(start: np.ndarray, target: np.ndarray, speed: float, rate_hz: float) -> np.ndarray:
    """Setpoints (M, 3) NED from `start` to `target` at `speed` m/s, `rate_hz` apart."""
    start, target = np.asarray(start, float), np.asarray(target, float)
    n = max(2, int(np.ceil(np.linalg.norm(target - start) / speed * rate_hz)) + 1)
    return np.linspace(start, target, n)


class Flight:
    """The vehicle, its mocap and its setpoint stream, for one campaign.

    Args:
        plan: the campaign's `mission.plan.Plan` (its config, start point and setpoint check).
        events: where the flight says what happens.
        clock: the engine's clock (`gcs.engine.clock`).

    `attach(vehicle, mocap)` once connected. `problem()` is the watch every step polls: an
    abort asked for (`abort`), heartbeats the telemetry contradicts (`mode_doubt`), a stop
    request, then the monitors (`gcs.engine.safety.monitor`).
    """

    def __init__(self, plan, events: EventBus, clock: Clock = MONOTONIC):
        self.plan = plan
        self.events = events
        self.clock = clock
        self.vehicle: Any = None
        self.mocap: Any = None
        self.pump: SetpointPump | None = None
        self.phase = "idle"
        self.phase_since = clock.now()
        self.trial_j: int | None = None  # the trial the events belong to (None outside)
        self.last_warning = ""
        self.pilot_control = False
        self.offboard_confirmed = False
        self.mode_doubt: Abort | None = None
        self.stop_requested = False
        self.yaw_offset = 0.0
        self.late_ticks = 0  # late pump ticks of the trials flown
        self._pending: Abort | None = None
        self._monitor = FlightMonitor(plan.cfg)
        self._yaw_task: asyncio.Task | None = None

    @property
    def cfg(self):
        return self.plan.cfg

    @property
    def start(self) -> np.ndarray:
        """The trajectory's start point (3,) NED [m]: the hover point between trials."""
        return np.asarray(self.plan.grid.start, dtype=float)

    def attach(self, vehicle, mocap, on_mode: Callable[[str], None] | None = None) -> None:
        """Fly `vehicle` (`gcs.link.vehicle.Vehicle`) on `mocap` (a mocap client), both not
        started yet: mocap poses are forwarded to the vehicle (`mocap.forward_to_vehicle`), the
        vehicle's telemetry events become flight events, and `on_mode(mode)` hears every
        flight mode it reports (`gcs.engine.flight.mode_watch`). On the running event loop."""
        self.vehicle, self.mocap = vehicle, mocap
        self._on_mode = on_mode or (lambda mode: None)
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        mocap.add_listener(self._forward)
        vehicle.add_listener(self._on_vehicle)

    def _forward(self, sample) -> None:
        """Mocap listener: the pose to the vehicle, on the event loop."""
        if self.cfg.mocap.forward_to_vehicle and self.vehicle is not None:
            if threading.get_ident() == self._loop_thread:
                self.vehicle.forward_pose(sample.t, sample.pos, sample.q)
            else:
                self._loop.call_soon_threadsafe(
                    self.vehicle.forward_pose, sample.t, sample.pos, sample.q
                )

    def _on_vehicle(self, kind: str, value: Any) -> None:
        """Vehicle listener: what the autopilot reports, as events (a lost link aborts)."""
        emit = self.events.emit
        if kind == "connected":
            if value:
                emit("link", "MAVLink link restored")
            else:
                self.warn("link", "MAVLink link lost")
                self.abort(Abort(Cause.LINK, "link lost"))
        elif kind == "flight_mode":
            emit("vehicle", f"flight mode {value}", mode=value)
            self._on_mode(value)
        elif kind in ("impostor", "forward_dropped"):  # forward_dropped: gcs.link.relay
            self.warn("link", f"MAVLink: {value}")
        elif kind == "armed":
            emit("vehicle", "armed" if value else "disarmed", armed=bool(value))
        elif kind == "landed_state":
            emit("vehicle", f"landed state {value}", landed_state=value)
        elif kind == "status_text":
            emit("vehicle", f"autopilot: {value}")
        elif kind == "px4_event":  # gcs.link.events.PX4Event: PX4's events protocol
            level = "warning" if value.level <= 4 else "info"  # emergency .. warning
            emit("vehicle", f"autopilot: {value.text}", level=level, event=value.name)

    # ------------------------------------------------------------------ phase and events
    def set_phase(self, phase: str, message: str = "") -> None:
        """Enter `phase`, said as a "phase" event (`message`, else the phase's name)."""
        if phase != self.phase:
            self.phase = phase
            self.phase_since = self.clock.now()
            self.events.emit("phase", message or phase, j=self._event_j(), phase=phase)

    def warn(self, kind: str, message: str, **data: Any) -> None:
        self.last_warning = message
        self.events.emit(kind, message, level="warning", j=self._event_j(), **data)

    def _event_j(self) -> int | None:
        """The trial an event belongs to: `trial_j` in the trial's own phases, else None."""
        return self.trial_j if self.phase in ("gate", "trial", "return", "learn") else None

    # ------------------------------------------------------------------ the watch
    def problem(self) -> Abort | None:
        """What stops whatever is flown now (None: all well)."""
        if self._pending is not None:
            return self._pending
        if self.mode_doubt is not None:
            return self.mode_doubt
        if self.stop_requested:
            return Abort(Cause.INTERRUPTED, "interrupted")
        if self.terminated():
            return Abort(Cause.TERMINATED, "PX4 reports flight termination or lockdown")
        return self._monitor.problem(self.vehicle, self.mocap, self.clock.now())

    def terminated(self) -> bool:
        """PX4's latest HEARTBEAT says Termination or lockdown (the sender lock reads it)."""
        from gcs.link.lock import MAV_STATE_FLIGHT_TERMINATION

        lock = getattr(self.vehicle, "sender_lock", None)
        st = getattr(lock, "stats", None)
        return st is not None and st.system_status == MAV_STATE_FLIGHT_TERMINATION

    def global_position(self) -> bool:
        """PX4 has a global position (GPS, or an EKF origin with a local position): its Hold and
        Return can run. PX4 streams GLOBAL_POSITION_INT only then (`VehicleStatus.t_global`);
        MAVSDK's is_global_position_ok alone follows the GPS sensor."""
        st = self.vehicle.status
        if st.health.get("is_global_position_ok", False):
            return True
        return math.isfinite(st.t_global) and self.clock.now() - st.t_global < GLOBAL_FRESH_S

    def abort(self, abort: Abort) -> None:
        """Stop the running step (if any) for `abort`."""
        if self._pending is None:
            self._pending = abort
        prog = self.pump.program if self.pump is not None else None
        if prog is not None:
            prog.finish(abort)

    def take_abort(self) -> None:
        """The abort has been handled: the watch starts afresh."""
        self._pending = None
        self._monitor.reset()

    # ------------------------------------------------------------------ positions
    def mocap_pos(self) -> np.ndarray | None:
        """The newest mocap position (3,) NED [m], None when none is fresh."""
        m = self.mocap
        latest = m.latest if m is not None else None
        if latest is None or m.age_s(self.clock.now()) > self.cfg.mocap.max_age_s:
            return None
        return np.asarray(latest.pos, dtype=float)

    def current_pos(self) -> np.ndarray:
        pos = self.mocap_pos()
        if pos is None:
            pos = np.asarray(self.vehicle.status.position, dtype=float)
        if not np.all(np.isfinite(pos)):
            raise CampaignError("no position of the vehicle (neither mocap nor telemetry)")
        return pos

    def link_fresh(self, max_age_s: float) -> bool:
        """Linked, with LOCAL_POSITION_NED at most `max_age_s` old."""
        st = self.vehicle.status
        t = st.t_position
        return st.connected and math.isfinite(t) and self.clock.now() - t <= max_age_s

    @property
    def lost(self) -> bool:
        """Connected once, and no telemetry now: the vehicle (or its link) is gone."""
        return (
            self.vehicle is not None
            and self.phase != "idle"
            and not (self.vehicle.status.connected)
        )

    def recovered(self) -> bool:
        """The vehicle can fly the trial again: linked, armed, in the air, mocap fresh, no
        pilot in control."""
        if self.vehicle is None:
            return False
        st = self.vehicle.status
        return (
            st.connected and st.armed and st.in_air and not self.pilot_control
            and self.mocap_pos() is not None and self.phase not in ("landed", "killed", "pilot")
        )  # fmt: skip

    # ------------------------------------------------------------------ the stream
    @property
    def streaming(self) -> bool:
        return self.pump is not None and self.pump.running

    @property
    def hold_pos(self) -> np.ndarray | None:
        """The point the stream holds between programs (3,) NED [m]."""
        return self.pump.hold_pos if self.pump is not None else None

    def hold_here(self) -> None:
        """Hold where mocap sees the vehicle now, when that point passes the setpoint check."""
        here, pump = self.mocap_pos(), self.pump
        if (
            here is not None
            and pump is not None
            and self.plan.check_setpoint(pump.last_sent, here) is None
        ):
            pump.hold_pos = here

    async def start_stream(self, hold: np.ndarray, heading_deg: float | None = None) -> None:
        """Stream, holding `hold` (3,) NED [m] with `heading_deg` [deg] (None: as held)."""
        if self.pump is None or self.pump.vehicle is not self.vehicle:
            self.pump = SetpointPump(
                self.vehicle, self.cfg.trajectory.stream_rate, self.plan.check_setpoint,
                on_error=lambda msg: self.warn("link", msg),
            )  # fmt: skip
        await self.pump.start(hold, heading_deg)

    def stop_stream_nowait(self) -> None:
        if self._yaw_task is not None:
            self._yaw_task.cancel()
            self._yaw_task = None
        if self.pump is not None:
            self.pump.stop_nowait()

    async def stop_stream(self) -> None:
        self.stop_stream_nowait()
        if self.pump is not None:
            await self.pump.stop()

    def release(self) -> None:
        """No setpoint reaches the vehicle any more, MAVSDK's own re-sending included."""
        self.vehicle.release_setpoints()

    async def run_program(self, prog: Program) -> Abort | None:
        """Hand `prog` to the stream and wait until it ends; the Abort that stopped it."""
        if not self.streaming:
            raise CampaignError("setpoint stream is not running")
        return await self.pump.run(prog)

    # ------------------------------------------------------------------ steps
    async def goto(self, target: np.ndarray, settle_s: float = 10.0) -> Abort | None:
        """Ramp the held setpoint to `target` (3,) NED at GOTO_SPEED and wait (up to
        `settle_s`) until mocap is within SETTLED_M; the Abort that stopped it, or None."""
        start = self.hold_pos if self.hold_pos is not None else self.current_pos()
        path = ramp(start, target, GOTO_SPEED, self.cfg.trajectory.stream_rate)
        abort = await self.run_program(Program(path, None, monitor=lambda k, now: self.problem()))
        if abort is not None:
            return abort
        clock = self.clock
        deadline = clock.now() + settle_s
        while clock.now() < deadline:
            pos = self.mocap_pos()
            if pos is not None and np.linalg.norm(pos - target) < SETTLED_M:
                return None
            if (abort := self.problem()) is not None:
                return abort
            await clock.sleep(0.05)
        return None

    async def turn_to(self, yaw_target: float) -> None:
        """Turn the stream's held heading to `yaw_target` [deg, PX4's frame] at YAW_RATE_DPS."""
        if self.pump is not None:
            await self.pump.turn_to(yaw_target, YAW_RATE_DPS, self.clock)

    async def enter_offboard(self, at: np.ndarray | None = None) -> Abort | None:
        """Stream the current position (or `at` (3,) NED [m]) and heading for a second, then
        switch to offboard.

        Every setpoint holds PX4's own heading at entry (ATTITUDE_QUATERNION), so there is no
        yaw step; a fixed `trajectory.yaw` (mocap frame) is then reached at YAW_RATE_DPS,
        converted into PX4's frame with `yaw_offset`. The switch re-sends the stream's last
        checked setpoint only. A COMMAND abort when PX4 refuses the switch."""
        here = self.current_pos() if at is None else np.asarray(at, dtype=float)
        st = self.vehicle.status
        px4_yaw = yaw_deg(st.attitude) if np.all(np.isfinite(st.attitude)) else 0.0
        await self.start_stream(here, px4_yaw)
        await self.clock.sleep(1.0)
        try:
            first = self.pump.last_sent
            if first is None:
                raise VehicleError(f"the position {here} failed the setpoint check")
            await self.vehicle.start_offboard(first, px4_yaw)
            await self.vehicle.wait_for(lambda s: s.flight_mode == "OFFBOARD", 5.0, "OFFBOARD")
        except VehicleError as exc:
            await self.stop_stream()
            return Abort(Cause.COMMAND, str(exc))
        self.offboard_confirmed = True
        self.pilot_control = False
        self.events.emit("vehicle", f"offboard control active (heading {px4_yaw:.0f} deg)")
        target = self.cfg.trajectory.yaw
        latest = self.mocap.latest
        self.yaw_offset = 0.0
        if latest is not None and np.all(np.isfinite(st.attitude)):
            self.yaw_offset = wrap_deg(px4_yaw - yaw_deg(latest.q))
        if isinstance(target, int | float):  # "entry" and "follow" start from the entry
            self._yaw_task = asyncio.create_task(
                self.turn_to(wrap_deg(float(target) + self.yaw_offset))
            )
        return None

    async def take_off(self) -> Abort | None:
        """Arm and take off (`gcs.engine.flight.landing.take_off`)."""
        return await landing.take_off(self)

    async def land(self, why: str) -> None:
        """Land and end disarmed, whatever PX4 refuses on the way (`landing.land`)."""
        await landing.land(self, why)

    async def until(self, predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
        """Wait up to `timeout_s` [s] for `predicate(status)`; whether it held."""
        return await landing.until(self, predicate, timeout_s, poll_s)

    async def hold(self) -> None:
        """Stop streaming and switch to PX4 Hold (CampaignError with PX4's refusal)."""
        await self.stop_stream()
        self.offboard_confirmed = False
        try:
            await self.vehicle.hold()
        except VehicleError as exc:
            raise CampaignError(str(exc)) from exc

    async def kill(self) -> None:
        """Motors off now (the vehicle falls). For emergencies only."""
        self.stop_stream_nowait()
        self.offboard_confirmed = False
        try:
            await self.vehicle.kill()
        except VehicleError as exc:
            raise CampaignError(str(exc)) from exc
        self.set_phase("killed", "motors killed")
        self.events.emit("failsafe", "kill: motors stopped", level="error")

    async def refresh_mode(self) -> None:
        """Ask PX4's flight mode again (a heartbeat or two tells what its failsafe chose)."""
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.vehicle.refresh_flight_mode(), 3.0)

    def left_offboard(self, mode: str) -> None:
        """Someone else changed the mode (pilot, failsafe): stop streaming, never fight."""
        self.offboard_confirmed = False
        self.pilot_control = self.phase not in ("land", "landed", "hold")
        self.warn("failsafe", f"vehicle left offboard (mode {mode}): setpoints stopped")
        self.abort(Abort(Cause.PILOT, f"vehicle left offboard (mode {mode})"))
        self.stop_stream_nowait()
