"""The one checked entry point from a configuration to what a campaign flies.

`build_plan(cfg, csv_text, model_text)` builds, once, everything a flight needs before anything
connects: the trajectory and its ILC grid (checked against the geofence and the setpoint
limits, `mission.flight_path`), the geofence, the lifted model of the feed-forward mode flown,
the learner, U_0 and its setpoint series, checked sample by sample. The CLI, the TUI,
`gcs identify` and `gcs study` all take their flight from here.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from learner import LiftedModel
from mission import learning, setpoints
from mission.config import Config
from mission.flight_path import MAX_SAMPLES, build_grid, build_trajectory, check_trajectory
from mission.grid import IlcGrid
from mission.limits import VehicleLimits
from mission.trajectory import Trajectory

__all__ = [
    "MAX_SAMPLES",
    "Plan",
    "build_grid",
    "build_plan",
    "build_trajectory",
    "check_trajectory",
]


@dataclass(frozen=True)
class Plan:
    """A checked flight plan: what every trial of one campaign flies and how it is bounded.

    `learner` is the fresh learner (iteration 0) for `model` and `grid`; a plan is flown by one
    campaign, which owns and updates it. `U0` (N, ny) is its first input on the learning axes
    [m, NED] and `series0` U0's checked setpoint series at `trajectory.stream_rate`.
    """

    cfg: Config
    trajectory: Trajectory
    grid: IlcGrid
    geofence: setpoints.Geofence
    model: LiftedModel
    learner: Any
    U0: np.ndarray
    series0: setpoints.SetpointSeries
    csv_text: str | None = None
    model_text: str | None = None

    def series(self, U: np.ndarray) -> setpoints.SetpointSeries:
        """The stream series of U (N, ny), checked sample by sample: finite, inside the
        geofence minus its margin, steps below `geofence.max_step`, speed and acceleration
        below `safety.max_speed` / `max_accel` (SetpointError naming the first failure)."""
        return checked_series(self.cfg, self.trajectory, self.grid, self.geofence, U)

    def check_setpoint(self, last, pos, vel=None, ticks: int = 1, acc=None) -> str | None:
        """Why the setpoint `pos` (3,) NED [m] (with feed-forward `vel` [m/s], `acc`
        [m/s^2]) may not follow `last` (3,) sent `ticks` stream periods earlier (None: it may).
        The one check every streamed setpoint passes."""
        gf, sf = self.cfg.geofence, self.cfg.safety
        try:
            setpoints.check_setpoint(
                last, pos, self.geofence, gf.margin, gf.max_step * max(1, ticks), vel=vel,
                max_speed=sf.max_speed, acc=acc, max_accel=sf.max_accel,
            )  # fmt: skip
        except setpoints.SetpointError as exc:
            return str(exc)
        return None

    def new_learner(self, limits: VehicleLimits | None = None, cfg: Config | None = None):
        """A fresh learner for this plan's model and grid, bounded by the vehicle's `limits`
        (`mission.limits`) and configured by `cfg` (default: the plan's)."""
        return learning.build_learner(cfg or self.cfg, self.model, self.grid, limits=limits)

    def with_config(self, cfg: Config) -> Plan:
        """The same trajectory, grid and model with another `[learner]` configuration (the
        operator's edits between trials); the caller rebuilds its learner."""
        return replace(self, cfg=cfg)


def checked_series(
    cfg: Config, traj: Trajectory, grid: IlcGrid, fence: setpoints.Geofence, U: np.ndarray
) -> setpoints.SetpointSeries:
    """The stream series of U (N, ny) on `grid`, with the heading along the desired path when
    `trajectory.yaw = "follow"`, checked sample by sample (SetpointError)."""
    tc, gf = cfg.trajectory, cfg.geofence
    series = setpoints.stream_series(
        grid, U, tc.stream_rate, feedforward=tc.feedforward, interpolation=tc.interpolation
    )
    if tc.yaw == "follow":  # the heading along the desired path (the same every trial)
        yaw = setpoints.follow_yaw(traj, grid, tc.stream_rate, tc.max_yaw_rate)
        series = setpoints.with_yaw(series, yaw)
    setpoints.check_series(
        series, fence, gf.margin, gf.max_step, max_speed=cfg.safety.max_speed,
        start=grid.start, max_accel=cfg.safety.max_accel,
    )  # fmt: skip
    return series


def build_plan(cfg: Config, csv_text: str | None = None, model_text: str | None = None) -> Plan:
    """Build and check everything `cfg` flies, once. `csv_text` is the text of
    `trajectory.file` (`shape = "csv"`), `model_text` that of `model.file` (the caller reads
    both). Raises ConfigError (trajectory), ModelFileError, LimitsError or SetpointError (U_0's
    series) before anything connects."""
    traj, grid = build_grid(cfg, csv_text)
    fence = setpoints.Geofence.from_config(cfg.geofence)
    model = learning.build_model(cfg, grid, model_text=model_text)
    ilc = learning.build_learner(cfg, model, grid)
    U0 = np.asarray(ilc.initial_input(), dtype=float)
    series0 = checked_series(cfg, traj, grid, fence, U0)
    return Plan(cfg, traj, grid, fence, model, ilc, U0, series0, csv_text, model_text)
