"""Identification in a feed-forward mode: the experiments carry the derivatives the trials will
send, the model file records its mode, and the model predicts a flight of that mode."""

import argparse

import numpy as np
import pytest

from gcs import identify as gi
from learner.identification import predict
from mission.config import load_config
from mission.grid import IlcGrid
from mission.model_file import check_mode, parse_model
from mission.plan import build_grid
from mission.setpoints import stream_series
from tools.sim_trial import SimRig, identify_model

VA = {"trajectory.feedforward": "velocity+acceleration"}
NONE = {"trajectory.feedforward": "none"}


def args(**kw):
    base = dict(amplitude=0.5, hold=3.0, repeats=1, doublet=False, ramp=1.0)
    return argparse.Namespace(**{**base, **kw})


def test_experiments_of_a_mode_carry_its_derivatives_and_pass_the_checks() -> None:
    cfg = load_config(None, VA)
    start = np.array([0.0, 0.0, -1.5])
    plan = gi.plan_experiments(cfg, start, "ne", args())
    assert [axis for axis, _ in plan] == [0, 1]
    for axis, s in plan:
        assert s.vel is not None and s.acc is not None
        assert np.abs(s.vel[:, axis]).max() == pytest.approx(1.875 * 0.5, rel=0.01)
        np.testing.assert_allclose(s.pos[-1], start)
    pos_only = gi.plan_experiments(load_config(None, NONE), start, "n", args())
    assert pos_only[0][1].vel is None  # position-only: the steepest steps, no feed-forward


def test_a_model_identified_in_a_mode_records_it_and_predicts_that_mode(tmp_path) -> None:
    cfg = load_config(None, {**VA, "trajectory.omega": 1.5})
    model = identify_model(cfg, seed=1)
    assert model.feedforward == "velocity+acceleration"
    check_mode(model, "velocity+acceleration")
    with pytest.raises(ValueError, match="identified with"):
        check_mode(model, "none")
    # it predicts the figure-eight flown with acceleration feed-forward, which the
    # position-only model does not
    _, grid = build_grid(cfg)
    rig = SimRig(cfg, grid, seed=2)
    flight = rig.fly(np.array(grid.y_desired))
    none = identify_model(load_config(None, {**NONE, "trajectory.omega": 1.5}), seed=1)
    t = np.arange(0.0, flight.t_sp[-1], 0.02)
    errs = {}
    for name, m in (("mode", model), ("none", none)):
        e = []
        for i, a in enumerate("ne"):
            u = np.interp(t, flight.t_sp, flight.pos_sp[:, i])
            y = np.interp(t, flight.t_mocap, flight.pos_mocap[:, i])
            e.append(np.abs(predict(m.axes[a].tf, t, u, y[0]) - y).max())
        errs[name] = max(e)
    assert errs["mode"] < 0.1 and errs["mode"] < 0.25 * errs["none"], errs
    # the model file gcs identify writes carries the mode
    text = gi.model_toml({}, "test", base_text=None, feedforward="velocity+acceleration")
    assert parse_model(text).feedforward == "velocity+acceleration"


def test_recorded_mode_of_steps_and_sessions(tmp_path) -> None:
    ex = gi.Experiment(np.arange(3.0), np.zeros((3, 3)), np.zeros((3, 3)), 0)
    gi.save_steps(tmp_path / gi.STEPS_FILE, [ex], "velocity")
    assert gi.recorded_mode(tmp_path) == "velocity"
    assert gi.recorded_mode(tmp_path / gi.STEPS_FILE) == "velocity"
    grid = IlcGrid.from_trajectory(build_grid(load_config())[0], 20.0, "ne")
    assert stream_series(grid, grid.y_desired, 50.0).vel is None
