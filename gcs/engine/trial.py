"""One trial of the campaign engine: gate -> fly the series of U_j while recording -> learn ->
store; and the trial's result rows. A mixin of `gcs.engine.campaign.Campaign`.

Early abort by deviation: with position-only setpoints a PX4 with default gains lags a fast
figure-eight by up to about a metre, so the deviation that aborts a trial is measured against
the learner's prediction of this trial's output (its model's response to U_j plus the estimated
repetitive disturbance, `predicted_output`), not against the desired path: the abort catches
the vehicle doing something the model did not expect (a gust, a failing motor, a bad estimate),
while the lag the learner is about to remove never aborts a default campaign.

A trial stopped by a transient cause (`gcs.engine.safety.policy`: link outage, gust deviation, mocap
glitch) is flown again, up to `safety.max_retries` times, once the vehicle has recovered: the
aborted attempt's recording is kept beside the trials (`interrupted_NNN/`) and its row, status
"aborted: <why> (flown again)", goes to `summary.json["final"]`, one row per attempt.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np

from gcs.engine.errors import CampaignError, TrialAborted
from gcs.engine.flight.pump import Program
from gcs.engine.safety.policy import policy_for
from gcs.engine.state import GateView, TrialResult

__all__ = ["TrialMixin", "final_table", "result_line"]


class TrialMixin:
    """The trial on `self` (a Campaign): grid, learner, pump, mocap, session."""

    async def run_trial(self) -> TrialResult:
        """Fly the next trial: gate, stream U_j while recording, learn, store. Takes off first
        when needed. Returns the trial's result (status "ok" or "aborted: <why>")."""
        self._require_connected()
        if self.next_j >= self.n_trials:
            raise CampaignError(f"all {self.n_trials} trials flown")
        async with self._busy("trial"):
            return await self._run_trial()

    async def _run_trial(self) -> TrialResult:
        self._abort_reason = None
        await self._ensure_hover()
        j = self.next_j
        gate_log: list[tuple] = []
        self.last_gate_log = gate_log
        start_point = np.asarray(self.grid.start, dtype=float)
        try:
            if self._hold_pos is None or np.linalg.norm(self._hold_pos - start_point) > 0.01:
                await self._goto(start_point)
            if self.series.yaw is not None:  # yaw following: at the first heading, at rest
                await self._turn_to(_wrap_deg(self._trial_yaw_deg(0) + self._yaw_offset))
            gate_rec = self.mocap.record()  # the dwell's mocap: the trial's start state
            try:
                gate_wait = await self._gate(j, gate_log)
            finally:
                dwell = gate_rec.stop()
        except TrialAborted as exc:
            return await self._finish_aborted(j, exc.reason, gate_log, None, None)
        keep = dwell.t >= gate_log[-1][0] - self.cfg.gate.dwell  # inside the passed dwell
        start = self._start(j, np.asarray(dwell.t)[keep], np.asarray(dwell.pos)[keep])
        x0 = None  # the start the learner corrects for (learner.initial_state_correction)
        if start is not None and self.cfg.learner.initial_state_correction:
            x0 = start["x0"]
            await self._input_for_start(j, x0)
        self._set_phase("trial", f"trial {j}: streaming U_{j}")
        self.events.emit("trial_start", f"trial {j} of {self.n_trials}", j=j)
        rec = self.mocap.record()
        self._recording = rec
        period = 1.0 / self.cfg.trajectory.stream_rate
        pred = self._predicted_path(self.U, x0)
        dev_max = [0.0]

        def monitor(k: int, now: float) -> str | None:
            reason = self._flight_monitor()
            if reason is not None:
                return reason
            latest = self.mocap.latest
            if latest is not None and prog.t0 is not None:
                i = min(max(round((latest.t - prog.t0) / period), 0), len(pred) - 1)
                dev = float(np.linalg.norm(np.asarray(latest.pos) - pred[i]))
                dev_max[0] = max(dev_max[0], dev)
                if dev > self.cfg.safety.max_deviation:
                    return (
                        f"deviation {dev:.2f} m from the predicted path > "
                        f"safety.max_deviation {self.cfg.safety.max_deviation} m"
                    )
            return None

        s = self.series  # feed-forward and heading (degrees, the autopilot's frame) per sample
        yaw = None if s.yaw is None else np.degrees(s.yaw) + self._yaw_offset
        prog = Program(s.pos, s.vel, monitor=monitor, record=True, acc=s.acc, yaw=yaw)
        reason = await self._run_program(prog)
        if reason is None:
            self._set_phase("return", f"trial {j}: back at the hover point")
            t_end = prog.t0 + float(self.grid.t_y[-1]) + 0.15
            while time.monotonic() < t_end:
                reason = self._flight_monitor()
                if reason is not None:
                    break
                await asyncio.sleep(0.02)
        self._recording = None
        trace = rec.stop()
        self.pump_late_ticks += prog.late_ticks
        if reason is not None:
            return await self._finish_aborted(
                j, reason, gate_log, trace, prog, gate_wait, dev_max[0]
            )
        return await self._learn(j, trace, prog, gate_log, gate_wait, dev_max[0], start, x0)

    async def _gate(self, j: int, gate_log: list[tuple]) -> float:
        """Hold at the start point until the initial-state gate passes; returns the wait [s]."""
        from mission.gate import InitialStateGate

        g = self.cfg.gate
        gate = InitialStateGate(radius=g.radius, speed=g.speed, dwell=g.dwell, timeout=g.timeout)
        t_start = time.monotonic()
        gate.reset(t_start, np.asarray(self.grid.start, dtype=float))
        self._set_phase("gate", f"trial {j}: waiting at the initial-state gate")
        try:
            while True:
                reason = self._flight_monitor()
                if reason is not None:
                    raise TrialAborted(reason)
                now = time.monotonic()
                latest = self.mocap.latest
                vel = np.asarray(self.vehicle.status.velocity, dtype=float)
                if not np.all(np.isfinite(vel)):
                    vel = np.full(3, np.inf)
                st = gate.update(now, np.asarray(latest.pos, dtype=float), vel)
                self._gate_view = GateView(
                    st.state, float(st.distance), float(st.speed), g.radius, g.speed,
                    float(st.dwell_left), float(st.elapsed),
                )  # fmt: skip
                gate_log.append(
                    (now, st.state, float(st.distance), float(st.speed), float(st.dwell_left))
                )
                if st.state == "PASS":
                    self.events.emit(
                        "gate", f"trial {j}: gate passed after {now - t_start:.1f} s", j=j,
                        wait_s=now - t_start,
                    )  # fmt: skip
                    return now - t_start
                if st.state == "TIMEOUT":
                    raise TrialAborted(
                        f"gate timeout after {g.timeout:g} s (distance {st.distance:.3f} m, "
                        f"speed {st.speed:.3f} m/s; gate.radius {g.radius} m, "
                        f"gate.speed {g.speed} m/s)"
                    )
                await asyncio.sleep(0.02)
        finally:
            pass

    def _start(self, j: int, t: np.ndarray, pos: np.ndarray) -> dict[str, np.ndarray] | None:
        """The trial's start, now that the gate passed, from the dwell's mocap samples ``t``
        (M,) [s, GCS monotonic] and ``pos`` (M, 3) NED [m]: with the commanded start
        ``setpoint`` (3,) [m], the time ``t_start`` [s] (now: the trial follows at once) and the
        model state ``x0`` (nx,) there relative to the nominal start
        (`mission.learning.start_state`, velocity from the positions). None, with a warning,
        when it cannot be estimated (no samples, a model without a state)."""
        from mission.learning import start_state

        setpoint = np.asarray(self.grid.start, dtype=float)
        t_start = time.monotonic()
        try:
            x0 = start_state(self.model, self.grid, setpoint, t, pos, t_start=t_start)
        except ValueError as exc:
            self._warn("learner", f"trial {j}: no start state from the gate's dwell ({exc})")
            return None
        return {"t": t, "pos": pos, "setpoint": setpoint, "t_start": np.array(t_start), "x0": x0}

    async def _input_for_start(self, j: int, x0: np.ndarray) -> None:
        """Fly the learner's input for the start `x0` (nx,) (`input_for_start`) in place of the
        planned U_j when its setpoints pass the checks; keep the planned one (and say why)
        otherwise."""
        fn = getattr(self.ilc, "input_for_start", None)
        try:
            U = None if fn is None else await asyncio.to_thread(fn, x0)
            if U is not None:
                self.series, self.U = self._checked_series(np.asarray(U, float)), U
                self.events.emit("learner", f"trial {j}: input for the measured start", j=j)
        except Exception as exc:  # LearnerError, SetpointError: fly U_j as planned
            self._warn("learner", f"trial {j}: keeping the planned input for this start: {exc}")

    def _predicted_path(self, U: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """The learner's prediction of this trial's NED path at the stream samples (M, 3), for a
        start at `x0` (nx,) when known."""
        grid = self.grid
        start_axes = np.asarray(grid.start, dtype=float)[list(grid.axes)]
        pred_y = _predicted_output(self.ilc, self.model, U, start_axes, x0)  # (N, ny) at t_y
        full = np.array(grid.y_desired_full, dtype=float)
        full[:, list(grid.axes)] = pred_y
        t = np.asarray(self.series.t, dtype=float)
        t_y = np.concatenate([[0.0], np.asarray(grid.t_y, dtype=float)])
        full = np.vstack([np.asarray(grid.start, dtype=float)[None, :], full])
        return np.stack([np.interp(t, t_y, full[:, i]) for i in range(3)], axis=1)

    async def _learn(self, j, trace, prog, gate_log, gate_wait, dev_max, start, x0) -> TrialResult:
        """Learn from the trial flown (`start`: its gate-window start, `x0` the start state the
        learner corrects for, None when off), keep it on disk and plan the next input."""
        from learner import metrics
        from mission.grid import resample

        self._set_phase("learn", f"trial {j}: learning")
        t, pos = trace.t, trace.pos
        try:
            # a gap the trial tolerated (mocap.max_age_s) is bridged by interpolation
            max_gap = max(0.25, 5 * self.grid.dt, self.cfg.mocap.max_age_s)
            Y = resample(t, pos, self.grid, max_gap=max_gap, t0=prog.t0)
        except ValueError as exc:
            return await self._finish_aborted(
                j, f"mocap did not cover the trial: {exc}", gate_log, trace, prog, gate_wait,
                dev_max,
            )  # fmt: skip
        yd = np.asarray(self.grid.y_desired)
        e_pos = float(metrics.position_error(Y, yd))
        e_win = float(metrics.position_error(Y, yd, window=np.asarray(self.grid.window_mask)))
        U_j = self.U
        before = self.ilc.state_dict()
        note = ""
        t_upd = time.perf_counter()
        try:
            U_next = await asyncio.to_thread(self.ilc.update, U_j, Y, x0=x0)
            update_ms = (time.perf_counter() - t_upd) * 1e3
            U_next = np.asarray(U_next, dtype=float)
            series_next = self._checked_series(U_next)
        except Exception as exc:  # LearnerError, SetpointError, anything: never fly it
            update_ms = (time.perf_counter() - t_upd) * 1e3
            with contextlib.suppress(Exception):
                self.ilc.load_state_dict(before)
            note = f"learner failed, keeping U_{j} for the next trial: {exc}"
            self._warn("learner", note)
            U_next, series_next = U_j, self.series
        self.events.emit("learner", f"trial {j}: update took {update_ms:.0f} ms", j=j,
                         update_ms=update_ms)  # fmt: skip
        result = self._make_result(j, "ok", e_pos, e_win, update_ms, gate_wait, len(t),
                                   len(prog.sent_t), dev_max, note)  # fmt: skip
        arrays = {
            "t_u": np.asarray(self.grid.t_u),
            "t_y": np.asarray(self.grid.t_y),
            "y_desired": yd,
            "U": U_j,
            "Y": Y,
            "E": yd - Y,
            "U_next": U_next,
        }
        for name, value in _learner_arrays(self.ilc).items():
            arrays[name] = value
        if start is not None:
            arrays["start"] = dict(start, used=np.array(x0 is not None))
        self._store(result, arrays, trace, prog, gate_log, U_next)
        self.U, self.series = U_next, series_next
        self._previous_path = pos
        self._current_path = np.zeros((0, 3))
        self._set_phase("hover", f"trial {j} done")
        return result

    def _make_result(self, j, status, e_pos, e_win, update_ms, gate_wait, n_mocap, n_sp,
                     dev_max, note="") -> TrialResult:  # fmt: skip
        ok = [r for r in self.results if r.ok and r.e_pos is not None]
        ratio = change = ratio_w = change_w = None
        if e_pos is not None and status == "ok":
            if ok:
                first, last = ok[0], ok[-1]
                ratio = e_pos / first.e_pos if first.e_pos else None
                change = (e_pos - last.e_pos) / last.e_pos if last.e_pos else None
                if first.e_pos_window and e_win is not None:
                    ratio_w = e_win / first.e_pos_window
                if last.e_pos_window and e_win is not None:
                    change_w = (e_win - last.e_pos_window) / last.e_pos_window
            else:
                ratio, ratio_w = 1.0, 1.0
        return TrialResult(
            j=j, status=status, e_pos=e_pos, e_pos_window=e_win, ratio=ratio,
            ratio_window=ratio_w, change=change, change_window=change_w,
            update_ms=update_ms, gate_wait_s=gate_wait, n_mocap=n_mocap, n_setpoints=n_sp,
            max_deviation=dev_max, learner_note=note,
        )  # fmt: skip

    async def _finish_aborted(self, j, reason, gate_log, trace, prog, gate_wait=math.nan,
                              dev_max=math.nan) -> TrialResult:  # fmt: skip
        if self._recording is not None:
            self._recording.stop()
            self._recording = None
        reason = await self._settle_takeover(reason)  # a pending mode change decided first
        interrupted = self._stop_requested and reason == "interrupted"
        attempts = self._attempts.get(j, 0) + 1
        self._attempts[j] = attempts
        retry = (
            policy_for(reason).retry and attempts <= self.cfg.safety.max_retries
            and not self._stop_requested
        )  # fmt: skip
        self._warn("abort", f"trial {j} aborted: {reason}", reason=reason)
        await self._after_abort(reason, retry)
        retry = retry and self._recovered()
        n_mocap = len(trace) if trace is not None else 0
        n_sp = len(prog.sent_t) if prog is not None else 0
        status = f"aborted: {reason}" + (" (flown again)" if retry else "")
        result = self._make_result(j, status, None, None, math.nan, gate_wait, n_mocap, n_sp,
                                   dev_max)  # fmt: skip
        arrays = {
            "t_u": np.asarray(self.grid.t_u),
            "t_y": np.asarray(self.grid.t_y),
            "y_desired": np.asarray(self.grid.y_desired),
            "U": self.U,
            "U_next": self.U,
        }
        if interrupted or retry:
            # Not a completed trial: keep what was recorded beside the trials and fly j again
            # (now when retried, on --resume when interrupted): no completed trial lost or
            # repeated. A retried attempt is a row of summary.json["final"].
            self._store_partial(j, reason, arrays, trace, prog, gate_log)
            if retry:
                self.results.append(result)
                self._write_final()
                n = self.cfg.safety.max_retries + 1
                self.events.emit(
                    "retry", f"trial {j} will be flown again (attempt {attempts + 1} of {n})", j=j
                )
            if trace is not None:
                self._previous_path = trace.pos
            return result
        self._store(result, arrays, trace, prog, gate_log, self.U)
        if trace is not None:
            self._previous_path = trace.pos
        return result

    def _store(self, result, arrays, trace, prog, gate_log, U_next) -> None:
        if self.session is not None:
            from gcs.engine.records import storage_lost, write_trial
            from gcs.session import StorageError

            arrays = dict(arrays, U_next=np.asarray(U_next, dtype=float))
            arrays.setdefault("window_mask", np.asarray(self.grid.window_mask))
            state = dict(self.ilc.state_dict())
            counters = self.mocap.stats.as_dict() if self.mocap is not None else None
            try:  # a trial counts ("ok" in the table) only once it is on disk
                write_trial(self.session, result, arrays, trace, prog, gate_log, state,
                            self.events.history, grid=self.grid,
                            mocap_stats=counters)  # fmt: skip
            except StorageError as exc:  # stop before the next trial; shutdown lands
                if exc.saved:
                    self.results.append(result)
                    self.next_j = result.j + 1
                self._warn("storage", storage_lost(exc))
                raise CampaignError(storage_lost(exc)) from None
        self.results.append(result)
        self.next_j = result.j + 1
        row = result.summary_row()
        del row["j"]
        self.events.emit(
            "trial_result",
            _result_line(result),
            level="info" if result.ok else "warning",
            j=result.j,
            e_pos_window=result.e_pos_window,
            **row,
        )

    def _store_partial(self, j, reason, arrays, trace, prog, gate_log) -> None:
        if self.session is not None:
            from gcs.engine.records import write_partial

            write_partial(self.session, j, reason, arrays, trace, prog, gate_log)
        self.events.emit("abort", f"trial {j} stopped; its recording is kept as partial",
                         level="warning", j=j)  # fmt: skip


def _wrap_deg(deg: float) -> float:
    """An angle in [-180, 180) [deg]."""
    return (deg + 180.0) % 360.0 - 180.0


def _predicted_output(ilc, model, U: np.ndarray, start: np.ndarray, x0=None) -> np.ndarray:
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


def _learner_arrays(ilc) -> dict[str, np.ndarray]:
    out = {}
    d = getattr(ilc, "disturbance", None)
    if d is not None:
        out["D_hat"] = np.asarray(d, dtype=float)
    p = getattr(ilc, "covariance", None)
    if p is not None:
        out["P"] = np.asarray(p, dtype=float)
    return out


def _result_from_row(row) -> TrialResult:
    if isinstance(row, TrialResult):
        return row
    get = row.get if isinstance(row, dict) else lambda k, d=None: getattr(row, k, d)
    um = get("update_ms")
    return TrialResult(
        j=int(get("j")),
        status=str(get("status")),
        e_pos=get("e_pos"),
        e_pos_window=get("e_pos_window"),
        ratio=get("ratio"),
        ratio_window=get("ratio_window"),
        change=get("change"),
        change_window=get("change_window"),
        update_ms=math.nan if um is None else float(um),
    )


def _fmt(x, spec: str, scale: float = 1.0, none: str = "-") -> str:
    return (
        none
        if x is None or (isinstance(x, float) and not math.isfinite(x))
        else format(x * scale, spec)
    )


def _result_line(r: TrialResult) -> str:
    return (
        f"j={r.j:<3d} e_pos={_fmt(r.e_pos, '.4f')} m  ratio={_fmt(r.ratio, '.1f', 100)} %  "
        f"change={_fmt(r.change, '+.1f', 100)} %  update={_fmt(r.update_ms, '.0f')} ms  "
        f"{r.status}"
    )


def result_line(r: TrialResult) -> str:
    """One printable line per trial: j, e_pos, ratio, change, update time, status."""
    return _result_line(r)


def final_table(results: list[TrialResult]) -> str:
    """The campaign's learning table like Table 4.5 of the reference: the whole trajectory
    (shape + splines) and the main shape only, ratio and change in percent."""
    lines = [
        f"{'trajectory':<20}{'j':>4}{'e_pos [m]':>12}{'ratio [%]':>12}{'change [%]':>12}  status",
    ]
    for title, e_key, r_key, c_key in (
        ("shape + splines", "e_pos", "ratio", "change"),
        ("shape only", "e_pos_window", "ratio_window", "change_window"),
    ):
        for i, r in enumerate(results):
            lines.append(
                f"{title if i == 0 else '':<20}{r.j:>4}{_fmt(getattr(r, e_key), '.4f'):>12}"
                f"{_fmt(getattr(r, r_key), '.1f', 100):>12}"
                f"{_fmt(getattr(r, c_key), '+.1f', 100):>12}  {r.status}"
            )
    return "\n".join(lines)
