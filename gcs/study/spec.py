"""The runs of a `gcs study`, as plain data: its configuration checked and expanded into one
`RunSpec` per combination of the swept values, and what a flown run returns (`RunResult`).

Configuration: one TOML file with the mission tables (`[trajectory]`, `[learner]`, `[sim]`, ...;
see `mission/defaults.toml`) on top of the study's defaults (`BASE_CONFIG`: the reference's
simulation case, figure-eight, s = 3 m, omega = 1 rad/s, f_ILC = 20 Hz, 3D, light turbulence),
plus two tables of its own::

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
...), short names (`ALIASES`: `w_du`, `sigma`, `eta`, `p0`, `f_ilc`, `algorithm`,
`omega`/`speed`) or `sigma_eta` (sets sigma = value * eta).
"""

from __future__ import annotations

import dataclasses
import itertools
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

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

STUDY_CHOICES: dict[str, tuple[str, ...]] = {
    "transfer": ("derivatives", "amplitude", "time"),
    "model": ("identify", "config"),
    "bias_direction": ("random", "fixed"),
}
"""The allowed values of the `[study]` keys that take a name."""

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

ALIASES: dict[str, str] = {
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
"""Short sweep and `--set` keys -> dotted config keys."""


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
    """The dotted config key of a sweep or `--set` key (`ALIASES`; `sigma_eta` as is)."""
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


def _merge(
    base: dict[str, dict[str, Any]], over: dict[str, dict[str, Any]]
) -> dict[str, dict[str, Any]]:
    """The tables of `base` updated key by key with those of `over` (copies)."""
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
    `sim.seed`), and what `gcs.study.inputs.with_inputs` reads on the client: the model-file
    TOML, the trajectory CSV text (`trajectory.shape = "csv"`) and the `study.library`
    arrays (name -> array, as saved by `learner.corrections.CorrectionLibrary`)."""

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
    """A flown run, as data: its summary (`gcs.study.study.summarize`), one session record per trial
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
    (dotted key -> value) and CLI `sweeps` (key -> values, added to the file's), `iterations`
    (None: `study.iterations`); a single run's folder is `out`, a sweep's ``out/<run_name>``.
    Raises StudyError naming the bad key (a mission key's ConfigError too)."""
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
    """The folder name of a run: its swept values as ``key=value`` joined by ``_``."""
    parts = []
    for key, value in swept.items():
        short = key.rpartition(".")[2]
        v = f"{value:g}" if isinstance(value, float) else str(value).lower()
        parts.append(f"{short}={v}")
    return "_".join(parts).replace("/", "-")
