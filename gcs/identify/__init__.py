"""`gcs identify`: identify the setpoint -> position model of the vehicle, per axis.

`gcs.identify.data` reads recordings into experiments (``steps.npz``, sessions, ULogs),
`gcs.identify.fly` flies step experiments on the campaign engine, `gcs.identify.fit` fits them
and writes the model file, `gcs.identify.command` is the subcommand.
"""

from gcs.identify.command import add_identify_parser, run_identify
from gcs.identify.data import (
    AXES,
    STEPS_FILE,
    Experiment,
    IdentifyError,
    axis_segments,
    excited_axes,
    load_session,
    load_source,
    load_steps,
    load_ulog,
    recorded_mode,
    save_steps,
)
from gcs.identify.fit import compare_current, fit_experiments, fit_table, fitted_meta, model_toml
from gcs.identify.fly import fly_experiments, plan_experiments, step_series

__all__ = [
    "AXES",
    "STEPS_FILE",
    "Experiment",
    "IdentifyError",
    "add_identify_parser",
    "axis_segments",
    "compare_current",
    "excited_axes",
    "fit_experiments",
    "fit_table",
    "fitted_meta",
    "fly_experiments",
    "load_session",
    "load_source",
    "load_steps",
    "load_ulog",
    "model_toml",
    "plan_experiments",
    "recorded_mode",
    "run_identify",
    "save_steps",
    "step_series",
]
