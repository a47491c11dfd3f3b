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
    jobs = 2                         # runs flown in parallel (processes)
    initial_offset = 0.0             # m: random initial offset of each trial (0 = none)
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
Table 3.3 per run) and `learning_curves.png/.svg`, `error_curves.png/.svg` (like Figs 3.23/3.24).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

STUDY_DEFAULTS: dict[str, Any] = {
    "iterations": 25,
    "jobs": 2,
    "initial_offset": 0.0,
    "floor_trials": 6,
    "pretrain_omega": 0.0,
    "pretrain_iterations": 6,
    "transfer": "derivatives",
    "library": "",
    "model": "identify",
    "seed": -1,
}
"""`[study]` keys and defaults (seed -1: the config's `sim.seed`)."""

STUDY_CHOICES = {
    "transfer": ("derivatives", "amplitude", "time"),
    "model": ("identify", "config"),
}

BASE_CONFIG: dict[str, dict[str, Any]] = {
    "trajectory": {"scale": 3.0, "omega": 1.0, "f_ilc": 20.0, "axes": "ned", "spline_time": 3.0},
    "geofence": {"min": [-8.0, -6.0, -5.0], "max": [8.0, 6.0, 0.0], "max_step": 1.0},
    "sim": {"turbulence": 0.05},
    "learner": {"w_du": 0.1},
}
"""The reference's simulation case (section 3.3: figure-eight, s = 3 m - the flights shrank it
to 1 m -, omega = 1 rad/s, f_ILC = 20 Hz, N-E-D learning) under the user's config. The arena is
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
    """One run of a study: its name, the mission tables (TOML text), the `[study]` options,
    the swept values that distinguish it, and its output folder."""

    name: str
    config_toml: str
    options: dict[str, Any]
    swept: dict[str, Any]
    out: str
    model_toml: str | None = None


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
        runs.append(RunSpec(name, config_to_toml(cfg), options, swept, str(folder)))
    return runs


def run_name(swept: dict[str, Any]) -> str:
    parts = []
    for key, value in swept.items():
        short = key.rpartition(".")[2]
        v = f"{value:g}" if isinstance(value, float) else str(value).lower()
        parts.append(f"{short}={v}")
    return "_".join(parts).replace("/", "-")


# ---------------------------------------------------------------------- one run
def with_models(runs: list[RunSpec]) -> list[RunSpec]:
    """Runs with `study.model = "identify"` get the model identified on the simulator (once per
    distinct `[sim]` table and trajectory altitude) as model-file TOML; others read
    `[model] file` if set."""
    from mission.config import config_to_dict, load_config
    from mission.model_file import model_to_toml
    from tools.sim_trial import identify_model

    cache: dict[str, str] = {}
    out = []
    for spec in runs:
        cfg = load_config(spec.config_toml)
        text = None
        if spec.options["model"] == "identify":
            d = config_to_dict(cfg)
            key = json.dumps([d["sim"], cfg.trajectory.altitude, list(cfg.trajectory.hover_ne)])
            if key not in cache:
                seed = None if spec.options["seed"] < 0 else int(spec.options["seed"])
                cache[key] = model_to_toml(identify_model(cfg, seed=seed))
            text = cache[key]
        elif cfg.model.file:
            text = Path(cfg.model.file).read_text(encoding="utf-8")
        out.append(dataclasses.replace(spec, model_toml=text))
    return out


def _build(cfg: Any, model_toml: str | None):
    """Trajectory, grid, model and learner of a config, as `gcs fly` builds them."""
    from mission.learning import build_learner, build_model
    from mission.plan import build_grid

    csv_text = None
    if cfg.trajectory.shape == "csv":
        csv_text = Path(cfg.trajectory.file).read_text(encoding="utf-8")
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


def fly_run(spec: RunSpec, quiet: bool = True) -> dict[str, Any]:
    """Fly one run (optionally after a pre-training run at another speed), write its session,
    return its summary (see `summarize`)."""
    from learner.corrections import Correction, CorrectionLibrary, knots_of
    from mission.config import config_to_toml, load_config
    from tools.sim_trial import CampaignOptions, run_campaign

    wall0 = time.perf_counter()
    cfg = load_config(spec.config_toml)
    opts = spec.options
    seed = None if opts["seed"] < 0 else int(opts["seed"])
    library = CorrectionLibrary()
    lib_path = Path(opts["library"]) if opts["library"] else None
    if lib_path is not None and lib_path.exists():
        with np.load(lib_path) as data:
            library = CorrectionLibrary.from_arrays(dict(data))
    key = _key_of(cfg)
    pre_trials: list[Any] = []
    if opts["pretrain_omega"] > 0:
        slow = load_config(config_to_toml(cfg), {"trajectory.omega": float(opts["pretrain_omega"])})
        straj, sgrid, smodel, slearner = _build(slow, spec.model_toml)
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
        library.add(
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
    traj, grid, model, learner = _build(cfg, spec.model_toml)
    U0 = None
    if opts["pretrain_omega"] > 0 or lib_path is not None:
        U0 = library.initial_input(
            key,
            cfg.trajectory.omega,
            grid.t_u,
            knots_of(traj.duration, traj.window),
            grid.y_desired,
            method=opts["transfer"],
        )
    writer = SessionWriter(Path(spec.out), cfg, grid, spec.model_toml, quiet=quiet)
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
        ),
        on_trial=writer.write,
    )
    if lib_path is not None:
        final = [t for t in trials if t.U_next is not None]
        if final:
            library.add(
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
            lib_path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(lib_path, **library.to_arrays())
    summary = summarize(spec, grid, trials, pre_trials, time.perf_counter() - wall0)
    writer.finish(summary)
    return summary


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


# ---------------------------------------------------------------------- sessions
class SessionWriter:
    """Writes each trial of a run into a session folder (`gcs.session`) as it completes.

    `out` becomes the session folder itself. Learning trials get the usual summary row
    (ratio and change against the learning trials); the floor trials (the final input flown
    again without learning) are stored after them with ``meta.floor = true``."""

    def __init__(
        self, out: Path, cfg: Any, grid: Any, model_toml: str | None, quiet: bool = True
    ) -> None:
        from gcs.session import Session
        from mission.config import config_to_toml
        from mission.model_file import default_model, model_to_toml

        if model_toml is None:
            model_toml = model_to_toml(default_model(cfg.trajectory.feedforward))
        self.session = Session.create(
            out.parent, config_to_toml(cfg), model_toml, name=out.name or "study"
        )
        self.grid = grid
        self.quiet = quiet
        self.e: list[float] = []
        self.axes = tuple("ned"[i] for i in grid.axes)

    @property
    def path(self) -> Path:
        return Path(self.session.path)

    def write(self, t: Any) -> None:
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
        n_m = f.t_mocap.size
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
            if n_m
            else None,
            setpoints={"t": f.t_sp, "pos": f.pos_sp, "vel": f.vel_sp} if f.t_sp.size else None,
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
        self.session.write_trial(rec)
        if not self.quiet:
            tag = " (floor)" if t.floor else ""
            print(
                f"j={t.j:<3d} e_pos={_fmt(t.e_pos, 1e3, 2)} mm  "
                f"ratio={_fmt(ratio, 100, 2)} %  update={_fmt(t.update_ms, 1, 0)} ms  "
                f"{f.status}{tag}",
                flush=True,
            )

    def finish(self, summary: dict[str, Any]) -> None:
        self.session.set_final(
            {k: v for k, v in summary.items() if k not in ("options",)} | {"study": True}
        )
        (self.path / "study.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")


# ---------------------------------------------------------------------- tables and plots
def iterations_to(e_pos: list[float], threshold: float) -> int | None:
    """First j with e_pos_j <= threshold [m] (None if never)."""
    return next((j for j, x in enumerate(e_pos) if math.isfinite(x) and x <= threshold), None)


def _fmt(x: Any, scale: float = 1.0, digits: int = 1) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "-"
    return f"{x * scale:.{digits}f}"


def comparison_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per run: swept values and the headline numbers."""
    rows = []
    for r in results:
        ratio = r["ratio"]

        def at(j: int, ratio=ratio) -> float:
            return ratio[j] if j < len(ratio) else float("nan")

        row = {"run": r["name"]}
        row.update({k.rpartition(".")[2]: v for k, v in r["swept"].items()})
        row.update(
            {
                "N": r["N"],
                "e_pos_0_mm": _fmt(r["e_pos"][0] if r["e_pos"] else None, 1e3),
                "ratio_1_%": _fmt(at(1), 100),
                "ratio_2_%": _fmt(at(2), 100),
                "ratio_5_%": _fmt(at(5), 100),
                "ratio_last_%": _fmt(ratio[-1] if ratio else None, 100),
                "j_2%": "-" if r["j_2pct"] is None else r["j_2pct"],
                "converged_mm": _fmt(r["converged"], 1e3, 2),
                "floor_mm": _fmt(r["floor"], 1e3, 2),
                "conv/floor": _fmt(r["converged_over_floor"], 1, 2),
                "update_ms": _fmt(r["update_ms_median"], 1, 1),
                "wall_s": _fmt(r["wall_s"], 1, 0),
            }
        )
        rows.append(row)
    return rows


def learning_table(r: dict[str, Any]) -> list[dict[str, str]]:
    """Table 3.3 of a run: j, e_pos_j / e_pos_0 [%], relative change [%]."""
    from learner import metrics

    out = []
    for row in metrics.learning_table(r["e_pos"]):
        change = row.get("change")
        out.append(
            {
                "j": str(row["j"]),
                "e_pos_mm": _fmt(row["e_pos"], 1e3, 2),
                "ratio_%": _fmt(row["ratio"], 100, 1),
                "change_%": "-" if change is None else _fmt(change, 100, 1),
            }
        )
    return out


def markdown_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    cols = list(rows[0])
    for row in rows[1:]:
        cols += [c for c in row if c not in cols]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        lines.append("| " + " | ".join(str(row.get(c, "")) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def write_comparison(out: Path, results: list[dict[str, Any]]) -> None:
    """comparison.md / .csv / .json and the learning-curve figures in `out`."""
    rows = comparison_rows(results)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "comparison.csv", "w", newline="", encoding="utf-8") as f:
        cols = list(dict.fromkeys(c for row in rows for c in row))
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    parts = ["# Study comparison\n", markdown_table(rows)]
    for r in results:
        parts.append(f"\n## {r['name']}: learning performance (like Table 3.3)\n\n")
        parts.append(markdown_table(learning_table(r)))
    parts.append("\n![learning curves](learning_curves.png)\n\n![errors](error_curves.png)\n")
    (out / "comparison.md").write_text("".join(parts), encoding="utf-8")
    (out / "comparison.json").write_text(json.dumps(results, indent=1, default=str))
    plot_curves(out, results)


def plot_curves(out: Path, results: list[dict[str, Any]]) -> None:
    """Figures 3.23/3.24-style: e_pos_j / e_pos_0 [%] and e_pos_j [mm] over j, one line per
    run (log scale), with each run's non-repetitive floor dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for fname, key, scale, label in (
        ("learning_curves", "ratio", 100.0, "e_pos,j / e_pos,0 [%]"),
        ("error_curves", "e_pos", 1e3, "e_pos,j [mm]"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4.2))
        for i, r in enumerate(results):
            y = np.asarray(r[key], dtype=float) * scale
            line = ax.semilogy(np.arange(y.size), y, marker="o", ms=3, label=r["name"])[0]
            if key == "e_pos" and math.isfinite(r["floor"]):
                ax.axhline(r["floor"] * scale, ls="--", lw=0.8, color=line.get_color())
            del i
        ax.set_xlabel("iteration j")
        ax.set_ylabel(label)
        ax.set_title("Overall tracking 'average' position error (eq. 3.2)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        for ext in ("png", "svg"):
            fig.savefig(out / f"{fname}.{ext}", dpi=120)
        plt.close(fig)


# ---------------------------------------------------------------------- command line
def add_study_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `study` subcommand to a `gcs` argparse subparsers object."""
    p = subparsers.add_parser(
        "study",
        help="learning studies on the in-process simulated vehicle (no MAVLink)",
        description="Fly learning campaigns in-process, faster than real time, with parameter "
        "sweeps; writes sessions (gcs report works on them) and a comparison.",
    )
    p.add_argument("--config", metavar="FILE", help="TOML: mission tables, [study], [sweep]")
    p.add_argument("--iterations", type=int, metavar="N", help="trials after j = 0 (default 25)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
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
    p.add_argument("--jobs", type=int, metavar="N", help="runs in parallel (default 2)")
    p.add_argument("--quiet", action="store_true", help="no per-trial lines")
    p.set_defaults(func=run_study)
    return p


def _split_assignment(arg: str, what: str) -> tuple[str, str]:
    key, sep, value = arg.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise StudyError(f"--{what} {arg!r}: expected KEY=VALUE")
    return key.strip(), value.strip()


def run_study(args: argparse.Namespace) -> int:
    """Run `gcs study`; returns the exit code (0 ok, 2 bad input, 1 a run failed)."""
    try:
        text = Path(args.config).read_text(encoding="utf-8") if args.config else None
        sweeps = {}
        for arg in args.sweep:
            key, value = _split_assignment(arg, "sweep")
            sweeps[key] = [parse_value(v.strip()) for v in value.split(",") if v.strip()]
        sets = dict(parse_value_pair(_split_assignment(a, "set")) for a in args.set)
        if args.iterations is not None and args.iterations < 0:
            raise StudyError(f"--iterations: must be >= 0, got {args.iterations}")
        out = Path(args.out)
        runs = plan_runs(text, sets, sweeps, args.iterations, out)
    except (OSError, StudyError, tomllib.TOMLDecodeError) as exc:
        print(f"gcs study: {exc}", file=sys.stderr)
        return 2
    try:
        runs = with_models(runs)
    except Exception as exc:
        print(f"gcs study: identification failed: {exc}", file=sys.stderr)
        return 1
    jobs = args.jobs or runs[0].options["jobs"]
    quiet = args.quiet or len(runs) > 1
    print(f"gcs study: {len(runs)} run(s) -> {out}", flush=True)
    results: list[dict[str, Any]] = []
    failed = False
    if jobs > 1 and len(runs) > 1:
        with ProcessPoolExecutor(max_workers=min(jobs, len(runs))) as pool:
            futures = [pool.submit(fly_run, spec, True) for spec in runs]
            for spec, fut in zip(runs, futures, strict=True):
                try:
                    results.append(fut.result())
                    _print_result(results[-1])
                except Exception as exc:  # a run failing must not lose the others
                    failed = True
                    print(f"gcs study: run {spec.name} failed: {exc}", file=sys.stderr)
    else:
        for spec in runs:
            try:
                results.append(fly_run(spec, quiet))
                _print_result(results[-1])
            except Exception as exc:
                failed = True
                print(f"gcs study: run {spec.name} failed: {exc}", file=sys.stderr)
    if results:
        if len(runs) > 1:
            write_comparison(out, results)
            print(markdown_table(comparison_rows(results)), end="")
        else:
            plot_curves(out, results)
    return 1 if failed else 0


def parse_value_pair(kv: tuple[str, str]) -> tuple[str, Any]:
    return kv[0], parse_value(kv[1])


def _print_result(r: dict[str, Any]) -> None:
    row = comparison_rows([r])[0]
    print(
        f"{r['name']}: N={r['N']}x{r['ny']} e_pos_0={row['e_pos_0_mm']} mm "
        f"j1={row['ratio_1_%']}% j2={row['ratio_2_%']}% j5={row['ratio_5_%']}% "
        f"last={row['ratio_last_%']}% converged={row['converged_mm']} mm "
        f"floor={row['floor_mm']} mm ({row['conv/floor']}x) update={row['update_ms']} ms "
        f"wall={row['wall_s']} s",
        flush=True,
    )
