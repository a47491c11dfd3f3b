"""Flight primitives of the campaign engine: position, offboard entry (with the heading),
goto, take-off and landing. A mixin of `gcs.engine.campaign.Campaign`: it uses the campaign's vehicle,
mocap, setpoint pump, phase and events, and decides nothing about trials or policies."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np

from gcs.engine.errors import CampaignError, TrialAborted
from gcs.engine.flight.pump import Program
from gcs.engine.safety.monitor import yaw_deg
from gcs.link.vehicle import VehicleError

__all__ = ["YAW_RATE_DPS", "FlightMixin"]

YAW_RATE_DPS = 30.0
"""Turn rate of the setpoints' heading towards a fixed `trajectory.yaw` [deg/s]."""
ARM_MODES = ("HOLD", "POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "TAKEOFF")
"""Flight modes (MAVSDK names) PX4 arms in; from any other the GCS switches to Hold first."""


def _wrap(deg: float) -> float:
    """An angle in [-180, 180) [deg]."""
    return (deg + 180.0) % 360.0 - 180.0


def _ramp(start: np.ndarray, target: np.ndarray, speed: float, rate_hz: float) -> np.ndarray:
    """Setpoints (M, 3) NED from `start` to `target` at `speed` m/s, `rate_hz` apart."""
    start, target = np.asarray(start, float), np.asarray(target, float)
    n = max(2, int(np.ceil(np.linalg.norm(target - start) / speed * rate_hz)) + 1)
    return np.linspace(start, target, n)


class FlightMixin:
    """Primitives on `self.vehicle`, `self.mocap` and `self.pump`."""

    _yaw_task: asyncio.Task | None = None
    _yaw_offset: float = 0.0

    def _mocap_pos(self) -> np.ndarray | None:
        latest = self.mocap.latest if self.mocap is not None else None
        if latest is None or self.mocap.age_s(time.monotonic()) > self.cfg.mocap.max_age_s:
            return None
        return np.asarray(latest.pos, dtype=float)

    def _current_pos(self) -> np.ndarray:
        pos = self._mocap_pos()
        if pos is None:
            pos = np.asarray(self.vehicle.status.position, dtype=float)
        if not np.all(np.isfinite(pos)):
            raise CampaignError("no position of the vehicle (neither mocap nor telemetry)")
        return pos

    async def _enter_offboard(self) -> None:
        """Stream the current position and heading for a second, then switch to offboard.

        The heading of every setpoint is PX4's own heading at entry (ATTITUDE_QUATERNION), so
        there is no yaw step; a fixed `trajectory.yaw` (mocap frame) is then reached at
        `YAW_RATE_DPS`, converted into PX4's frame with the heading offset between PX4's and
        mocap's attitude measured at entry."""
        here = self._current_pos()
        st = self.vehicle.status
        px4_yaw = yaw_deg(st.attitude) if np.all(np.isfinite(st.attitude)) else 0.0
        self.vehicle.yaw_deg = px4_yaw
        await self._start_pump(here)
        await asyncio.sleep(1.0)
        try:
            await self.vehicle.start_offboard(self._hold_pos)
            await self.vehicle.wait_for(lambda s: s.flight_mode == "OFFBOARD", 5.0, "OFFBOARD")
        except VehicleError as exc:
            await self._stop_pump()
            raise CampaignError(str(exc)) from exc
        self._offboard_confirmed = True
        self.pilot_control = False
        self.events.emit("vehicle", f"offboard control active (heading {px4_yaw:.0f} deg)")
        target = self.cfg.trajectory.yaw
        latest = self.mocap.latest
        self._yaw_offset = 0.0  # PX4's heading minus mocap's [deg], for headings in mocap frame
        if latest is not None and np.all(np.isfinite(st.attitude)):
            self._yaw_offset = _wrap(px4_yaw - yaw_deg(latest.q))
        if isinstance(target, int | float):  # "entry" and "follow" start from the entry
            self._yaw_task = asyncio.create_task(
                self._turn_to(_wrap(float(target) + self._yaw_offset))
            )

    def _trial_yaw_deg(self, k: int) -> float:
        """Heading [deg, mocap frame] of the trial's setpoint k with trajectory.yaw = "follow"
        (the trial turns to its first heading at rest before the gate)."""
        return math.degrees(float(self.series.yaw[k]))

    async def _turn_to(self, yaw_target: float) -> None:
        """Turn the setpoints' heading to `yaw_target` [deg, PX4's frame] at YAW_RATE_DPS."""
        step = YAW_RATE_DPS * 0.05
        while True:
            err = _wrap(yaw_target - self.vehicle.yaw_deg)
            if abs(err) <= step:
                self.vehicle.yaw_deg = yaw_target
                return
            self.vehicle.yaw_deg = _wrap(self.vehicle.yaw_deg + math.copysign(step, err))
            await asyncio.sleep(0.05)

    async def _goto(self, target: np.ndarray, speed: float = 0.5, settle_s: float = 10.0) -> None:
        """Ramp the held setpoint to `target` (3,) NED at `speed` m/s, wait until settled."""
        start = self._hold_pos if self._hold_pos is not None else self._current_pos()
        ramp = _ramp(start, target, speed, self.cfg.trajectory.stream_rate)
        reason = await self._run_program(
            Program(ramp, None, monitor=lambda k, now: self._flight_monitor())
        )
        if reason is not None:
            raise TrialAborted(reason)
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            pos = self._mocap_pos()
            if pos is not None and np.linalg.norm(pos - target) < 0.1:
                return
            reason = self._flight_monitor()
            if reason is not None:
                raise TrialAborted(reason)
            await asyncio.sleep(0.05)

    async def takeoff(self) -> None:
        """Preflight, arm, take off, enter offboard and go to the hover point."""
        self._require_connected()
        async with self._busy("takeoff"):
            await self._takeoff()

    async def _takeoff(self) -> None:
        st = self.vehicle.status
        if not (st.armed and st.in_air):
            await self.preflight()
            self._set_phase("takeoff")
            alt = self.cfg.vehicle.takeoff_altitude
            try:
                if st.flight_mode not in ARM_MODES:
                    # PX4 arms only in a mode fit for it (a landing left Land or Offboard as
                    # the intended mode); a mode change is always accepted while disarmed
                    await self.vehicle.hold()
                    await self.vehicle.wait_for(lambda s: s.flight_mode == "HOLD", 3.0, "HOLD")
                await self.vehicle.set_takeoff_altitude(alt)
                await self.vehicle.arm()
                await self.vehicle.takeoff()
                await self.vehicle.wait_for(lambda s: s.in_air, 15.0, "the vehicle to lift off")
                await self._wait_altitude(0.85 * alt, 30.0)
            except VehicleError as exc:
                self._set_phase("error", str(exc))
                raise CampaignError(str(exc)) from exc
        self._abort_reason = None
        await self._enter_offboard()
        try:
            await self._goto(np.asarray(self.grid.start, dtype=float))
        except TrialAborted as exc:
            await self._after_abort(exc.reason)
            raise CampaignError(f"could not reach the hover point: {exc.reason}") from exc
        self._set_phase("hover", "hovering at the start point")

    async def _wait_altitude(self, alt: float, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pos = self._mocap_pos()
            if pos is not None and -pos[2] >= alt:
                return
            if not self.vehicle.status.armed:
                raise VehicleError("the vehicle disarmed during take-off")
            await asyncio.sleep(0.05)
        raise VehicleError(f"take-off did not reach {alt:.2f} m within {timeout_s:.0f} s")

    async def _land(self, why: str) -> None:
        await self._stop_pump()
        self._offboard_confirmed = False
        st = self.vehicle.status
        if not st.armed and st.on_ground:
            self._set_phase("landed")
            return
        self._set_phase("land", f"landing ({why})")
        try:
            if not st.on_ground:
                await self.vehicle.land()
                await self.vehicle.wait_for(lambda s: s.on_ground, 60.0, "touch-down")
            with contextlib.suppress(VehicleError):
                await self.vehicle.wait_for(lambda s: not s.armed, 5.0, "auto-disarm")
            if self.vehicle.status.armed:
                await self.vehicle.disarm()
                await self.vehicle.wait_for(lambda s: not s.armed, 5.0, "disarm")
        except VehicleError as exc:
            self._warn("vehicle", f"landing: {exc}")
            raise CampaignError(str(exc)) from exc
        self._set_phase("landed", "landed and disarmed")
