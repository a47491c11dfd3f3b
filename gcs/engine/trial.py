"""One trial as data in, data out: to the start point, the initial-state gate, the stream of
U_j's setpoints while mocap records, the tail; it stops at the first `Abort` and decides
nothing (the campaign asks the policy what to do about it).

Early abort by deviation: with position-only setpoints a PX4 with default gains lags a fast
figure-eight by up to about a metre, so the deviation that aborts a trial is measured against
the learner's prediction of this trial's output (its model's response to U_j plus the estimated
repetitive disturbance, `predicted_output`), not against the desired path: the abort catches
the vehicle doing something the model did not expect (a gust, a failing motor, a bad estimate),
while the lag the learner is about to remove never aborts a default campaign.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.engine.flight.flight import Flight, wrap_deg
from gcs.engine.flight.pump import Program
from gcs.engine.safety.policy import Abort, Cause
from gcs.engine.state import GateView

__all__ = [
    "DeviationWatch", "Trial", "TrialInput", "TrialRun", "predicted_output", "wait_at_gate",
]  # fmt: skip

TAIL_S = 0.15
"""Recording goes on this long past the last output sample [s]."""


@dataclass(frozen=True)
class TrialInput:
    """What trial `j` flies: U (N, ny) on the learning axes [m, NED] and its checked setpoint
    series (`mission.setpoints.SetpointSeries`)."""

    j: int
    U: np.ndarray
    series: Any


@dataclass
class TrialRun:
    """What a trial flew and recorded.

    `U`, `series`: the input flown (the learner's input for the measured start may have
    replaced the planned one); `gate_log` rows (t [s], state, distance [m], speed [m/s],
    dwell left [s]); `gate_wait` [s]; `trace` the trial's mocap (`gcs.mocap.client.MocapTrace`,
    None if it never streamed); `prog` the program sent (its `sent_*`, `t0`); `dev_max` the
    largest deviation from the predicted path [m]; `start` the gate-window start record and `x0`
    the start state the learner corrects for (None when off); `abort` what stopped it."""

    inp: TrialInput
    U: np.ndarray
    series: Any
    gate_log: list[tuple] = field(default_factory=list)
    gate_wait: float = math.nan
    trace: Any = None
    prog: Program | None = None
    dev_max: float = math.nan
    start: dict[str, np.ndarray] | None = None
    x0: np.ndarray | None = None
    abort: Abort | None = None
    notes: list[str] = field(default_factory=list)


class DeviationWatch:
    """A program's monitor: the flight's watch, then the newest mocap position against
    `reference` (M, 3) NED [m] at the stream samples (`period` [s] apart from the program's
    `t0`): beyond `limit` [m] a DEVIATION abort, only while PX4 reports Offboard (out of it
    the setpoints do not steer the vehicle: the mode watch confirms a pilot, or lands after
    heartbeats the target contradicts). `largest` is the largest deviation seen [m]; set
    `prog` to the program it watches."""

    def __init__(self, flight: Flight, reference, limit: float, period: float, what: str):
        self.flight, self.reference, self.limit, self.period = flight, reference, limit, period
        self.what = what
        self.prog: Program | None = None
        self.largest = 0.0

    def __call__(self, k: int, now: float) -> Abort | None:
        flight = self.flight
        if (abort := flight.problem()) is not None:
            return abort
        latest, prog = flight.mocap.latest, self.prog
        if latest is None or prog is None or prog.t0 is None:
            return None
        if flight.vehicle.status.flight_mode != "OFFBOARD":
            return None  # left offboard: the mode watch decides (a pilot, or forged heartbeats)
        i = min(max(round((latest.t - prog.t0) / self.period), 0), len(self.reference) - 1)
        dev = float(np.linalg.norm(np.asarray(latest.pos) - self.reference[i]))
        self.largest = max(self.largest, dev)
        if dev > self.limit:
            return Abort(
                Cause.DEVIATION, f"deviation {dev:.2f} m from the {self.what} > {self.limit:.2f} m"
            )
        return None


class Trial:
    """One trial on `flight` with the campaign's `learner` (read only: its prediction and its
    input for a measured start) and `plan` (`mission.plan.Plan`), of `n_trials`.

    `on_gate(GateView)` and `on_recording(recorder | None)` let views follow it live; `gate`
    the `mission.hover.GateFit` to fly with (None: `[gate]` and `safety.max_deviation` as
    configured)."""

    def __init__(
        self, plan, flight: Flight, learner, n_trials: int, on_gate=None, on_recording=None,
        gate=None,
    ):  # fmt: skip
        from mission.hover import fit_gate

        self.plan, self.flight, self.learner, self.n_trials = plan, flight, learner, n_trials
        self.gate = gate or fit_gate(plan.cfg.gate, plan.cfg.safety, None)
        self.on_gate = on_gate or (lambda view: None)
        self.on_recording = on_recording or (lambda rec: None)

    async def fly(self, inp: TrialInput) -> TrialRun:
        flight, cfg = self.flight, self.plan.cfg
        run = TrialRun(inp, inp.U, inp.series)
        start_point = flight.start
        hold = flight.hold_pos
        away = hold is None or np.linalg.norm(hold - start_point) > 0.01
        if away and (abort := await flight.goto(start_point)) is not None:
            return self._stopped(run, abort)
        if run.series.yaw is not None:  # yaw following: at the first heading, at rest
            heading = math.degrees(float(run.series.yaw[0]))
            await flight.turn_to(wrap_deg(heading + flight.yaw_offset))
        gate_rec = flight.mocap.record()  # the dwell's mocap: the trial's start state
        try:
            abort = await self._gate(inp.j, run)
        finally:
            dwell = gate_rec.stop()
        if abort is not None:
            return self._stopped(run, abort)
        keep = dwell.t >= run.gate_log[-1][0] - cfg.gate.dwell  # inside the passed dwell
        run.start = self._start(inp.j, np.asarray(dwell.t)[keep], np.asarray(dwell.pos)[keep])
        if run.start is not None and cfg.learner.initial_state_correction:
            run.x0 = run.start["x0"]
            await self._input_for_start(run)
        return await self._stream(run)

    def _stopped(self, run: TrialRun, abort: Abort) -> TrialRun:
        run.abort = abort
        return run

    async def _gate(self, j: int, run: TrialRun) -> Abort | None:
        abort, run.gate_wait = await wait_at_gate(
            self.flight, j, run.gate_log, self.on_gate, self.gate
        )
        return abort

    def _start(self, j: int, t: np.ndarray, pos: np.ndarray) -> dict[str, np.ndarray] | None:
        """The trial's start, now that the gate passed, from the dwell's mocap samples ``t``
        (M,) [s, GCS monotonic] and ``pos`` (M, 3) NED [m]: with the commanded start
        ``setpoint`` (3,) [m], the time ``t_start`` [s] (now: the trial follows at once) and the
        model state ``x0`` (nx,) there relative to the nominal start
        (`mission.learning.start_state`, velocity from the positions). None, with a warning,
        when it cannot be estimated (no samples, a model without a state)."""
        from mission.learning import start_state

        setpoint = self.flight.start
        t_start = self.flight.clock.now()
        try:
            x0 = start_state(self.plan.model, self.plan.grid, setpoint, t, pos, t_start=t_start)
        except ValueError as exc:
            self.flight.warn("learner", f"trial {j}: no start state from the gate's dwell ({exc})")
            return None
        return {"t": t, "pos": pos, "setpoint": setpoint, "t_start": np.array(t_start), "x0": x0}

    async def _input_for_start(self, run: TrialRun) -> None:
        """Fly the learner's input for the start `run.x0` (`input_for_start`) in place of the
        planned U_j when its setpoints pass the checks; keep the planned one (and say why)
        otherwise."""
        j = run.inp.j
        fn = getattr(self.learner, "input_for_start", None)
        try:
            U = None if fn is None else await asyncio.to_thread(fn, run.x0)
            if U is not None:
                run.series, run.U = self.plan.series(np.asarray(U, float)), U
                self.flight.events.emit("learner", f"trial {j}: input for the measured start", j=j)
        except Exception as exc:  # LearnerError, SetpointError: fly U_j as planned
            why = f"trial {j}: keeping the planned input for this start: {exc}"
            self.flight.warn("learner", why)

    async def _stream(self, run: TrialRun) -> TrialRun:
        """Stream the series while mocap records, then the tail; deviation watched."""
        flight, cfg, j = self.flight, self.plan.cfg, run.inp.j
        flight.set_phase("trial", f"trial {j}: streaming U_{j}")
        flight.events.emit("trial_start", f"trial {j} of {self.n_trials}", j=j)
        rec = flight.mocap.record()
        self.on_recording(rec)
        period = 1.0 / cfg.trajectory.stream_rate
        pred = self.predicted_path(run.U, run.series, run.x0)
        watch = DeviationWatch(flight, pred, self.gate.max_deviation, period, "predicted path")

        s = run.series  # feed-forward and heading (degrees, the autopilot's frame) per sample
        yaw = None if s.yaw is None else np.degrees(s.yaw) + flight.yaw_offset
        prog = Program(s.pos, s.vel, monitor=watch, record=True, acc=s.acc, yaw=yaw)
        run.prog = watch.prog = prog
        abort = await flight.run_program(prog)
        run.dev_max = watch.largest
        if abort is None:
            flight.set_phase("return", f"trial {j}: back at the hover point")
            t_end = prog.t0 + float(self.plan.grid.t_y[-1]) + TAIL_S
            while flight.clock.now() < t_end:
                if (abort := flight.problem()) is not None:
                    break
                await flight.clock.sleep(0.02)
        self.on_recording(None)
        run.trace = rec.stop()
        flight.late_ticks += prog.late_ticks
        run.abort = abort
        return run

    def predicted_path(self, U: np.ndarray, series, x0: np.ndarray | None = None) -> np.ndarray:
        """The learner's prediction of this trial's NED path at the stream samples (M, 3), for a
        start at `x0` (nx,) when known."""
        grid = self.plan.grid
        start_axes = np.asarray(grid.start, dtype=float)[list(grid.axes)]
        pred_y = predicted_output(self.learner, self.plan.model, U, start_axes, x0)  # (N, ny)
        full = np.array(grid.y_desired_full, dtype=float)
        full[:, list(grid.axes)] = pred_y
        t = np.asarray(series.t, dtype=float)
        t_y = np.concatenate([[0.0], np.asarray(grid.t_y, dtype=float)])
        full = np.vstack([np.asarray(grid.start, dtype=float)[None, :], full])
        return np.stack([np.interp(t, t_y, full[:, i]) for i in range(3)], axis=1)


def predicted_output(ilc, model, U: np.ndarray, start: np.ndarray, x0=None) -> np.ndarray:
    """What this trial's output (N, ny) is expected to be.

    Before any data the learner's own prediction is Y_d (its error model assumes the nominal
    input is tracked), which says nothing about the lag; so the model's response to U from rest
    at the start point `start` (ny,) is used: start + F (U - start). Once a trial has been
    learned from, `ilc.predicted_output(U)` (measured output plus the model's response to the
    input change, or Y_d + F (U - U_nom) + D_hat for K-ILC) is used, for a start at `x0`
    (nx,) when known.
    """
    if int(getattr(ilc, "iteration", 0)) == 0 or not hasattr(ilc, "predicted_output"):
        return start + np.asarray(model.predict(U - start), dtype=float)
    return np.asarray(ilc.predicted_output(U, x0=x0), dtype=float)


async def wait_at_gate(flight: Flight, j: int, log: list[tuple], on_view=None, fit=None):
    """Hold at `flight.start` until the initial-state gate (`mission.gate`, `[gate]`, its
    radius and speed from `fit`, a `mission.hover.GateFit`, when given) passes;
    (None, the wait [s]) then, or (the Abort that stopped it: a GATE timeout or the flight's
    watch, NaN). Appends (t [s], state, distance [m], speed [m/s], dwell left [s]) to `log`
    at every poll; `on_view(GateView)` follows it live."""
    from mission.gate import InitialStateGate

    g = flight.cfg.gate
    radius, speed = (g.radius, g.speed) if fit is None else (fit.radius, fit.speed)
    clock = flight.clock
    gate = InitialStateGate(radius=radius, speed=speed, dwell=g.dwell, timeout=g.timeout)
    t_start = clock.now()
    gate.reset(t_start, flight.start)
    flight.set_phase("gate", f"trial {j}: waiting at the initial-state gate")
    while True:
        if (abort := flight.problem()) is not None:
            return abort, math.nan
        now = clock.now()
        vel = np.asarray(flight.vehicle.status.velocity, dtype=float)
        if not np.all(np.isfinite(vel)):
            vel = np.full(3, np.inf)
        st = gate.update(now, np.asarray(flight.mocap.latest.pos, dtype=float), vel)
        if on_view is not None:
            on_view(GateView(
                st.state, float(st.distance), float(st.speed), radius, speed,
                float(st.dwell_left), float(st.elapsed),
            ))  # fmt: skip
        log.append((now, st.state, float(st.distance), float(st.speed), float(st.dwell_left)))
        if st.state == "PASS":
            wait = now - t_start
            flight.events.emit(
                "gate", f"trial {j}: gate passed after {wait:.1f} s", j=j, wait_s=wait
            )
            return None, wait
        if st.state == "TIMEOUT":
            return Abort(
                Cause.GATE,
                f"gate timeout after {g.timeout:g} s (distance {st.distance:.3f} m, "
                f"speed {st.speed:.3f} m/s; gate {radius:.3f} m, {speed:.3f} m/s)",
            ), math.nan
        await clock.sleep(0.02)
