"""`gcs identify`: identify the setpoint -> position model of the vehicle, per axis.

Sources of data:

- a flight (``--sim`` or a real vehicle): position steps (optionally doublets) on each axis from
  the hover point, with the safety checks of ``gcs fly`` (:func:`fly_experiments`); the
  recording is kept as ``steps.npz`` in a folder under the session root (or ``--record``);
- ``--from FOLDER`` holding such a ``steps.npz`` or a session folder of ``gcs fly`` (every trial
  is one experiment: the setpoints sent and the mocap path);
- ``--from FILE.ulg``: a PX4 ULog with ``vehicle_local_position_setpoint`` (or
  ``trajectory_setpoint``) and ``vehicle_local_position``; stretches where the setpoint is
  finite (PX4 logs NaN outside position control) are separate experiments.

Each experiment must start from rest. The fit itself is :func:`learner.identification.fit_axis`;
the result is written with :mod:`mission.model_file`, the file ``[model] file`` of ``gcs fly``
loads.

Feed-forward mode: the model describes the closed loop of ``trajectory.feedforward`` (the mode
the campaign will fly). With feed-forward the steps are quintic ramps of ``--ramp`` s sent with
their exact velocity (and acceleration), as the trial stream sends the derivatives of U_j, and
the default structure is "third" (the feed-forward adds a zero). The model file records the
mode (``meta.feedforward``); ``gcs fly`` refuses a model of another mode. Recordings carry
their mode (``steps.npz`` ``feedforward``, a session's config); a ULog is taken to be of the
configured mode.

``steps.npz`` (read with numpy alone): ``count`` (number of experiments), and per experiment k
``t_k`` (M,) monotonic s, ``u_k`` (M, 3) NED setpoints [m] held from each sample to the next,
``y_k`` (M, 3) NED mocap positions [m], ``axis_k`` (index 0/1/2 of the stepped axis, -1 for all),
``feedforward`` (the mode flown; "none" when absent).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from learner import identification as idf

AXES = "ned"
STEPS_FILE = "steps.npz"


class IdentifyError(RuntimeError):
    """Identification cannot proceed; the message says why."""


@dataclass(frozen=True)
class Experiment:
    """One recorded experiment from rest: ``t`` (M,) s; ``u`` setpoints and ``y`` positions,
    both (M, 3) NED metres; ``axis`` the stepped axis index or ``None`` when all axes moved.
    ``u`` is held constant from each sample to the next (what a vehicle does with setpoints).
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    axis: int | None = None


# ------------------------------------------------------------------------------- loading data


def recorded_mode(path: Path) -> str | None:
    """The feed-forward mode a recording was flown in: ``steps.npz`` ``feedforward`` or a
    session's ``trajectory.feedforward`` ("none" for recordings from before the modes); None
    for a ULog (the configured mode applies)."""
    path = Path(path)
    if path.is_dir() and (path / STEPS_FILE).exists():
        path = path / STEPS_FILE
    if path.is_file() and path.suffix == ".npz":
        with np.load(path) as z:
            return str(z["feedforward"]) if "feedforward" in z.files else "none"
    if path.is_dir():
        from mission.config import load_config

        cfg_file = path / "config.toml"
        if cfg_file.exists():
            return load_config(cfg_file.read_text(encoding="utf-8")).trajectory.feedforward
    return None


def load_steps(path: Path) -> list[Experiment]:
    """Experiments from a ``steps.npz`` written by :func:`save_steps`."""
    with np.load(path) as z:
        count = int(z["count"])
        out = []
        for k in range(count):
            axis = int(z[f"axis_{k}"])
            out.append(
                Experiment(z[f"t_{k}"], z[f"u_{k}"], z[f"y_{k}"], None if axis < 0 else axis)
            )
    return out


def save_steps(path: Path, experiments: Sequence[Experiment], feedforward: str = "none") -> None:
    """Write experiments to ``path`` (``steps.npz`` layout of the module docstring), flown in
    the mode ``feedforward``, atomically."""
    arrays: dict[str, np.ndarray] = {
        "count": np.array(len(experiments)),
        "feedforward": np.array(feedforward),
    }
    for k, ex in enumerate(experiments):
        arrays[f"t_{k}"] = np.asarray(ex.t, dtype=float)
        arrays[f"u_{k}"] = np.asarray(ex.u, dtype=float)
        arrays[f"y_{k}"] = np.asarray(ex.y, dtype=float)
        arrays[f"axis_{k}"] = np.array(-1 if ex.axis is None else ex.axis)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    tmp.replace(path)


def load_ulog(
    path: Path, window: tuple[float, float] | None = None, min_duration: float = 1.0
) -> list[Experiment]:
    """Experiments from a PX4 ULog: stretches of finite position setpoints, NED metres.

    Setpoints from ``vehicle_local_position_setpoint`` (``x, y, z``) or, if absent,
    ``trajectory_setpoint`` (``position[0..2]``); positions from ``vehicle_local_position``.
    ``window`` = (start, end) in seconds since the start of the log keeps only that stretch.
    """
    try:
        from pyulog import ULog
    except ImportError as exc:  # pragma: no cover - pyulog is a declared dependency
        raise IdentifyError("reading ULog files needs the pyulog package") from exc
    topics = ["vehicle_local_position", "vehicle_local_position_setpoint", "trajectory_setpoint"]
    try:
        ulog = ULog(str(path), topics)
    except Exception as exc:
        raise IdentifyError(f"{path}: not a readable ULog file ({exc})") from exc
    data = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
    if "vehicle_local_position" not in data:
        raise IdentifyError(f"{path}: no vehicle_local_position topic in the log")
    pos = data["vehicle_local_position"]
    t0 = ulog.start_timestamp
    t_y = (pos["timestamp"].astype(np.int64) - t0) * 1e-6
    y = _columns(path, data, "vehicle_local_position", ("x", "y", "z"))
    if "vehicle_local_position_setpoint" in data:
        sp = data["vehicle_local_position_setpoint"]
        u = _columns(path, data, "vehicle_local_position_setpoint", ("x", "y", "z"))
    elif "trajectory_setpoint" in data:
        sp = data["trajectory_setpoint"]
        u = _columns(path, data, "trajectory_setpoint", [f"position[{i}]" for i in range(3)])
    else:
        raise IdentifyError(
            f"{path}: no vehicle_local_position_setpoint or trajectory_setpoint topic in the log"
        )
    t_u = (sp["timestamp"].astype(np.int64) - t0) * 1e-6
    ok_y = np.all(np.isfinite(y), axis=1)
    t_y, y = t_y[ok_y], y[ok_y]
    if window is not None:
        lo, hi = window
        if not hi > lo:
            raise ValueError(f"window must be (start, end) with end > start, got {window!r}")
        keep = (t_u >= lo) & (t_u <= hi)
        t_u, u = t_u[keep], u[keep]
    finite = np.all(np.isfinite(u), axis=1)
    out = []
    for a, b in _runs(finite):
        ts, us = t_u[a:b], u[a:b]
        lo, hi = ts[0], ts[-1]
        sel = (t_y >= lo) & (t_y <= hi)
        if hi - lo < min_duration or np.count_nonzero(sel) < 10:
            continue
        ty, yy = t_y[sel], y[sel]
        # Setpoints as the vehicle saw them: held from each message to the next.
        idx = np.clip(np.searchsorted(ts, ty, side="right") - 1, 0, ts.size - 1)
        out.append(Experiment(ty, us[idx], yy, None))
    if not out:
        raise IdentifyError(
            f"{path}: no stretch of at least {min_duration} s with finite position setpoints"
        )
    return out


def load_session(path: Path) -> list[Experiment]:
    """Experiments from a ``gcs fly`` session folder: every trial with setpoints and mocap (the
    trial starts at rest at the gate), NED metres."""
    from gcs import session as gs

    try:
        records = gs.Session.open(path).trials()
    except Exception as exc:
        raise IdentifyError(f"{path}: cannot open the session ({exc})") from exc
    out = []
    for rec in records:
        sp, mo = rec.setpoints, rec.mocap
        if not sp or not mo or len(sp["t"]) < 2 or len(mo["t"]) < 10:
            continue
        sp_t, sp_pos = np.asarray(sp["t"], float), np.asarray(sp["pos"], float)
        mo_t, mo_pos = np.asarray(mo["t"], float), np.asarray(mo["pos"], float)
        order = np.argsort(mo_t, kind="stable")
        mo_t, mo_pos = mo_t[order], mo_pos[order]
        keep = np.concatenate([[True], np.diff(mo_t) > 0])
        mo_t, mo_pos = mo_t[keep], mo_pos[keep]
        sel = (mo_t >= sp_t[0]) & (mo_t <= sp_t[-1])
        if np.count_nonzero(sel) < 10:
            continue
        ty = mo_t[sel]
        idx = np.clip(np.searchsorted(sp_t, ty, side="right") - 1, 0, sp_t.size - 1)
        out.append(Experiment(ty - ty[0], sp_pos[idx], mo_pos[sel], None))
    if not out:
        raise IdentifyError(f"{path}: the session has no trial with setpoints and mocap")
    return out


def load_source(path: Path, window: tuple[float, float] | None = None) -> list[Experiment]:
    """Experiments from ``path``: a ``.ulg`` file, a ``steps.npz`` (or its folder), a session."""
    path = Path(path)
    if not path.exists():
        raise IdentifyError(f"{path}: no such file or folder")
    if path.is_file() and path.suffix.lower() == ".ulg":
        return load_ulog(path, window=window)
    if path.is_file() and path.suffix == ".npz":
        return load_steps(path)
    if path.is_dir() and (path / STEPS_FILE).exists():
        return load_steps(path / STEPS_FILE)
    if path.is_dir():
        return load_session(path)
    raise IdentifyError(f"{path}: expected a .ulg file, a {STEPS_FILE} or a session folder")


# ------------------------------------------------------------------------------------ fitting


def axis_segments(
    experiments: Sequence[Experiment], axis: int, dt: float, min_excitation: float = 0.05
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Uniformly resampled (t, u, y) segments of one axis for ``fit_axis``.

    Keeps experiments that stepped ``axis`` (or all axes) and whose setpoint on it moved by at
    least ``min_excitation`` metres. The held setpoint is resampled by holding, the position by
    linear interpolation.
    """
    ts, us, ys = [], [], []
    for ex in experiments:
        if ex.axis is not None and ex.axis != axis:
            continue
        u = ex.u[:, axis]
        if np.ptp(u) < min_excitation:
            continue
        t_u, y_u = idf.uniform_resample(ex.t, ex.y[:, axis], dt)
        idx = np.clip(np.searchsorted(ex.t, t_u + 1e-9, side="right") - 1, 0, ex.t.size - 1)
        ts.append(t_u - t_u[0])
        us.append(u[idx])
        ys.append(y_u)
    return ts, us, ys


def excited_axes(experiments: Sequence[Experiment], min_excitation: float = 0.05) -> str:
    """The axes (letters of "ned") whose setpoint moves by ``min_excitation`` m somewhere."""
    axes = "".join(
        name
        for i, name in enumerate(AXES)
        if any(
            (ex.axis is None or ex.axis == i) and np.ptp(ex.u[:, i]) >= min_excitation
            for ex in experiments
        )
    )
    if not axes:
        raise IdentifyError("no recorded setpoint moves by 5 cm or more: nothing to identify")
    return axes


def fit_experiments(
    experiments: Sequence[Experiment],
    axes: str = AXES,
    structure: str = "second",
    dt: float = 0.02,
    delay_max: float = 0.5,
) -> dict[str, idf.TransferFunctionFit]:
    """Fit every axis in ``axes`` (letters of "ned"); raises IdentifyError for an unexcited axis."""
    fits = {}
    for name in axes:
        i = AXES.index(name)
        ts, us, ys = axis_segments(experiments, i, dt)
        if not ts:
            raise IdentifyError(
                f"axis {name.upper()}: no experiment moves its setpoint (need a step of >= 5 cm)"
            )
        fits[name] = idf.fit_axis(ts, us, ys, structure=structure, delay_max=delay_max)
    return fits


def fit_table(fits: dict[str, idf.TransferFunctionFit]) -> str:
    """A plain-text table of the fits: one line per axis."""
    lines = [f"{'axis':<5}{'K':>7}{'wn':>8}{'zeta':>7}{'tau':>7}{'delay':>8}{'NRMSE':>8}{'VAF':>8}"]
    for name, f in fits.items():
        p = f.params

        def col(key: str, width: int, p: dict = p) -> str:
            return f"{p[key]:>{width}.3f}" if key in p else f"{'-':>{width}}"

        lines.append(
            f"{name.upper():<5}{col('K', 7)}{col('wn', 8)}{col('zeta', 7)}{col('tau', 7)}"
            f"{f.delay:>8.3f}{f.nrmse:>8.3f}{f.vaf:>7.1f}%"
        )
    return "\n".join(lines)


def model_toml(
    fits: dict[str, idf.TransferFunctionFit],
    source: str,
    base_text: str | None = None,
    feedforward: str = "none",
) -> str:
    """The model file text (``mission.model_file``) for ``fits`` identified in the mode
    ``feedforward`` (``meta.feedforward``); axes not fitted keep the model of ``base_text`` (a
    model file of the same mode) or the default model of the mode. Fit metadata per axis:
    structure, nrmse, vaf, n_samples, dt and the physical parameters."""
    from mission import model_file as mf

    base = mf.parse_model(base_text) if base_text else mf.default_model(feedforward)
    if len(fits) < 3:
        mf.check_mode(base, feedforward)
    axes = dict(base.axes)
    for name, fit in fits.items():
        info = dict(fitted_meta(fit))
        axes[name] = mf.AxisModel(fit.num, fit.den, fit.delay, info)
    meta = {
        "source": f"gcs identify from {source}",
        "fitted_axes": "".join(fits),
        "kept_axes_from": "" if len(fits) == 3 else str(base.meta.get("source", "default")),
        "feedforward": feedforward,
    }
    return mf.model_to_toml(mf.ModelFile(axes=axes, meta=meta))


def fitted_meta(fit: idf.TransferFunctionFit) -> dict[str, float | int | str]:
    """Scalar metadata of one fit for the model file."""
    info: dict[str, float | int | str] = {
        "structure": fit.structure,
        "nrmse": round(fit.nrmse, 6),
        "vaf": round(fit.vaf, 4),
        "n_samples": fit.n_samples,
        "dt": round(fit.dt, 9),
    }
    info.update({k: round(v, 6) for k, v in fit.params.items()})
    return info


# ------------------------------------------------------------------------------------- flight


def step_series(
    start: np.ndarray,
    axis: int,
    amplitude: float,
    hold: float,
    rate_hz: float,
    max_step: float,
    doublet: bool = False,
    pre: float = 1.0,
):
    """The setpoints of one experiment from rest at ``start`` (3,) NED [m] on ``axis``.

    ``pre`` s at ``start``, then a step of ``amplitude`` m held ``hold`` s (a doublet goes on
    to ``-amplitude`` for ``hold`` s), then back to ``start`` for ``hold`` s. Each step is the
    steepest ramp the setpoint checks allow (``max_step`` m per sample at ``rate_hz``): the
    recorded setpoints, not an ideal step, are what the fit uses. Returns a
    ``mission.setpoints.SetpointSeries`` (velocity None).
    """
    from mission.setpoints import SetpointSeries

    start = np.asarray(start, dtype=float)
    levels = [0.0, amplitude] + ([-amplitude] if doublet else []) + [0.0]
    n_pre, n_hold = round(pre * rate_hz), round(hold * rate_hz)
    values = [np.zeros(max(n_pre, 1))]
    for a, b in itertools.pairwise(levels):
        n_ramp = max(1, int(np.ceil(abs(b - a) / (0.999 * max_step))))
        values.append(a + (b - a) * np.arange(1, n_ramp + 1) / n_ramp)
        values.append(np.full(n_hold, b))
    offset = np.concatenate(values)
    pos = np.tile(start, (offset.size, 1))
    pos[:, axis] += offset
    return SetpointSeries(np.arange(offset.size) / rate_hz, pos, None, float(rate_hz))


def plan_experiments(cfg, start: np.ndarray, axes: str, args: argparse.Namespace) -> list:
    """(axis index, series) of every experiment, each checked like a ``gcs fly`` series
    (finite, inside the geofence minus its margin, bounded steps, speed and acceleration)
    before anything flies. Position-only: the steepest steps the checks allow; with
    ``trajectory.feedforward``: quintic ramps of ``args.ramp`` s carrying their derivatives."""
    from mission import setpoints

    gf, sf = cfg.geofence, cfg.safety
    mode = cfg.trajectory.feedforward
    fence = setpoints.Geofence.from_config(gf)
    rate = cfg.trajectory.stream_rate
    plan = []
    for name in axes:
        i = AXES.index(name)
        # Steps on D go up (negative down) first: away from the floor.
        amp = -args.amplitude if name == "d" else args.amplitude
        for _ in range(args.repeats):
            if mode == "none":
                series = step_series(start, i, amp, args.hold, rate, gf.max_step, args.doublet)
            else:
                levels = [amp, -amp, 0.0] if args.doublet else [amp, 0.0]
                ramp = getattr(args, "ramp", 1.0)
                series = setpoints.smooth_steps(start, i, levels, ramp, args.hold, rate, mode)
            try:
                setpoints.check_series(
                    series, fence, gf.margin, gf.max_step, max_speed=sf.max_speed, start=start,
                    max_accel=sf.max_accel,
                )  # fmt: skip
            except setpoints.SetpointError as exc:
                raise IdentifyError(
                    f"the {name.upper()} step of {amp:+.2f} m from {np.round(start, 2)} is "
                    f"refused: {exc}"
                ) from None
            plan.append((i, series))
    return plan


async def fly_experiments(
    campaign, plan: list, out: list[Experiment] | None = None
) -> list[Experiment]:
    """Fly every experiment of ``plan`` with the campaign engine's safety machinery: the
    initial-state gate at the start point before each one, every setpoint checked as it is
    sent, an abort on mocap loss, link loss, a pilot taking over or a deviation of more than
    the step amplitude plus ``safety.max_deviation`` from the setpoint. Completed experiments
    are appended to ``out`` (also when a later one aborts) and returned."""
    from gcs.engine import campaign as gc

    cfg = campaign.cfg
    out = [] if out is None else out
    for k, (axis, series) in enumerate(plan):
        gate_log: list[tuple] = []
        try:
            await campaign._gate(k, gate_log)
        except gc.TrialAborted as exc:
            raise IdentifyError(f"experiment {k} ({AXES[axis].upper()}): {exc.reason}") from None
        campaign.events.emit(
            "identify", f"experiment {k}: {AXES[axis].upper()} step", j=k, axis=AXES[axis]
        )
        span = float(np.max(np.abs(series.pos - series.pos[0])))
        limit = span + cfg.safety.max_deviation
        rec = campaign.mocap.record()

        def monitor(i: int, now: float, series=series, limit=limit) -> str | None:
            reason = campaign._flight_monitor()
            if reason is not None:
                return reason
            latest = campaign.mocap.latest
            if latest is not None:
                dev = float(
                    np.linalg.norm(np.asarray(latest.pos) - series.pos[min(i, len(series.pos) - 1)])
                )
                if dev > limit:
                    return f"deviation {dev:.2f} m from the setpoint > {limit:.2f} m"
            return None

        prog = gc._Program(series.pos, series.vel, monitor=monitor, record=True, acc=series.acc)
        try:
            reason = await campaign._run_program(prog)
        finally:
            trace = rec.stop()
        if reason is not None:
            raise IdentifyError(f"experiment {k} ({AXES[axis].upper()}) aborted: {reason}")
        t, pos = np.asarray(trace.t, dtype=float), np.asarray(trace.pos, dtype=float)
        sp_t = np.asarray(prog.sent_t, dtype=float)
        sp_pos = np.asarray(prog.sent_pos, dtype=float).reshape(-1, 3)
        sel = (t >= sp_t[0]) & (t <= sp_t[-1])
        idx = np.clip(np.searchsorted(sp_t, t[sel], side="right") - 1, 0, sp_t.size - 1)
        out.append(Experiment(t[sel] - sp_t[0], sp_pos[idx], pos[sel], axis))
        print(
            f"identify: experiment {k} ({AXES[axis].upper()}): {np.count_nonzero(sel)} "
            f"mocap samples, {sp_t.size} setpoints"
        )
    return out


async def _fly(args: argparse.Namespace, axes: str) -> tuple[list[Experiment], str, Path]:
    """Fly the experiments (take off, steps, land) and keep the recording; Ctrl-C lands."""
    from gcs.engine.campaign import Campaign, CampaignError
    from gcs.runner import FlyOptions, load_effective_config, parse_overrides
    from gcs.simproc import SimProcess
    from mission.config import config_to_dict

    options = FlyOptions(
        config=str(args.config) if args.config else None,
        sim=args.sim,
        overrides=parse_overrides(getattr(args, "overrides", None) or []),
    )
    cfg = load_effective_config(options)
    # Everything is checked before anything starts: trajectory, grid, learner, every step.
    start = np.asarray(Campaign(cfg, n_trials=1).grid.start, dtype=float)
    plan = plan_experiments(cfg, start, axes, args)
    record = Path(args.record) if args.record else _default_record_dir(cfg)
    experiments: list[Experiment] = []
    sim = None
    try:
        if args.sim:
            sim = SimProcess(config_to_dict(cfg)["sim"], mocap_key=cfg.mocap.key)
            endpoints = await sim.start()
            cfg = load_effective_config(options, endpoints.config_overrides())
        campaign = Campaign(cfg, n_trials=1)

        def show(event) -> None:
            if event.level != "info" or event.kind in ("phase", "identify", "preflight"):
                print(f"[{event.level}] {event.message}", file=sys.stderr, flush=True)

        campaign.events.add_listener(show)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, campaign.request_stop)
        try:
            await campaign.connect()
            await campaign.takeoff()
            await fly_experiments(campaign, plan, experiments)
        except CampaignError as exc:
            raise IdentifyError(str(exc)) from exc
        finally:
            await campaign.shutdown()
    finally:
        if sim is not None:
            await sim.stop()
        if experiments:  # keep what was flown, also after an abort
            record.mkdir(parents=True, exist_ok=True)
            save_steps(record / STEPS_FILE, experiments, cfg.trajectory.feedforward)
            if len(experiments) < len(plan):
                print(
                    f"identify: {len(experiments)} of {len(plan)} experiments kept in {record}",
                    file=sys.stderr,
                )
    where = "the simulated vehicle" if args.sim else cfg.vehicle.url
    return experiments, f"steps flown on {where} (recorded in {record})", record


def _default_record_dir(cfg) -> Path:
    import time

    return Path(cfg.session.root) / time.strftime("identify-%Y%m%d-%H%M%S")


# ----------------------------------------------------------------------------------------- CLI


def add_identify_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``identify`` subcommand to ``gcs``'s subparsers."""
    p = subparsers.add_parser(
        "identify",
        help="identify the per-axis setpoint -> position model (flight, session or ULog)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--out", required=True, type=Path, help="model file to write (TOML)")
    p.add_argument("--config", type=Path, help="configuration file (TOML)")
    p.add_argument("--sim", action="store_true", help="fly the embedded simulated vehicle")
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
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one configuration key, e.g. sim.seed=3",
    )
    return p


def _parse_axes(text: str) -> str:
    axes = text.strip().lower()
    if not axes or any(a not in AXES for a in axes) or len(set(axes)) != len(axes):
        raise ValueError(f"--axes must be distinct letters of 'ned', got {text!r}")
    return "".join(a for a in AXES if a in axes)


def run_identify(args: argparse.Namespace) -> int:
    """Run ``gcs identify``; returns the process exit code."""
    try:
        axes = _parse_axes(args.axes) if args.axes is not None else None
        for name in ("amplitude", "hold", "delay_max", "dt"):
            value = getattr(args, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {value}")
        if args.repeats < 1:
            raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
        ramp = getattr(args, "ramp", 1.0)
        if not np.isfinite(ramp) or ramp <= 0:
            raise ValueError(f"--ramp must be > 0, got {ramp}")
        mode = _configured_mode(args)
        if args.source is not None:
            experiments = load_source(args.source, window=args.window)
            source = str(args.source)
            mode = recorded_mode(args.source) or mode
            if axes is None:
                axes = excited_axes(experiments)
        else:
            axes = axes or AXES
            experiments, source, _ = asyncio.run(_fly(args, axes))
        structure = getattr(args, "structure", None) or ("second" if mode == "none" else "third")
        print(
            f"identify: {len(experiments)} experiment(s) from {source}, feed-forward {mode!r}, "
            f"structure {structure!r}"
        )
        fits = fit_experiments(
            experiments, axes, structure=structure, dt=args.dt, delay_max=args.delay_max
        )
        print(fit_table(fits))
        base_text = _current_model_text(args)
        if base_text is not None and _mode_of(base_text) != mode:
            base_text = None  # the configured model describes another mode: compare the default
        print(_compare_current(experiments, fits, base_text, args.dt, mode))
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


# ----------------------------------------------------------------------------------- internals


def _current_model_text(args: argparse.Namespace) -> str | None:
    """The text of the configuration's ``[model] file`` (None: the default model)."""
    from gcs.runner import FlyOptions, load_effective_config, parse_overrides, read_text

    options = FlyOptions(
        config=str(args.config) if getattr(args, "config", None) else None,
        overrides=parse_overrides(getattr(args, "overrides", None) or []),
    )
    cfg = load_effective_config(options)
    return read_text(cfg.model.file, "model.file") if cfg.model.file else None


def _configured_mode(args: argparse.Namespace) -> str:
    """The configuration's ``trajectory.feedforward``."""
    from gcs.runner import FlyOptions, load_effective_config, parse_overrides

    options = FlyOptions(
        config=str(args.config) if getattr(args, "config", None) else None,
        overrides=parse_overrides(getattr(args, "overrides", None) or []),
    )
    return load_effective_config(options).trajectory.feedforward


def _mode_of(model_text: str) -> str:
    from mission import model_file as mf

    return mf.parse_model(model_text).feedforward


def _compare_current(
    experiments: Sequence[Experiment],
    fits: dict[str, idf.TransferFunctionFit],
    base_text: str | None,
    dt: float,
    feedforward: str = "none",
) -> str:
    """One line: the NRMSE of the current model (of the mode) on the same data, per axis."""
    from mission import model_file as mf

    base = mf.parse_model(base_text) if base_text else mf.default_model(feedforward)
    parts = []
    for name in fits:
        ts, us, ys = axis_segments(experiments, AXES.index(name), dt)
        pred = [
            idf.predict(base.axes[name].tf, t, u, y[0]) for t, u, y in zip(ts, us, ys, strict=True)
        ]
        parts.append(f"{name.upper()} {idf.nrmse(ys, pred):.3f}")
    return f"current model ({base.meta.get('source', 'model file')}): NRMSE " + ", ".join(parts)


def _columns(path: Path, data: dict, topic: str, fields: Sequence[str]) -> np.ndarray:
    missing = [f for f in fields if f not in data[topic]]
    if missing:
        raise IdentifyError(f"{path}: topic {topic} has no field(s) {', '.join(missing)}")
    return np.column_stack([data[topic][f].astype(float) for f in fields])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [a, b) where ``mask`` is True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))
