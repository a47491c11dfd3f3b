"""The flight of `gcs identify`: position steps (optionally doublets) on each axis from the
hover point, flown on the campaign engine with the safety checks of ``gcs fly``.

Everything is checked before anything starts (`gcs.runner.build_fly_plan`, then every step's
setpoints, :func:`plan_experiments`); `gcs.runner.open_campaign` starts the simulator for
``--sim``, and lands, disarms and stops it whatever happens. Each experiment waits at the
initial-state gate, streams its setpoints while mocap records and stops at the first `Abort`
(mocap, link, a pilot taking over, a stop request, a deviation beyond the step plus
``safety.max_deviation``). The experiments flown are kept as ``steps.npz``, also after an abort.

Position-only (``trajectory.feedforward = "none"``): each step is the steepest ramp the
setpoint checks allow. With feed-forward the steps are quintic ramps of ``--ramp`` s sent with
their exact velocity (and acceleration), as the trial stream sends the derivatives of U_j.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import signal
import sys
import time
from pathlib import Path

import numpy as np

from gcs.engine.campaign import Campaign
from gcs.engine.events import Event
from gcs.engine.flight.pump import Program
from gcs.engine.trial import DeviationWatch, wait_at_gate
from gcs.identify.data import AXES, STEPS_FILE, Experiment, IdentifyError, held_index, save_steps
from gcs.runner import FlyOptions, build_fly_plan, open_campaign, parse_overrides
from mission import setpoints
from mission.config import Config

__all__ = [
    "StepPlan", "fly_experiments", "fly_identification", "fly_options", "plan_experiments",
    "step_series",
]  # fmt: skip

StepPlan = list[tuple[int, setpoints.SetpointSeries]]
"""The experiments to fly: (index of the stepped axis, its checked setpoints) each."""


def step_series(
    start: np.ndarray,
    axis: int,
    amplitude: float,
    hold: float,
    rate_hz: float,
    max_step: float,
    doublet: bool = False,
    pre: float = 1.0,
) -> setpoints.SetpointSeries:
    """The setpoints of one experiment from rest at ``start`` (3,) NED [m] on ``axis``.

    ``pre`` s at ``start``, then a step of ``amplitude`` m held ``hold`` s (a doublet goes on
    to ``-amplitude`` for ``hold`` s), then back to ``start`` for ``hold`` s. Each step is the
    steepest ramp the setpoint checks allow (``max_step`` m per sample at ``rate_hz``): the
    recorded setpoints, not an ideal step, are what the fit uses. Velocity None.
    """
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
    return setpoints.SetpointSeries(np.arange(offset.size) / rate_hz, pos, None, float(rate_hz))


def plan_experiments(
    cfg: Config, start: np.ndarray, axes: str, args: argparse.Namespace
) -> StepPlan:
    """Every experiment on ``axes`` (letters of "ned") from ``start`` (3,) NED [m], each checked
    like a ``gcs fly`` series (finite, inside the geofence minus its margin, bounded steps,
    speed and acceleration) before anything flies. ``args``: ``amplitude`` [m], ``hold`` [s],
    ``repeats``, ``doublet`` and ``ramp`` [s] (feed-forward only; default 1). Position-only:
    the steepest steps the checks allow; with ``trajectory.feedforward``: quintic ramps
    carrying their derivatives."""
    gf, sf = cfg.geofence, cfg.safety
    mode = cfg.trajectory.feedforward
    fence = setpoints.Geofence.from_config(gf)
    rate = cfg.trajectory.stream_rate
    plan: StepPlan = []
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
    campaign: Campaign, plan: StepPlan, out: list[Experiment] | None = None
) -> list[Experiment]:
    """Fly every experiment of ``plan`` on ``campaign.flight`` (connected, hovering at the start
    point): the initial-state gate before each one, every setpoint checked as it is sent, and
    the flight's watch plus a deviation of more than the step's span plus
    ``safety.max_deviation`` from the setpoint (`DeviationWatch`) stop it. Completed
    experiments (time from the first setpoint [s], NED [m]) are appended to ``out`` (also when
    a later one aborts) and returned; an abort raises IdentifyError."""
    flight, cfg = campaign.flight, campaign.cfg
    period = 1.0 / cfg.trajectory.stream_rate
    out = [] if out is None else out
    for k, (axis, series) in enumerate(plan):
        name = AXES[axis].upper()
        flight.trial_j = k  # the events of this experiment carry its index
        abort, _ = await wait_at_gate(flight, k, [])
        if abort is not None:
            raise IdentifyError(f"experiment {k} ({name}): {abort.detail}")
        campaign.events.emit("identify", f"experiment {k}: {name} step", j=k, axis=AXES[axis])
        span = float(np.max(np.abs(series.pos - series.pos[0])))
        limit = span + cfg.safety.max_deviation
        watch = DeviationWatch(flight, series.pos, limit, period, "setpoint")
        prog = Program(series.pos, series.vel, monitor=watch, record=True, acc=series.acc)
        watch.prog = prog
        rec = flight.mocap.record()
        try:
            abort = await flight.run_program(prog)
        finally:
            trace = rec.stop()
        if abort is not None:
            raise IdentifyError(f"experiment {k} ({name}) aborted: {abort.detail}")
        t, pos = np.asarray(trace.t, dtype=float), np.asarray(trace.pos, dtype=float)
        sp_t = np.asarray(prog.sent_t, dtype=float)
        sp_pos = np.asarray(prog.sent_pos, dtype=float).reshape(-1, 3)
        sel = (t >= sp_t[0]) & (t <= sp_t[-1])
        u = sp_pos[held_index(sp_t, t[sel])]
        out.append(Experiment(t[sel] - sp_t[0], u, pos[sel], axis))
        print(
            f"identify: experiment {k} ({name}): {np.count_nonzero(sel)} "
            f"mocap samples, {sp_t.size} setpoints"
        )
    return out


def fly_options(args: argparse.Namespace) -> FlyOptions:
    """The `gcs.runner` options of ``gcs identify``: ``--config``, ``--sim`` / ``--sitl``,
    ``--set``; no
    session folder, one trial."""
    config = getattr(args, "config", None)
    return FlyOptions(
        config=str(config) if config else None,
        sim=bool(getattr(args, "sim", False)),
        sitl=bool(getattr(args, "sitl", False)),
        overrides=parse_overrides(getattr(args, "overrides", None) or []),
        record=False,
        trials=1,
    )


async def fly_identification(
    args: argparse.Namespace, axes: str
) -> tuple[list[Experiment], str, Path]:
    """Fly the experiments on ``axes`` (take off, steps, land) and keep the recording in
    ``--record`` (default: a new folder under ``session.root``); Ctrl-C lands. Returns the
    experiments, a description of the source and the recording's folder."""
    options = fly_options(args)
    # Everything is checked before anything starts: configuration, plan, every step.
    plan = build_fly_plan(options)
    cfg = plan.cfg
    steps = plan_experiments(cfg, np.asarray(plan.grid.start, dtype=float), axes, args)
    record = Path(args.record) if args.record else default_record_dir(cfg)
    experiments: list[Experiment] = []
    try:
        async with open_campaign(options, plan) as campaign:
            campaign.events.add_listener(_show)
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.add_signal_handler(sig, campaign.request_stop)
            await campaign.connect()
            await campaign.takeoff()
            await fly_experiments(campaign, steps, experiments)
    finally:
        if experiments:  # keep what was flown, also after an abort
            record.mkdir(parents=True, exist_ok=True)
            save_steps(record / STEPS_FILE, experiments, cfg.trajectory.feedforward)
            if len(experiments) < len(steps):
                print(
                    f"identify: {len(experiments)} of {len(steps)} experiments kept in {record}",
                    file=sys.stderr,
                )
    where = (
        "the simulated vehicle" if options.sim else "PX4 SITL" if options.sitl else cfg.vehicle.url
    )
    return experiments, f"steps flown on {where} (recorded in {record})", record


def default_record_dir(cfg: Config) -> Path:
    """A new folder under ``session.root`` named after the local time."""
    return Path(cfg.session.root) / time.strftime("identify-%Y%m%d-%H%M%S")


def _show(event: Event) -> None:
    """Campaign events on stderr: warnings and errors, phases, the experiments, preflight."""
    if event.level != "info" or event.kind in ("phase", "identify", "preflight"):
        print(f"[{event.level}] {event.message}", file=sys.stderr, flush=True)
