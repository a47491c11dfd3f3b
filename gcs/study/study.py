"""`gcs study`: learning campaigns on the in-process simulated vehicle, faster than real time.

No MAVLink: each trial is flown by `tools.sim_trial` on the physics + PX4-like controller core of
`mockpx4`, with the mission's trajectory, grid, setpoints, gate and resampling and the learner
built as `gcs fly` builds it. Every run is written in the session format (`gcs.session`), so
`gcs report` works on it.

Configuration: one TOML file with the mission tables (`[trajectory]`, `[learner]`, `[sim]`, ...;
see `mission/defaults.toml`) on top of the study's defaults (the reference's simulation case:
figure-eight, s = 3 m, omega = 1 rad/s, f_ILC = 20 Hz, 3D, light turbulence), plus two tables
of its own::

    [study]
    iterations = 25                  # trials after j = 0
    jobs = 2                         # runs flown in parallel (processes; --executor local)
    initial_offset = 0.0             # m: random initial offset of each trial (0 = none)
    bias_wind = 0.0                  # m/s: steady wind from the gate wait to the trial's end
    bias_direction = "random"        #   (start offsets from a bias): "random" direction each
                                     #   trial, or "fixed" (one, in every trial: it repeats)
    gust = 0.0                       # m/s: gust, random direction each trial, during the last
    gust_s = 0.5                     #   gust_s s of the gate's dwell (start offsets and speed)
    floor_trials = 6                 # fly the final input again: the non-repetitive floor
    pretrain_omega = 0.0             # rad/s > 0: learn first at this speed, start from its
    pretrain_iterations = 6          #   time-scaled correction (learn slow, then fly fast)
    transfer = "derivatives"         # "derivatives" | "amplitude" | "time" (learner.corrections)
    library = ""                     # correction library (.npz): read if present, updated after
    seed = -1                        # simulator/noise/offset seed (-1: the config's sim.seed)
    model = "identify"               # "identify": fit the closed loop on the simulator first (as
                                     #   `gcs identify --sim`); "config": the [model] of the config

    [sweep]                          # one run per combination (Cartesian product)
    "learner.w_du" = [0.1, 0.6, 2.0]

Sweep keys are dotted config keys (`learner.sigma`, `trajectory.omega`, `study.initial_offset`,
...), short names (`w_du`, `sigma`, `eta`, `p0`, `f_ilc`, `algorithm`, `omega`/`speed`) or
`sigma_eta` (sets sigma = value * eta). Output: DIR is the session of a single run; with a sweep
every run is a session DIR/<run>/ and DIR holds `comparison.md` / `comparison.csv` (with a
Table 3.3 per run) and `learning_curves.png/.svg`, `error_curves.png/.svg` (like Figs 3.23/3.24)
(`gcs.study.output`).

Where runs fly (`gcs.study.executors`, `gcs.study.sweep`): `--executor local` (here, or a pool of
`--jobs` processes) or `--executor dask --scheduler ADDRESS` (a dask.distributed cluster, one
task per run; the optional extra ``kilc-gcs[cluster]``). Either way a run is a `RunSpec` of
plain data carrying its seed and every file it needs, flown by `fly_run` without touching a
file, and its `RunResult` comes back to this process, which writes the session: workers need
no shared filesystem, and both executors give the same numbers. A run that fails is reported
with its configuration and traceback while the others go on; `--resume DIR` skips the runs
whose sessions are complete.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from gcs.study.executors import CLUSTER_EXTRA

STUDY_DEFAULTS: dict[str, Any] = {
    "iterations": 25,
    "jobs": 2,
    "initial_offset": 0.0,
    "bias_wind": 0.0,
    "bias_direction": "random",
    "gust": 0.0,
    "gust_s": 0.5,
    "floor_trials": 6,
    "pretrain_omega": 0.0,
    "pretrain_iterations": 6,
    "transfer": "derivatives",
    "library": "",
    "model": "identify",
    "seed": -1,
}
"""`[study]` keys and defaults (seed -1: the config's `sim.seed`)."""

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
"""Environment variable naming the Dask scheduler when `--scheduler` is not given."""

STUDY_CHOICES = {
    "transfer": ("derivatives", "amplitude", "time"),
    "model": ("identify", "config"),
    "bias_direction": ("random", "fixed"),
}

BASE_CONFIG: dict[str, dict[str, Any]] = {
    "trajectory": {
        "scale": 3.0,
        "omega": 1.0,
        "f_ilc": 20.0,
        "axes": "ned",
        "spline_time": 3.0,
        "feedforward": "none",
    },
    "geofence": {"min": [-8.0, -6.0, -5.0], "max": [8.0, 6.0, 0.0], "max_step": 1.0},
    "sim": {"turbulence": 0.05},
    "learner": {"w_du": 0.1},
}
"""The reference's simulation case (section 3.3: figure-eight, s = 3 m - the flights shrank it
to 1 m -, omega = 1 rad/s, f_ILC = 20 Hz, N-E-D learning, position setpoints only: its
ILC-mode 1) under the user's config. The arena is
larger than the shipped one to hold the 6 x 6 m eight with its learned overshoot, the setpoint
step bound admits the learned input's lead on this fast eight (up to about 0.5 m per
setpoint near the start, with U(0) pinned to the start point by `learner.first_equality`),
and light turbulence gives the non-repetitive part the
reference's simulation had from its state filter. ``w_du = 0.1`` (with the identified model) is
what the study picked: 0.6 of Table 3.1 reaches 2 % only at j = 9. A user config that sets
``learner.preset`` or ``learner.w_du`` replaces it."""

ALIASES = {
    "w_du": "learner.w_du",
    "w_e": "learner.w_e",
    "sigma": "learner.sigma",
    "eta": "learner.eta",
    "p0": "learner.p0",
    "algorithm": "learner.algorithm",
    "f_ilc": "trajectory.f_ilc",
    "omega": "trajectory.omega",
    "speed": "trajectory.omega",
    "axes": "trajectory.axes",
    "loops": "trajectory.loops",
}


class StudyError(ValueError):
    """A bad study configuration or command line; the message names the key."""


# ---------------------------------------------------------------------- configuration
def parse_value(text: str) -> Any:
    """A command-line value as TOML (number, bool, string, array), else the plain string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def canonical_key(key: str) -> str:
    key = ALIASES.get(key, key)
    if key != "sigma_eta" and "." not in key:
        raise StudyError(f"{key}: unknown sweep key (use table.key, e.g. learner.w_du)")
    return key


def study_options(values: dict[str, Any]) -> dict[str, Any]:
    """`[study]` values checked and merged over `STUDY_DEFAULTS`."""
    out = dict(STUDY_DEFAULTS)
    for key, value in values.items():
        if key not in STUDY_DEFAULTS:
            raise StudyError(f"study.{key}: unknown key (one of {sorted(STUDY_DEFAULTS)})")
        default = STUDY_DEFAULTS[key]
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise StudyError(f"study.{key}: expected true or false, got {value!r}")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise StudyError(f"study.{key}: expected an integer, got {value!r}")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise StudyError(f"study.{key}: expected a number, got {value!r}")
            value = float(value)
        elif not isinstance(value, str):
            raise StudyError(f"study.{key}: expected a string, got {value!r}")
        if key in STUDY_CHOICES and value not in STUDY_CHOICES[key]:
            raise StudyError(f"study.{key}: must be one of {STUDY_CHOICES[key]}, got {value!r}")
        out[key] = value
    for key in ("iterations", "pretrain_iterations"):
        if not 0 <= out[key] <= 1000:
            raise StudyError(f"study.{key}: must be in [0, 1000], got {out[key]}")
    if out["jobs"] < 1:
        raise StudyError(f"study.jobs: must be >= 1, got {out['jobs']}")
    if not 0 <= out["floor_trials"] <= 10:
        raise StudyError(f"study.floor_trials: must be in [0, 10], got {out['floor_trials']}")
    if not 0.0 <= out["initial_offset"] <= 1.0:
        raise StudyError(f"study.initial_offset: must be in [0, 1] m, got {out['initial_offset']}")
    for key, hi in (("bias_wind", 10.0), ("gust", 10.0), ("gust_s", 5.0)):
        if not 0.0 <= out[key] <= hi:
            raise StudyError(f"study.{key}: must be in [0, {hi:g}], got {out[key]}")
    if not 0.0 <= out["pretrain_omega"] <= 10.0:
        raise StudyError(f"study.pretrain_omega: must be in [0, 10], got {out['pretrain_omega']}")
    return out


def _merge(base: dict[str, dict[str, Any]], over: dict[str, dict[str, Any]]) -> dict:
    out = {k: dict(v) for k, v in base.items()}
    for table, values in over.items():
        if not isinstance(values, dict):
            raise StudyError(f"{table}: expected a table")
        out.setdefault(table, {}).update(values)
    return out


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a study, as data that a worker needs no file to fly: its name, the mission
    tables (TOML text), the `[study]` options, the swept values that distinguish it, its output
    folder (on the client), the seed of its simulator, noise and offsets (`study.seed`, else
    `sim.seed`), and what `with_inputs` reads on the client: the model-file TOML, the
    trajectory CSV text (`trajectory.shape = "csv"`) and the `study.library` arrays."""

    name: str
    config_toml: str
    options: dict[str, Any]
    swept: dict[str, Any]
    out: str
    seed: int
    model_toml: str | None = None
    trajectory_csv: str | None = None
    library: dict[str, np.ndarray] | None = None


@dataclasses.dataclass(frozen=True)
class RunResult:
    """A flown run, as data: its summary (`summarize`), one session record per trial
    (`gcs.session.TrialRecord`, learning trials then floor trials) and the corrections it
    learned for `study.library` (`learner.corrections.Correction`; empty without a library)."""

    name: str
    summary: dict[str, Any]
    records: list[Any]
    corrections: list[Any]


def plan_runs(
    text: str | None,
    sets: dict[str, Any],
    sweeps: dict[str, list[Any]],
    iterations: int | None,
    out: Path,
) -> list[RunSpec]:
    """The runs of a study: the config `text` (mission tables + `[study]` + `[sweep]`), `sets`
    (dotted key -> value) and CLI `sweeps` (key -> values, added to the file's)."""
    from mission.config import ConfigError, config_to_toml, load_config

    doc = tomllib.loads(text) if text else {}
    study_table = doc.pop("study", {})
    sweep_table = doc.pop("sweep", {})
    if not isinstance(sweep_table, dict):
        raise StudyError("sweep: expected a table of key = [values]")
    all_sweeps: dict[str, list[Any]] = {}
    for key, values in list(sweep_table.items()) + list(sweeps.items()):
        if not isinstance(values, list) or not values:
            raise StudyError(f"sweep.{key}: expected a non-empty list of values")
        all_sweeps[canonical_key(key)] = list(values)
    base_tables = {k: dict(v) for k, v in BASE_CONFIG.items()}
    if "preset" in doc.get("learner", {}):
        base_tables.pop("learner")
    base = _merge(base_tables, doc)
    fixed: dict[str, Any] = {canonical_key(k): v for k, v in sets.items()}
    if iterations is not None:
        fixed["study.iterations"] = iterations
    keys = list(all_sweeps)
    combos = list(itertools.product(*[all_sweeps[k] for k in keys])) if keys else [()]
    runs = []
    for combo in combos:
        swept = dict(zip(keys, combo, strict=True))
        tables = _merge(base, {})
        study_values = dict(study_table)
        for key, value in list(fixed.items()) + list(swept.items()):
            if key == "sigma_eta":
                continue
            table, _, name = key.partition(".")
            if table == "study":
                study_values[name] = value
            else:
                tables.setdefault(table, {})[name] = value
        options = study_options(study_values)
        ratio = swept.get("sigma_eta", fixed.get("sigma_eta"))
        try:
            cfg = load_config(tomli_w.dumps(tables))
            if ratio is not None:
                tables.setdefault("learner", {})["sigma"] = float(ratio) * cfg.learner.eta
                cfg = load_config(tomli_w.dumps(tables))
        except ConfigError as exc:
            raise StudyError(str(exc)) from None
        name = run_name(swept) if keys else "run"
        folder = out / name if keys else out
        seed = cfg.sim.seed if options["seed"] < 0 else int(options["seed"])
        runs.append(RunSpec(name, config_to_toml(cfg), options, swept, str(folder), seed))
    return runs


def run_name(swept: dict[str, Any]) -> str:
    parts = []
    for key, value in swept.items():
        short = key.rpartition(".")[2]
        v = f"{value:g}" if isinstance(value, float) else str(value).lower()
        parts.append(f"{short}={v}")
    return "_".join(parts).replace("/", "-")


# ---------------------------------------------------------------------- one run
def _read(path: str, key: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise StudyError(f"{key}: cannot read {path}: {exc.strerror or exc}") from None


def with_inputs(runs: list[RunSpec]) -> list[RunSpec]:
    """The runs with the files they need read here, on the client, so that workers need none:
    the model (`study.model = "identify"`: identified on the simulator once per distinct
    `[sim]` table and trajectory altitude; else `[model] file` if set) as model-file TOML, the
    trajectory CSV (`trajectory.file`) and the `study.library` arrays (when the file exists).
    Raises StudyError naming the key of a file that cannot be read."""
    from mission.config import config_to_dict, load_config
    from mission.model_file import model_to_toml
    from tools.sim_trial import identify_model

    cache: dict[str, str] = {}
    libraries: dict[str, dict[str, np.ndarray] | None] = {}
    out = []
    for spec in runs:
        cfg = load_config(spec.config_toml)
        text = None
        if spec.options["model"] == "identify":
            d = config_to_dict(cfg)
            key = json.dumps([d["sim"], cfg.trajectory.altitude, list(cfg.trajectory.hover_ne),
                              cfg.trajectory.feedforward])  # fmt: skip
            if key not in cache:
                cache[key] = model_to_toml(identify_model(cfg, seed=spec.seed))
            text = cache[key]
        elif cfg.model.file:
            text = _read(cfg.model.file, "model.file")
        csv_text = None
        if cfg.trajectory.shape == "csv":
            csv_text = _read(cfg.trajectory.file, "trajectory.file")
        lib = spec.options["library"]
        if lib and lib not in libraries:
            libraries[lib] = None
            if Path(lib).exists():
                try:
                    with np.load(lib) as data:
                        libraries[lib] = dict(data)
                except (OSError, ValueError) as exc:
                    raise StudyError(f"study.library: cannot read {lib}: {exc}") from None
        out.append(
            dataclasses.replace(
                spec,
                model_toml=text,
                trajectory_csv=csv_text,
                library=libraries.get(lib) if lib else None,
            )
        )
    return out


def save_library(path: str, arrays: dict[str, np.ndarray] | None, corrections: list[Any]) -> None:
    """Add `corrections` (in order) to the library `arrays` (None: empty) and save it."""
    from learner.corrections import CorrectionLibrary

    library = CorrectionLibrary.from_arrays(arrays) if arrays else CorrectionLibrary()
    for correction in corrections:
        library.add(correction)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **library.to_arrays())


def _build(cfg: Any, model_toml: str | None, csv_text: str | None):
    """Trajectory, grid, model and learner of a config, as `gcs fly` builds them."""
    from mission.learning import build_learner, build_model
    from mission.plan import build_grid

    traj, grid = build_grid(cfg, csv_text)
    model = build_model(cfg, grid, model_text=model_toml)  # the model of the mode flown
    limits = None  # the simulated vehicle's PX4 limits bound the input (learner.limits)
    if cfg.learner.limits == "vehicle":
        from mission.limits import vehicle_limits
        from tools.sim_trial import vehicle_params

        limits = vehicle_limits(cfg.learner, vehicle_params(cfg), "the simulated vehicle")
    learner = build_learner(cfg, model, grid, limits=limits)
    return traj, grid, model, learner


def _key_of(cfg: Any) -> str:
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
    (`gcs.study.output.write_run`). `on_trial` gets each trial's record as it completes."""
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
    spec: RunSpec, grid: Any, trials: list[Any], pre: list[Any], wall_s: float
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


def _start_record(flight: Any, x0: np.ndarray) -> dict[str, np.ndarray]:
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

    def __init__(self, grid: Any, on_trial: Callable[[Any], None] | None = None) -> None:
        self.grid = grid
        self.on_trial = on_trial
        self.records: list[Any] = []
        self.e: list[float] = []
        self.axes = tuple("ned"[i] for i in grid.axes)

    def add(self, t: Any) -> None:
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
                "gate_s": f.gate_s,
                "simulated": True,
            },
        )
        self.records.append(rec)
        if self.on_trial is not None:
            self.on_trial(rec)


# ---------------------------------------------------------------------- command line
def add_study_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `study` subcommand to a `gcs` argparse subparsers object."""
    p = subparsers.add_parser(
        "study",
        help="learning studies on the in-process simulated vehicle (no MAVLink)",
        description="Fly learning campaigns in-process, faster than real time, with parameter "
        "sweeps, on this machine or a Dask cluster; writes sessions (gcs report works on them) "
        "and a comparison.",
        epilog="Exit codes: 0 every run flown, 1 a run failed, 2 bad input or set-up (nothing "
        "flown), 130 interrupted (--resume DIR flies the rest).",
    )
    p.add_argument("--config", metavar="FILE", help="TOML: mission tables, [study], [sweep]")
    p.add_argument("--iterations", type=int, metavar="N", help="trials after j = 0 (default 25)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", metavar="DIR", help="output folder (must not hold these runs)")
    where.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the study in DIR: give the same --config/--sweep/--set; runs whose "
        "sessions are complete are skipped, the others flown",
    )
    p.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="sweep a key over values (repeatable: Cartesian product), e.g. w_du=0.1,0.6,2",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a key for every run, e.g. study.initial_offset=0.2 or trajectory.axes=ne",
    )
    p.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="where runs are flown: local processes (default) or a Dask cluster, one task per "
        f"run (pip install '{CLUSTER_EXTRA}')",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help=f"Dask scheduler, e.g. tcp://10.0.0.5:8786 (default ${SCHEDULER_ENV})",
    )
    p.add_argument(
        "--jobs", type=int, metavar="N", help="local runs in parallel (default study.jobs, 2)"
    )
    p.add_argument("--quiet", action="store_true", help="no per-trial lines")
    p.set_defaults(func=run_study)
    return p


def _split_assignment(arg: str, what: str) -> tuple[str, str]:
    key, sep, value = arg.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise StudyError(f"--{what} {arg!r}: expected KEY=VALUE")
    return key.strip(), value.strip()


def parse_value_pair(kv: tuple[str, str]) -> tuple[str, Any]:
    return kv[0], parse_value(kv[1])


def _plan(args: argparse.Namespace) -> tuple[Path, list[RunSpec]]:
    """The output folder and the runs of the command line."""
    text = Path(args.config).read_text(encoding="utf-8") if args.config else None
    sweeps = {}
    for arg in args.sweep:
        key, value = _split_assignment(arg, "sweep")
        sweeps[key] = [parse_value(v.strip()) for v in value.split(",") if v.strip()]
    sets = dict(parse_value_pair(_split_assignment(a, "set")) for a in args.set)
    if args.iterations is not None and args.iterations < 0:
        raise StudyError(f"--iterations: must be >= 0, got {args.iterations}")
    out = Path(args.resume or args.out)
    return out, plan_runs(text, sets, sweeps, args.iterations, out)


def executor_options(args: argparse.Namespace, runs: list[RunSpec]) -> tuple[str, Any]:
    """("local", jobs) or ("dask", scheduler address) of the command line; StudyError for a
    bad combination."""
    if args.jobs is not None and args.jobs < 1:
        raise StudyError(f"--jobs: must be >= 1, got {args.jobs}")
    if args.executor == "local":
        if args.scheduler:
            raise StudyError("--scheduler: only with --executor dask")
        return "local", args.jobs or runs[0].options["jobs"]
    if args.jobs is not None:
        raise StudyError(
            "--jobs: only with --executor local (a Dask cluster flies as many runs at once as "
            "its workers have threads)"
        )
    address = args.scheduler or os.environ.get(SCHEDULER_ENV, "").strip()
    if not address:
        raise StudyError(
            f"--executor dask: no scheduler: give --scheduler ADDRESS or set {SCHEDULER_ENV} "
            "(start one with: dask scheduler)"
        )
    return "dask", address


def make_executor(kind: str, where: Any) -> Any:
    """The executor (`gcs.study.executors`) of `executor_options`; ExecutorError if it can't run."""
    from gcs.study.executors import DaskExecutor, LocalExecutor

    return LocalExecutor(where) if kind == "local" else DaskExecutor(where)


def _with_inputs(todo: list[RunSpec]) -> list[RunSpec] | None:
    """`with_inputs`, None (reported) when identification fails; StudyError passes."""
    try:
        return with_inputs(todo)
    except StudyError:
        raise
    except Exception as exc:
        print(f"gcs study: identification failed: {exc}", file=sys.stderr)
        return None


def run_study(args: argparse.Namespace) -> int:
    """Run `gcs study`; returns the exit code (0 ok, 1 a run failed, 2 bad input or set-up,
    130 interrupted)."""
    from gcs.study import sweep
    from gcs.study.executors import ExecutorError
    from gcs.study.output import (
        RecordError,
        comparison_rows,
        markdown_table,
        plot_curves,
        write_comparison,
    )

    try:
        out, runs = _plan(args)
        kind, where = executor_options(args, runs)
        report = sweep.recorded(runs, bool(args.resume), out)
    except (OSError, StudyError, RecordError, tomllib.TOMLDecodeError) as exc:
        print(f"gcs study: {exc}", file=sys.stderr)
        return 2
    todo = [spec for i, spec in enumerate(runs) if i not in report.results]
    print(f"gcs study: {len(runs)} run(s) -> {out}", flush=True)
    if report.skipped:
        print(f"gcs study: {report.skipped} complete run(s) skipped, {len(todo)} to fly")
    executor = None
    try:
        if todo:
            executor = make_executor(kind, where)
            todo = _with_inputs(todo)
            if todo is None:
                return 1
            flown = iter(todo)  # with_inputs keeps the order of the runs to fly
            runs = [spec if i in report.results else next(flown) for i, spec in enumerate(runs)]
            lines = not args.quiet and len(runs) == 1
            sweep.fly(runs, report, executor, fly_run, trial_lines=lines)
    except (StudyError, ExecutorError) as exc:  # a file of a run, the cluster
        print(f"gcs study: {exc}", file=sys.stderr)
        return 2
    finally:
        if executor is not None:
            executor.close()
    _save_libraries(runs, report)
    results = report.ordered()
    failed = {runs[i].name: why for i, why in sorted(report.failed.items())}
    if len(runs) > 1:
        if results or failed:
            write_comparison(out, results, failed)
        print(markdown_table(comparison_rows(results)), end="")
    elif results:
        plot_curves(out, results)
    if report.failed:
        print(f"gcs study: {len(report.failed)} of {len(runs)} run(s) failed", file=sys.stderr)
    if report.interrupted:
        print(
            f"gcs study: interrupted: {len(results)} of {len(runs)} run(s) complete; "
            f"--resume {out} flies the rest",
            file=sys.stderr,
        )
        return 130
    return 1 if report.failed else 0


def _save_libraries(runs: list[RunSpec], report: Any) -> None:
    """Add the corrections the flown runs learned to their `study.library`, in plan order."""
    by_path: dict[str, tuple[Any, list[Any]]] = {}
    for i in sorted(report.corrections):
        if report.corrections[i]:
            spec = runs[i]  # the library arrays it was given, read before the sweep
            entry = by_path.setdefault(spec.options["library"], (spec.library, []))
            entry[1].extend(report.corrections[i])
    for path, (arrays, corrections) in by_path.items():
        save_library(path, arrays, corrections)
