"""The setpoint pump: streams offboard setpoints at the stream rate on absolute deadlines.

Timing: one task sends a setpoint every `1 / rate` s on absolute deadlines of the event loop's
monotonic clock (the clock every mocap sample carries), so nothing drifts. It sends the running
`Program` sample by sample, or holds the last point between programs. Each tick's sample is
prepared right after the previous send and sent by a direct MAVSDK C call, so the deadline only
costs the send (`tools/bench_stream.py` measures the jitter at the vehicle). Every sample passes
`check(last_sent, pos, vel, ticks, acc=...)` first: a refused sample ends the program with a
SETPOINT abort and the last checked point is held, so nothing unchecked is ever sent. This is
the one place a setpoint is sent, and the one owner of the heading held between programs
(`heading_deg`: set at start, turned by `turn_to`, left at the last heading a program sent).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gcs.engine.safety.policy import Abort, Cause

log = logging.getLogger(__name__)

__all__ = ["PUMP_SWITCH_INTERVAL_S", "Program", "SetpointPump"]

PUMP_SWITCH_INTERVAL_S = 0.001
"""Interpreter thread switch interval while streaming [s] (Python's default is 0.005)."""
TURN_STEP_S = 0.05
"""A turn of the held heading moves in steps this far apart [s]."""
SENT_KEPT_S = 2.0
"""The pump keeps the setpoints it sent over this long (`sent`) [s]."""


def _wrap_deg(deg: float) -> float:
    """An angle in [-180, 180) [deg]."""
    return (deg + 180.0) % 360.0 - 180.0


@dataclass(eq=False)
class Program:
    """A series the pump sends sample by sample: pos (M, 3) NED m, vel (M, 3) m/s or None;
    acc (M, 3) m/s^2 or None (feed-forward), yaw (M,) heading [deg, the autopilot's frame] or
    None (the pump's held heading).

    `monitor(k, now)` returns an `Abort` or None at every tick; `t0` is the loop time
    sample 0 was sent. With `record`, `sent_*` collect (t, pos, vel) of what was sent."""

    pos: np.ndarray
    vel: np.ndarray | None
    monitor: Callable[[int, float], Abort | None] | None = None
    acc: np.ndarray | None = None
    yaw: np.ndarray | None = None
    t0: float | None = None
    record: bool = False
    sent_t: list[float] = field(default_factory=list)
    sent_pos: list[np.ndarray] = field(default_factory=list)
    sent_vel: list[np.ndarray] = field(default_factory=list)
    done: asyncio.Future | None = None
    late_ticks: int = 0

    def finish(self, abort: Abort | None) -> None:
        """End the program: None when it ran to its end, else what stopped it."""
        if self.done is not None and not self.done.done():
            self.done.set_result(abort)


Check = Callable[..., str | None]
"""`check(last_sent, pos, vel, ticks, acc=None)`: why `pos` (with feed-forward `vel`, `acc`)
may not follow `last_sent` (None: it may)."""


class SetpointPump:
    """One setpoint stream to one vehicle.

    Args:
        vehicle: a connected `gcs.link.vehicle.Vehicle`.
        rate_hz: stream rate [Hz].
        check: the setpoint check (finite, geofence, step, speed), see `Check`.
        on_error: called with a message when a send fails (the stream goes on).

    `sent` holds (t [s, the loop's monotonic clock], pos (3,) NED m) of the setpoints sent over
    the last SENT_KEPT_S (the pilot-takeover check compares PX4's target with them);
    `heading_deg` is the heading [deg, PX4's frame] held by samples without one of their own.
    """

    def __init__(self, vehicle, rate_hz: float, check: Check, on_error=None):
        self.vehicle = vehicle
        self.period = 1.0 / float(rate_hz)
        self.check = check
        self.on_error = on_error or (lambda msg: log.warning("%s", msg))
        self.hold_pos: np.ndarray | None = None
        self.last_sent: np.ndarray | None = None
        self.sent: collections.deque = collections.deque(maxlen=int(SENT_KEPT_S * rate_hz) + 1)
        self.program: Program | None = None
        self.heading_deg = 0.0
        self.late_ticks = 0
        self._task: asyncio.Task | None = None

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    # ------------------------------------------------------------------ control
    async def start(self, hold: np.ndarray, heading_deg: float | None = None) -> None:
        """Start streaming (or keep streaming) with `hold` (3,) NED as the held point and
        `heading_deg` [deg, PX4's frame] as the held heading (None: keep it)."""
        # The pump must get the interpreter within a millisecond of its deadline, not after
        # the default 5 ms switch interval of a thread (mocap decoding, MAVSDK callbacks)
        # holding it: that alone is the whole p99 jitter budget.
        if sys.getswitchinterval() > PUMP_SWITCH_INTERVAL_S:
            sys.setswitchinterval(PUMP_SWITCH_INTERVAL_S)
        self.hold_pos = np.asarray(hold, dtype=float)
        if heading_deg is not None:
            self.heading_deg = float(heading_deg)
        self.last_sent = None
        if not self.running:
            self._task = asyncio.create_task(self._run())

    async def turn_to(self, yaw_target: float, rate_dps: float, clock) -> None:
        """Turn the held heading to `yaw_target` [deg, PX4's frame] at `rate_dps` [deg/s],
        in steps of 0.05 s on `clock` (`gcs.engine.clock`)."""
        step = rate_dps * TURN_STEP_S
        while True:
            err = _wrap_deg(yaw_target - self.heading_deg)
            if abs(err) <= step:
                self.heading_deg = float(yaw_target)
                return
            self.heading_deg = _wrap_deg(self.heading_deg + math.copysign(step, err))
            await clock.sleep(TURN_STEP_S)

    def stop_nowait(self) -> None:
        """Stop streaming now (the running program ends with "setpoint stream stopped")."""
        if self._task is not None:
            self._task.cancel()
            self._task = None
        if self.program is not None:
            self.program.finish(Abort(Cause.OPERATOR, "setpoint stream stopped"))

    async def stop(self) -> None:
        task = self._task
        self.stop_nowait()
        if task is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def run(self, prog: Program) -> Abort | None:
        """Hand `prog` to the stream and wait until it ends; the Abort that stopped it."""
        if not self.running:
            raise RuntimeError("setpoint stream is not running")
        prog.done = asyncio.get_running_loop().create_future()
        self.program = prog
        try:
            return await prog.done
        finally:
            self.program = None

    # ------------------------------------------------------------------ the stream
    async def _run(self) -> None:
        """Stream until cancelled. Each tick's setpoint (program sample, monitor, checks) is
        worked out right after the previous send, for the next deadline; it is worked out
        again at the deadline only when the pump woke more than half a period late or the
        program changed (or ended) in between. A monitor therefore sees the state one period
        before the sample it vets is sent."""
        loop = asyncio.get_running_loop()
        period = self.period
        nxt = loop.time()
        vehicle = self.vehicle
        direct = vehicle.can_send_now
        last_send: float | None = None
        plan = self._plan_tick(nxt, last_send)
        while True:
            delay = nxt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            now = loop.time()
            pos, vel, acc, yaw, prog = plan
            if (
                now - nxt > 0.5 * period
                or prog is not self.program
                or (prog is not None and prog.done.done())
                or (prog is None and pos is not self.hold_pos)
            ):
                pos, vel, acc, yaw, prog = self._plan_tick(now, last_send)
            if pos is not None:
                if yaw is None:
                    yaw = self.heading_deg
                try:
                    if direct:
                        vehicle.send_position_now(pos, vel, acc, yaw)
                    else:
                        await vehicle.set_position(pos, vel, acc, yaw)
                except Exception as exc:  # VehicleError: the stream goes on
                    self.on_error(str(exc))
                self.last_sent = np.asarray(pos, dtype=float)
                self.sent.append((now, self.last_sent))
                self.hold_pos = self.last_sent
                self.heading_deg = yaw  # the hold keeps the last heading sent
                last_send = now
                if prog is not None and prog.record and not prog.done.done():
                    prog.sent_t.append(now)
                    prog.sent_pos.append(self.last_sent)
                    prog.sent_vel.append(
                        np.full(3, np.nan) if vel is None else np.asarray(vel, float)
                    )
            nxt += period
            if nxt < loop.time() - period:  # fell behind by more than a tick: resynchronise
                self.late_ticks += 1
                nxt = loop.time() + period
            plan = self._plan_tick(nxt, last_send)

    def _plan_tick(self, t: float, last_send: float | None):
        """(pos (3,) | None, vel (3,) | None, acc (3,) | None, yaw [deg] | None, program |
        None) to send at loop time `t`: the running program's sample due then (after its
        monitor and the setpoint check), else the hold point. Finishes the program when it
        ends, its monitor aborts or a sample is refused."""
        period = self.period
        prog = self.program
        pos, vel, acc, yaw = self.hold_pos, None, None, None
        if prog is not None and not prog.done.done():
            if prog.t0 is None:
                prog.t0 = t
            k = round((t - prog.t0) / period)
            if k > len(prog.sent_t):
                prog.late_ticks += k - len(prog.sent_t)
            if k >= len(prog.pos):
                prog.finish(None)
                pos = prog.pos[-1]
            else:
                abort = prog.monitor(k, t) if prog.monitor is not None else None
                if abort is not None:
                    prog.finish(abort)
                else:
                    pos = prog.pos[k]
                    vel = prog.vel[k] if prog.vel is not None else None
                    acc = prog.acc[k] if prog.acc is not None else None
                    yaw = float(prog.yaw[k]) if prog.yaw is not None else None
        ticks = 1 if last_send is None else max(1, round((t - last_send) / period))
        why = None if pos is None else self.check(self.last_sent, pos, vel, ticks, acc=acc)
        if why is not None:
            if prog is not None:
                prog.finish(Abort(Cause.SETPOINT, f"setpoint refused: {why}"))
            pos, vel, acc, yaw = self.last_sent, None, None, None
        return pos, vel, acc, yaw, prog
