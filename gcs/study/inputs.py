"""The files the runs of a study need, read on the client so that workers need none (the model,
the trajectory CSV, the correction library), and the library written back after the runs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from gcs.study.spec import RunSpec, StudyError


def _read(path: str, key: str) -> str:
    """The text of the file `path` given by config `key`; StudyError naming the key."""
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
    """Add `corrections` (in order) to the library `arrays` (None: empty) and save it as the
    ``.npz`` file `path`."""
    from learner.corrections import CorrectionLibrary

    library = CorrectionLibrary.from_arrays(arrays) if arrays else CorrectionLibrary()
    for correction in corrections:
        library.add(correction)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **library.to_arrays())
