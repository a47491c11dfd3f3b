"""An uncommanded mode change, believed only when two witnesses agree (`gcs.engine.safety.
takeover`): the autopilot's own heartbeats report another mode, and PX4's position target (or
the position) no longer follows the stream. Until then the setpoints keep streaming (PX4
ignores them outside offboard). Heartbeats that the telemetry keeps contradicting for
DOUBT_LAND_S end the flight: a MODE_UNCONFIRMED abort, and the vehicle lands."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Awaitable, Callable

from gcs.engine.safety import takeover as tk
from gcs.engine.safety.policy import Abort, Cause

__all__ = ["ModeWatch"]

POLL_S = 0.05
"""How often the witnesses are compared [s]."""
BEAT_S = 1.2
"""A heartbeat period and a margin [s]: how long a deviation waits for a mode change to show
(PX4 sends HEARTBEAT at 1 Hz; a pilot's flying deviates sooner than that)."""


class ModeWatch:
    """Watches `flight`'s flight mode. `land_now(abort)` lands when the doubt ends the flight
    while nothing else runs (the campaign's idle recovery)."""

    def __init__(self, flight, land_now: Callable[[Abort], Awaitable[None]]):
        self.flight = flight
        self.land_now = land_now
        self.pending = False
        self._task: asyncio.Future | None = None

    def on_mode(self, mode: str) -> None:
        """The vehicle reports flight mode `mode` (MAVSDK's name)."""
        flight = self.flight
        if mode == "OFFBOARD":
            flight.offboard_confirmed = True
        elif flight.offboard_confirmed and flight.streaming:
            lock = flight.vehicle.sender_lock
            if lock is None:  # no heartbeats of our own to ask: believed at once
                flight.left_offboard(mode)
            elif not self.pending:
                self.pending = True
                self._task = asyncio.ensure_future(self._confirm(lock, mode))

    async def _confirm(self, lock, mode: str) -> None:
        flight = self.flight
        clock = flight.clock
        t0 = clock.now()
        told = False
        try:
            while flight.offboard_confirmed and flight.streaming:
                now = clock.now()
                beats = lock.recent_beats()
                st = flight.vehicle.status
                if tk.heartbeats_left(beats):
                    since = tk.trailing_run(beats)[0][0]
                    follows = tk.follows_stream(
                        flight.pump.sent, st, since, now, flight.cfg.safety.max_deviation
                    )
                    if follows is False or (follows is None and not math.isfinite(st.t_target)):
                        flight.left_offboard(st.flight_mode)  # a target never heard: heartbeats
                        return
                    if follows and not told:
                        told = True
                        flight.warn("link", f"flight mode {st.flight_mode} reported by the "
                                    "autopilot's heartbeats, but its position target is still "
                                    "the GCS's setpoint: not believed")  # fmt: skip
                other = [t for t, m in beats if not tk.is_offboard(m)]
                if (
                    beats
                    and tk.is_offboard(beats[-1][1])
                    and (not other or now - other[-1] >= tk.DOUBT_CLEAR_S)
                ):  # OFFBOARD alone for DOUBT_CLEAR_S: an odd heartbeat, not a mode change
                    flight.warn("link", f"flight mode {mode} not confirmed: the autopilot "
                                "reports OFFBOARD")  # fmt: skip
                    return
                if now - t0 >= tk.DOUBT_LAND_S:
                    doubt = Abort(
                        Cause.MODE_UNCONFIRMED,
                        f"mode unconfirmed: heartbeats report {st.flight_mode} for "
                        f"{now - t0:.0f} s but PX4 flies the GCS's setpoints (forged "
                        "heartbeats?): landing",
                    )
                    flight.warn("failsafe", doubt.detail)
                    flight.mode_doubt = doubt  # every watch stops on it
                    flight.abort(doubt)
                    await self.land_now(doubt)
                    return
                await clock.sleep(POLL_S)
        finally:
            self.pending = False

    async def settle(self, abort: Abort) -> Abort:
        """`abort` once a pending mode change is decided: a trial stopped meanwhile (e.g. by
        the deviation the pilot's own flying causes) was a pilot takeover if the heartbeats
        confirm one, and is handled as such (hand-over, never a return flight). A deviation
        first waits up to BEAT_S for a mode change the next heartbeat may still bring."""
        clock = self.flight.clock
        t_end = clock.now() + BEAT_S
        while abort.cause is Cause.DEVIATION and not self.pending and clock.now() < t_end:
            await clock.sleep(POLL_S)
        task = self._task if self.pending else None
        if task is not None:
            with contextlib.suppress(Exception):
                await asyncio.shield(task)
        flight = self.flight
        if flight.pilot_control and abort.cause is not Cause.PILOT:
            mode = flight.vehicle.status.flight_mode
            return Abort(Cause.PILOT, f"vehicle left offboard (mode {mode})").over(abort)
        doubt = flight.mode_doubt
        if doubt is not None and doubt != abort:
            return doubt.over(abort)
        return abort
