"""`gcs identify`: identify the setpoint -> position model of the vehicle, per axis.

The data come from a flight (``--sim`` or a real vehicle: steps on each axis, `gcs.identify.fly`,
recorded as ``steps.npz``) or from ``--from`` a recording (`gcs.identify.data`). The fit
(`gcs.identify.fit`) is written as the model file ``[model] file`` of ``gcs fly`` loads.

Feed-forward mode: the model describes the closed loop of ``trajectory.feedforward`` (the mode
the campaign will fly): with feed-forward the steps carry their derivatives and the default
structure is "third" (the feed-forward adds a zero). The model file records the mode
(``meta.feedforward``); ``gcs fly`` refuses a model of another mode. Recordings carry their
mode (``steps.npz`` ``feedforward``, a session's config); a ULog is taken to be of the
configured mode.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

import numpy as np

from gcs.identify.data import AXES, IdentifyError, excited_axes, load_source, recorded_mode
from gcs.identify.fit import compare_current, fit_experiments, fit_table, model_mode, model_toml
from gcs.identify.fly import fly_identification, fly_options
from gcs.options import add_set_argument
from gcs.runner import load_effective_config, read_text
from learner import identification as idf

__all__ = ["add_identify_parser", "run_identify"]


def add_identify_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``identify`` subcommand to ``gcs``'s subparsers."""
    p = subparsers.add_parser(
        "identify",
        help="identify the per-axis setpoint -> position model (flight, session or ULog)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--out", required=True, type=Path, help="model file to write (TOML)")
    p.add_argument("--config", type=Path, help="configuration file (TOML)")
    vehicle = p.add_mutually_exclusive_group()
    vehicle.add_argument("--sim", action="store_true", help="fly the embedded simulated vehicle")
    vehicle.add_argument("--sitl", action="store_true", help="fly PX4 SITL ([sitl], gcs.sitl)")
    p.add_argument(
        "--from",
        dest="source",
        type=Path,
        help="fit recorded data instead of flying: a .ulg, a steps.npz folder or a session",
    )
    p.add_argument(
        "--axes",
        help="axes to identify, letters of 'ned' (default: ned for a flight, the axes the "
        "recorded setpoints move for --from)",
    )
    p.add_argument(
        "--structure",
        default=None,
        choices=idf.STRUCTURES,
        help='model structure (default: "second" position-only, "third" with feed-forward)',
    )
    p.add_argument(
        "--ramp",
        type=float,
        default=1.0,
        help="s of each quintic step ramp with feed-forward (trajectory.feedforward; default 1)",
    )
    p.add_argument("--amplitude", type=float, default=0.5, help="step size [m] (default 0.5)")
    p.add_argument("--hold", type=float, default=6.0, help="s to hold each step (default 6)")
    p.add_argument("--doublet", action="store_true", help="fly doublets (+a, -a, 0) not steps")
    p.add_argument("--repeats", type=int, default=1, help="experiments per axis (default 1)")
    p.add_argument("--delay-max", type=float, default=0.5, help="delay search bound [s]")
    p.add_argument("--dt", type=float, default=0.02, help="fit sample interval [s]")
    p.add_argument(
        "--window",
        type=float,
        nargs=2,
        metavar=("START", "END"),
        help="ULog only: seconds since the start of the log to use",
    )
    p.add_argument("--record", type=Path, help="folder for the flight recording (steps.npz)")
    add_set_argument(p, "sim.seed=3")
    return p


def run_identify(args: argparse.Namespace) -> int:
    """Run ``gcs identify``; returns the process exit code (0, or 2 with the error on stderr)."""
    try:
        axes = _parse_axes(args.axes) if args.axes is not None else None
        _check_numbers(args)
        cfg = load_effective_config(fly_options(args))
        mode = cfg.trajectory.feedforward
        if args.source is not None:
            experiments = load_source(args.source, window=args.window)
            source = str(args.source)
            mode = recorded_mode(args.source) or mode
            if axes is None:
                axes = excited_axes(experiments)
        else:
            axes = axes or AXES
            experiments, source, _ = asyncio.run(fly_identification(args, axes))
        structure = getattr(args, "structure", None) or ("second" if mode == "none" else "third")
        print(
            f"identify: {len(experiments)} experiment(s) from {source}, feed-forward {mode!r}, "
            f"structure {structure!r}"
        )
        fits = fit_experiments(
            experiments, axes, structure=structure, dt=args.dt, delay_max=args.delay_max
        )
        print(fit_table(fits))
        base_text = read_text(cfg.model.file, "model.file") if cfg.model.file else None
        if base_text is not None and model_mode(base_text) != mode:
            base_text = None  # the configured model describes another mode: compare the default
        print(compare_current(experiments, fits, base_text, args.dt, mode))
        text = model_toml(fits, source=source, base_text=base_text, feedforward=mode)
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(out)
        print(f"identify: model written to {out}")
        return 0
    except (IdentifyError, ValueError, OSError, RuntimeError) as exc:
        # IdentifyError, ConfigError/ValueError (bad input), SimError/CampaignError (flight)
        print(f"gcs identify: error: {exc}", file=sys.stderr)
        return 2


def _parse_axes(text: str) -> str:
    """``--axes``: distinct letters of "ned", returned in that order."""
    axes = text.strip().lower()
    if not axes or any(a not in AXES for a in axes) or len(set(axes)) != len(axes):
        raise ValueError(f"--axes must be distinct letters of 'ned', got {text!r}")
    return "".join(a for a in AXES if a in axes)


def _check_numbers(args: argparse.Namespace) -> None:
    """ValueError naming the first option out of range."""
    for name in ("amplitude", "hold", "delay_max", "dt"):
        value = getattr(args, name)
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    ramp = getattr(args, "ramp", 1.0)
    if not np.isfinite(ramp) or ramp <= 0:
        raise ValueError(f"--ramp must be > 0, got {ramp}")
