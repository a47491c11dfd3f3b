"""Flying one run of a `gcs study` on the in-process simulated vehicle, faster than real time.

No MAVLink: each trial is flown by `tools.sim_trial` on the physics + PX4-like controller core of
`mockpx4`, with the plan a flight flies (`mission.plan.build_plan`: trajectory, grid, geofence,
model, learner, U_0's setpoint series checked), the mission's setpoints, gate and resampling,
and the learning step of a flight (`mission.learning.learning_step`). `fly_run` turns a
`RunSpec` into a `RunResult`: the run's summary (`summarize`) and one session record per trial
(`TrialRecorder`, the `gcs.session` format, so `gcs report` works on it).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.study.spec import RunResult, RunSpec

if TYPE_CHECKING:
    from learner import LiftedModel
    from mission.config import Config
    from mission.grid import IlcGrid
    from mission.trajectory import Trajectory
    from tools.sim_trial import FlownTrial, TrialOutcome


def _build(
    cfg: Config, model_toml: str | None, csv_text: str | None
) -> tuple[Trajectory, IlcGrid, LiftedModel, Any]:
    """Trajectory, ILC grid, lifted model and fresh learner of `cfg`, from the checked plan a
    flight flies (`mission.plan.build_plan`; SetpointError if U_0's setpoint series fails the
    checks). `model_toml`: the model-file text (None: the default model of the mode flown);
    `csv_text`: that of `trajectory.file`. With `learner.limits = "vehicle"` the simulated
    vehicle's PX4 limits bound the learner's input (`mission.limits`)."""
    from mission.plan import build_plan

    plan = build_plan(cfg, csv_text=csv_text, model_text=model_toml)
    learner = plan.learner
    if cfg.learner.limits == "vehicle":
        from mission.limits import vehicle_limits
        from tools.sim_trial import vehicle_params

        limits = vehicle_limits(cfg.learner, vehicle_params(cfg), "the simulated vehicle")
        learner = plan.new_learner(limits=limits)
    return plan.trajectory, plan.grid, plan.model, learner


def _key_of(cfg: Config) -> str:
    """The correction-library key of the trajectory of `cfg` (`learner.corrections`)."""
    from learner.corrections import trajectory_key

    t = cfg.trajectory
    return trajectory_key(
        shape=t.shape,
        scale=t.scale,
        altitude=t.altitude,
        loops=t.loops,
        axes=t.axes,
        hover_ne=t.hover_ne,
        spline_time=t.spline_time,
    )


def fly_run(spec: RunSpec, on_trial: Callable[[Any], None] | None = None) -> RunResult:
    """Fly one run (optionally after a pre-training run at another speed) with the seed it
    carries and return it as data (`RunResult`). Reads and writes no file, so it runs the same
    in this process, a local pool or on a cluster worker; the client writes the session
    (`gcs.study.output.write_run`). `on_trial` gets each trial's record as it completes.
    Raises SetpointError if U_0's setpoint series fails the mission's checks (`_build`)."""
    from learner.corrections import Correction, CorrectionLibrary, knots_of
    from mission.config import config_to_toml, load_config
    from tools.sim_trial import CampaignOptions, run_campaign

    wall0 = time.perf_counter()
    cfg = load_config(spec.config_toml)
    opts = spec.options
    seed = spec.seed
    library = CorrectionLibrary.from_arrays(spec.library) if spec.library else CorrectionLibrary()
    uses_library = bool(opts["library"])
    learned: list[Any] = []  # corrections added to the library by this run
    key = _key_of(cfg)
    pre_trials: list[Any] = []
    if opts["pretrain_omega"] > 0:
        slow = load_config(config_to_toml(cfg), {"trajectory.omega": float(opts["pretrain_omega"])})
        straj, sgrid, smodel, slearner = _build(slow, spec.model_toml, spec.trajectory_csv)
        pre_trials = run_campaign(
            slow,
            sgrid,
            smodel,
            slearner,
            CampaignOptions(
                iterations=opts["pretrain_iterations"],
                floor_trials=0,
                seed=seed,
                initial_offset=opts["initial_offset"],
            ),
        )
        last = [t for t in pre_trials if t.U_next is not None][-1]
        learned.append(
            Correction.from_learning(
                key,
                slow.trajectory.omega,
                sgrid.t_u,
                knots_of(straj.duration, straj.window),
                sgrid.y_desired,
                last.U_next,
                iterations=len(pre_trials),
                e_pos=last.e_pos,
            )
        )
        library.add(learned[-1])
    traj, grid, model, learner = _build(cfg, spec.model_toml, spec.trajectory_csv)
    U0 = None
    if opts["pretrain_omega"] > 0 or uses_library:
        U0 = library.initial_input(
            key,
            cfg.trajectory.omega,
            grid.t_u,
            knots_of(traj.duration, traj.window),
            grid.y_desired,
            method=opts["transfer"],
        )
    recorder = TrialRecorder(grid, on_trial)
    trials = run_campaign(
        cfg,
        grid,
        model,
        learner,
        CampaignOptions(
            iterations=opts["iterations"],
            initial_offset=opts["initial_offset"],
            floor_trials=opts["floor_trials"],
            U0=U0,
            seed=seed,
            bias_wind=opts["bias_wind"],
            bias_fixed=opts["bias_direction"] == "fixed",
            gust=opts["gust"],
            gust_s=opts["gust_s"],
        ),
        on_trial=recorder.add,
    )
    if uses_library:
        final = [t for t in trials if t.U_next is not None]
        if final:
            learned.append(
                Correction.from_learning(
                    key,
                    cfg.trajectory.omega,
                    grid.t_u,
                    knots_of(traj.duration, traj.window),
                    grid.y_desired,
                    final[-1].U_next,
                    iterations=len(final),
                    e_pos=final[-1].e_pos,
                )
            )
    summary = summarize(spec, grid, trials, pre_trials, time.perf_counter() - wall0)
    return RunResult(spec.name, summary, recorder.records, learned if uses_library else [])


def summarize(
    spec: RunSpec,
    grid: IlcGrid,
    trials: list[TrialOutcome],
    pre: list[TrialOutcome],
    wall_s: float,
) -> dict[str, Any]:
    """The numbers of one run: e_pos per learning trial [m] (whole and window), ratios,
    the iteration reaching 2 %, the converged error (mean e_pos of the final input flown again
    in the floor trials; without them, of the last 3 learning trials), the
    non-repetitive floor (mean distance between two flights of the same final input / sqrt 2,
    averaged over all pairs of floor trials),
    update times [ms], wall time [s]."""
    from learner import metrics

    learn = [t for t in trials if not t.floor]
    floor = [t for t in trials if t.floor and t.flight.Y is not None]
    e = [t.e_pos for t in learn]
    ew = [t.e_pos_window for t in learn]
    e0 = e[0] if e and math.isfinite(e[0]) and e[0] > 0 else float("nan")
    ratio = [x / e0 for x in e]
    fe = [t.e_pos for t in floor]
    tail = fe if fe else [x for x in e[1:][-3:] if math.isfinite(x)]
    converged = float(np.mean(tail)) if tail else float("nan")
    floor_m = float("nan")
    if len(floor) >= 2:
        pairs = itertools.combinations([t.flight.Y for t in floor], 2)
        floor_m = float(np.mean([metrics.position_error(a, b) for a, b in pairs])) / math.sqrt(2)
    j2 = next((j for j, r in enumerate(ratio) if r <= 0.02), None)
    ms = [t.update_ms for t in learn if t.update_ms > 0]
    return {
        "name": spec.name,
        "swept": spec.swept,
        "options": spec.options,
        "seed": spec.seed,
        "N": int(grid.n_samples),
        "ny": int(grid.ny),
        "e_pos": e,
        "e_pos_window": ew,
        "ratio": ratio,
        "status": [t.flight.status for t in learn],
        "j_2pct": j2,
        "converged": converged,
        "floor": floor_m,
        "floor_e_pos": [t.e_pos for t in floor],
        "converged_over_floor": converged / floor_m if floor_m > 0 else float("nan"),
        "update_ms_median": float(np.median(ms)) if ms else float("nan"),
        "update_ms_max": float(np.max(ms)) if ms else float("nan"),
        "pretrain_e_pos": [t.e_pos for t in pre],
        "wall_s": wall_s,
    }


def _start_record(flight: FlownTrial, x0: np.ndarray) -> dict[str, np.ndarray]:
    """The trial's start as a campaign records it (`gcs.session`, ``start.npz``): the dwell's
    mocap samples on the trial clock, the gate's setpoint, u(0) at t = 0 and the ``x0`` used."""
    return {
        "t": flight.gate_t,
        "pos": flight.gate_pos,
        "setpoint": flight.setpoint,
        "t_start": np.array(0.0),
        "x0": x0,
        "used": np.array(True),
    }


class TrialRecorder:
    """Turns each trial of a run (`tools.sim_trial.TrialOutcome`) into its session record
    (`gcs.session.TrialRecord`) as it completes, kept in `records` and passed to `on_trial`.

    Learning trials get the usual summary row (ratio and change against the learning
    trials); the floor trials (the final input flown again without learning) follow them with
    ``meta.floor = true``."""

    def __init__(self, grid: IlcGrid, on_trial: Callable[[Any], None] | None = None) -> None:
        self.grid = grid
        self.on_trial = on_trial
        self.records: list[Any] = []
        self.e: list[float] = []
        self.axes = tuple("ned"[i] for i in grid.axes)

    def add(self, t: TrialOutcome) -> None:
        """Record trial `t` (in the order flown) and pass its record to `on_trial`."""
        from gcs.session import TrialRecord

        ok = t.flight.Y is not None and math.isfinite(t.e_pos)
        e0 = self.e[0] if self.e else (t.e_pos if ok else None)
        ratio = None if not ok or not e0 else t.e_pos / e0
        prev = self.e[-1] if self.e else None
        change = None if not ok or prev is None or not prev else (t.e_pos - prev) / prev
        if not t.floor:
            self.e.append(t.e_pos if ok else float("nan"))
        state = {k: np.asarray(v) for k, v in t.learner_state.items()}
        f = t.flight
        rec = TrialRecord(
            j=t.j,
            status=f.status,
            t_u=self.grid.t_u,
            t_y=self.grid.t_y,
            U=t.U,
            e_pos=t.e_pos if ok else None,
            ratio=ratio,
            change=change,
            update_ms=t.update_ms if t.U_next is not None else None,
            Y=f.Y,
            E=None if f.Y is None else f.Y - self.grid.y_desired,
            y_desired=self.grid.y_desired,
            D_hat=state.get("D_hat") if state.get("D_hat", np.zeros(0)).ndim == 2 else None,
            window_mask=self.grid.window_mask,
            U_next=t.U_next,
            axes=self.axes,
            learner_state=state,
            mocap={"t": f.t_mocap, "pos": f.pos_mocap, "q": f.q_mocap, "t_source": f.t_mocap}
            if f.t_mocap.size
            else None,
            setpoints={"t": f.t_sp, "pos": f.pos_sp, "vel": f.vel_sp} if f.t_sp.size else None,
            start=None if t.x0 is None else _start_record(f, t.x0),
            meta={
                "floor": bool(t.floor),
                "e_pos_window": t.e_pos_window if ok else None,
                "initial_offset": [float(x) for x in t.offset],
                "start_pos": [float(x) for x in f.start_pos],
                "x0_correction": t.x0 is not None,
                "learner_note": t.note,
                "gate_s": f.gate_s,
                "simulated": True,
            },
        )
        self.records.append(rec)
        if self.on_trial is not None:
            self.on_trial(rec)
