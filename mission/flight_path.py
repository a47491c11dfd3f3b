"""The trajectory of a configuration and its ILC grid, checked against the geofence, the
setpoint limits and the learner's bounds (`mission.plan` builds the rest of a flight on them)."""

from __future__ import annotations

import numpy as np

from mission import trajectory as trj
from mission.config_schema import Config, ConfigError, TrajectoryConfig, fence_key
from mission.grid import AXES, IlcGrid

MAX_SAMPLES = 10_000
"""Largest ILC grid per axis accepted by the configuration checks."""


def build_trajectory(tcfg: TrajectoryConfig, csv_text: str | None = None) -> trj.Trajectory:
    """The trajectory of the [trajectory] table; `csv_text` is the text of `tcfg.file` when
    `tcfg.shape == "csv"` (the caller reads the file)."""
    common = dict(
        omega=tcfg.omega,
        altitude=tcfg.altitude,
        spline_time=tcfg.spline_time,
        hover_ne=tcfg.hover_ne,
        loops=tcfg.loops,
    )
    if tcfg.shape == "figure_eight":
        return trj.figure_eight(scale=tcfg.scale, **common)
    if tcfg.shape == "circle":
        return trj.circle(radius=tcfg.scale, **common)
    if tcfg.shape == "lissajous":
        return trj.lissajous(
            amplitude=tcfg.scale * np.asarray(tcfg.lissajous_amplitude),
            frequency=tcfg.lissajous_frequency,
            phase=tcfg.lissajous_phase,
            **common,
        )
    if tcfg.shape == "csv":
        if csv_text is None:
            raise trj.TrajectoryError(
                "csv_text", 'trajectory.shape = "csv" needs the text of trajectory.file'
            )
        return trj.from_csv(csv_text)
    raise trj.TrajectoryError("tcfg.shape", f"unknown shape {tcfg.shape!r}")


def build_grid(cfg: Config, csv_text: str | None = None) -> tuple[trj.Trajectory, IlcGrid]:
    """The checked trajectory of `cfg` and its ILC grid at `trajectory.f_ilc` on
    `trajectory.axes`. Raises ConfigError if the trajectory does not fit the configuration."""
    traj = build_trajectory(cfg.trajectory, csv_text)
    check_trajectory(traj, cfg)
    return traj, IlcGrid.from_trajectory(traj, cfg.trajectory.f_ilc, cfg.trajectory.axes)


def check_trajectory(traj: trj.Trajectory, cfg: Config) -> None:
    """ConfigError unless `traj` fits `cfg`: inside the geofence minus its margin, steps between
    setpoints at the stream rate below `geofence.max_step`, speed below `safety.max_speed` when
    velocity feed-forward is on, the desired path within `learner.u_abs`, grid size bounded."""
    tr, gf = cfg.trajectory, cfg.geofence
    fine = traj.sample(max(tr.stream_rate, 100.0))
    lo = np.asarray(gf.min) + gf.margin
    hi = np.asarray(gf.max) - gf.margin
    for i, axis in enumerate("ned"):
        below, above = fine.pos[:, i].min(), fine.pos[:, i].max()
        if below < lo[i] - 1e-9 or above > hi[i] + 1e-9:
            raise ConfigError(
                fence_key(tr, i, lo, hi),
                f"the {traj.name or 'trajectory'} spans {axis} [{below:.3f}, {above:.3f}] m, "
                f"outside the geofence minus margin [{lo[i]:g}, {hi[i]:g}] m "
                "(shrink trajectory.scale / altitude or widen geofence.min/max)",
            )
    vmax = fine.max_speed()
    step = vmax / tr.stream_rate
    if step > gf.max_step:
        raise ConfigError(
            "geofence.max_step",
            f"the trajectory's top speed {vmax:.3f} m/s needs steps of {step:.4f} m at "
            f"{tr.stream_rate:g} Hz, above max_step {gf.max_step:g} m",
        )
    if tr.feedforward != "none" and vmax > cfg.safety.max_speed:
        raise ConfigError(
            "safety.max_speed",
            f"the trajectory's top speed {vmax:.3f} m/s exceeds max_speed "
            f"{cfg.safety.max_speed:g} m/s",
        )
    amax = float(np.max(np.linalg.norm(fine.acc, axis=1)))
    if tr.feedforward == "velocity+acceleration" and amax > cfg.safety.max_accel:
        raise ConfigError(
            "safety.max_accel",
            f"the trajectory's top acceleration {amax:.3f} m/s^2 exceeds max_accel "
            f"{cfg.safety.max_accel:g} m/s^2",
        )
    n = int(np.ceil(traj.duration * tr.f_ilc))
    if n > MAX_SAMPLES:
        raise ConfigError(
            "trajectory.f_ilc",
            f"{traj.duration:.1f} s at {tr.f_ilc:g} Hz gives {n} samples per axis, more than "
            f"{MAX_SAMPLES}",
        )
    peak = np.abs(fine.pos[:, list(AXES[tr.axes])]).max()
    if peak >= cfg.learner.u_abs:
        raise ConfigError(
            "learner.u_abs",
            f"the desired path reaches |{peak:.3f}| m on the learning axes; u_abs "
            f"{cfg.learner.u_abs:g} m would make the input constraints infeasible",
        )
