"""Offboard control: setpoints to the autopilot and the offboard mode. :class:`OffboardMixin`
is a part of `gcs.link.vehicle.Vehicle`.

Positions NED [m], velocities [m/s], accelerations [m/s^2], headings [deg] (NED, 0 = north).
Feed-forward and per-setpoint heading (trajectory.feedforward, trajectory.yaw = "follow"): one
SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from mavsdk.asyncio import MavsdkError
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    OffboardAsync,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)

from gcs.link.status import VehicleError


class OffboardMixin:
    """Offboard setpoints through the `_offboard` plugin, heading `yaw_deg` unless given."""

    yaw_deg: float
    _system: Any
    _offboard: OffboardAsync | None
    refusal_reason: Callable[[float], str]  # gcs.link.status.TelemetryMixin

    def _setpoint(
        self, pos: Any, vel: Any | None, acc: Any | None, yaw_deg: float | None
    ) -> tuple[str, tuple]:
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

    @property
    def can_send_now(self) -> bool:
        """Whether `send_position_now` can send (MAVSDK's synchronous offboard plugin is
        there); otherwise the streamer awaits `set_position`."""
        return getattr(self._offboard, "_plugin", None) is not None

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

    async def start_offboard(self, pos: np.ndarray, yaw_deg: float | None = None) -> None:
        """Set a first setpoint at `pos` (3,) NED [m], heading `yaw_deg` [deg] (None: the held
        `yaw_deg`), and switch to offboard (raises VehicleError). `pos` must be a setpoint the
        caller's check has passed (the streamer's last sent one).

        A real PX4 only accepts the switch once setpoints have streamed for about a second,
        so the caller should already be streaming; this retries for up to 3 s.
        """
        assert self._offboard is not None
        t0 = time.monotonic()
        await self.set_position(pos, yaw_deg=yaw_deg)
        last: Exception | None = None
        for _ in range(6):
            try:
                await self._offboard.start()
                return
            except OffboardError as exc:
                last = exc
                await asyncio.sleep(0.5)
                await self.set_position(pos, yaw_deg=yaw_deg)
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
