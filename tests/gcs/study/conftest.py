"""A small simulated learning case shared by the study tests (short eight, N = 184, 2D)."""

import pytest

from mission.config import load_config
from mission.learning import build_learner, build_model
from mission.plan import build_grid

# The closed loop of the simulated micro270 as identified on it (tools.sim_trial.identify_model).
SIM_MODEL = """
format = "kilc-model"
version = 1
[axes.n]
num = [1.71]
den = [1.0, 1.47, 1.75]
delay = 0.15
[axes.e]
num = [1.71]
den = [1.0, 1.47, 1.75]
delay = 0.15
[axes.d]
num = [5.2]
den = [1.0, 4.56, 5.26]
delay = 0.04
"""

SMALL = {
    "trajectory.scale": 1.0,
    "trajectory.omega": 1.5,
    "trajectory.spline_time": 2.5,
    "trajectory.axes": "ne",
    "trajectory.feedforward": "none",  # SIM_MODEL is the position-only loop
    "learner.w_du": 0.1,
    "sim.turbulence": 0.02,
    "geofence.max_step": 0.5,
}


def small_case(**overrides):
    """(cfg, traj, grid, model, learner) of the small case with `overrides` (dotted keys)."""
    cfg = load_config(None, {**SMALL, **overrides})
    traj, grid = build_grid(cfg)
    model = build_model(cfg.model, grid, model_text=SIM_MODEL)
    return cfg, traj, grid, model, build_learner(cfg.learner, model, grid)


@pytest.fixture
def case():
    return small_case
