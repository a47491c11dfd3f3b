"""From a flown trial to what is learned: the measured output on the ILC grid, the errors, the
learning step (`mission.learning.learning_step`, in a worker thread) and the trial's result
and arrays. Stores nothing and commands nothing."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.engine import results as rs
from gcs.engine.safety.policy import Abort, Cause
from gcs.engine.state import TrialResult

__all__ = ["Learned", "learn_from"]


@dataclass(frozen=True)
class Learned:
    """A learned trial: its `result`, the `arrays` of its record (t_u, t_y, y_desired, U, Y, E,
    U_next, the learner's D_hat and P, the start), the next input `U_next` (N, ny) and its
    checked setpoint series `series_next`."""

    result: TrialResult
    arrays: dict[str, Any]
    U_next: np.ndarray
    series_next: Any


async def learn_from(run, plan, ilc, results, series) -> Learned | Abort:
    """Learn from `run` (`gcs.engine.trial.TrialRun`) flown with the plan's grid: a COVERAGE
    abort when mocap did not cover the trial, else the learned trial. `results` are the
    trials recorded before (for the ratios), `series` U_j's series (kept when the update is
    refused). The learner `ilc` is updated in place (rolled back when refused)."""
    from learner import metrics
    from mission.grid import CoverageError, resample
    from mission.learning import learning_step

    grid, j = plan.grid, run.inp.j
    t, pos = run.trace.t, run.trace.pos
    try:
        # a gap the trial tolerated (mocap.max_age_s) is bridged by interpolation
        max_gap = max(0.25, 5 * grid.dt, plan.cfg.mocap.max_age_s)
        Y = resample(t, pos, grid, max_gap=max_gap, t0=run.prog.t0)
    except CoverageError as exc:
        return Abort(Cause.COVERAGE, f"mocap did not cover the trial: {exc}")
    yd = np.asarray(grid.y_desired)
    e_pos = float(metrics.position_error(Y, yd))
    e_win = float(metrics.position_error(Y, yd, window=np.asarray(grid.window_mask)))
    t_upd = time.perf_counter()
    step = await asyncio.to_thread(learning_step, ilc, run.U, Y, x0=run.x0, check=plan.series, j=j)
    update_ms = (time.perf_counter() - t_upd) * 1e3
    result = rs.make_result(
        results, j, "ok", e_pos, e_win, update_ms, run.gate_wait, len(t),
        len(run.prog.sent_t), run.dev_max, step.note,
    )  # fmt: skip
    arrays = {"t_u": np.asarray(grid.t_u), "t_y": np.asarray(grid.t_y), "y_desired": yd,
              "U": run.U, "Y": Y, "E": yd - Y, "U_next": step.U_next,
              **rs.learner_arrays(ilc)}  # fmt: skip
    if run.start is not None:
        arrays["start"] = dict(run.start, used=np.array(run.x0 is not None))
    series_next = step.checked if step.learned else series
    return Learned(result, arrays, step.U_next, series_next)


def with_learner_params(plan, ilc, limits, values: dict[str, Any]):
    """(`plan` with its `[learner]` keys changed by `values`, a learner for it that keeps
    `ilc`'s state: D_hat, P, j, last input), validated like the configuration (ConfigError
    naming the key); `limits` the vehicle's (`gcs.px4.limits`) or None."""
    from mission.config import config_to_toml, load_config

    overrides = {f"learner.{k}": v for k, v in values.items()}
    new = plan.with_config(load_config(config_to_toml(plan.cfg), overrides))
    fresh = new.new_learner(limits)
    if int(getattr(ilc, "iteration", 0)) > 0:
        fresh.load_state_dict(ilc.state_dict())
    return new, fresh
