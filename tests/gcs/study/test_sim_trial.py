"""In-process learning trials on the simulator: learning, initial-state correction, reuse across
speeds, identification. Small case (N = 184, 2D); about 1 minute in all (the slow part of the
study tests)."""

import numpy as np
import pytest

from learner.corrections import Correction, CorrectionLibrary, knots_of
from tools.sim_trial import CampaignOptions, identify_model, run_campaign


def test_learning_on_the_simulator_cuts_the_error(case):
    cfg, _, grid, model, ilc = case()
    seen = []
    trials = run_campaign(
        cfg,
        grid,
        model,
        ilc,
        CampaignOptions(iterations=2, floor_trials=0, seed=1),
        on_trial=seen.append,
    )
    assert [t.j for t in seen] == [0, 1, 2]
    assert all(t.flight.status == "ok" for t in trials)
    e = [t.e_pos for t in trials]
    assert e[0] > 0.2  # feedback alone lags the fast eight by decimetres
    assert e[1] < 0.3 * e[0]
    assert e[2] < e[1]
    f = trials[0].flight
    assert f.Y.shape == (grid.n_samples, 2)
    assert np.all(np.diff(f.t_mocap) > 0)
    assert f.t_mocap[-1] >= grid.t_y[-1]
    assert trials[-1].U_next.shape == grid.y_desired.shape


def test_initial_state_correction_keeps_random_offsets_from_corrupting_learning(case):
    """Offsets of up to 20 cm at every trial: with the correction the learned input (flown from
    the start point afterwards) is better than without it."""
    final = {}
    for corr in (True, False):
        cfg, _, grid, model, ilc = case(**{"learner.initial_state_correction": corr})
        trials = run_campaign(
            cfg,
            grid,
            model,
            ilc,
            CampaignOptions(iterations=4, initial_offset=0.2, floor_trials=1, seed=3),
        )
        assert any(np.linalg.norm(t.offset) > 0.05 for t in trials[:-1])
        assert np.linalg.norm(trials[-1].offset) == 0.0  # the floor trial starts on target
        assert (trials[1].x0 is not None) == corr
        final[corr] = trials[-1].e_pos
    assert final[True] < 0.9 * final[False]


def test_reuse_of_a_slow_correction_starts_the_fast_speed_close(case):
    cfg, straj, sgrid, smodel, silc = case(**{"trajectory.omega": 1.0})
    slow = run_campaign(cfg, sgrid, smodel, silc, CampaignOptions(iterations=2, floor_trials=0))
    lib = CorrectionLibrary()
    lib.add(
        Correction.from_learning(
            "eight",
            1.0,
            sgrid.t_u,
            knots_of(straj.duration, straj.window),
            sgrid.y_desired,
            slow[-1].U_next,
        )
    )
    cfg, traj, grid, model, ilc = case()
    U0 = lib.initial_input(
        "eight",
        cfg.trajectory.omega,
        grid.t_u,
        knots_of(traj.duration, traj.window),
        grid.y_desired,
    )
    e = {}
    for name, start in (("scratch", None), ("reuse", U0)):
        cfg, traj, grid, model, ilc = case()
        t0 = run_campaign(
            cfg, grid, model, ilc, CampaignOptions(iterations=0, floor_trials=0, U0=start)
        )
        e[name] = t0[0].e_pos
    assert e["reuse"] < 0.5 * e["scratch"]


def test_identified_model_matches_the_simulated_closed_loop(case):
    cfg, *_ = case()
    m = identify_model(cfg, seed=2, duration=3.0)
    for name in ("n", "e", "d"):
        ax = m.axes[name]
        assert ax.fit["nrmse"] < 0.05
        assert 0.9 < ax.dc_gain < 1.1
        assert 0.0 <= ax.delay < 0.4
    # the horizontal loops are slower than the vertical one (PX4's default gains)
    assert m.axes["n"].den[-1] < m.axes["d"].den[-1]


def test_bad_initial_input_names_the_argument(case):
    cfg, _, grid, model, ilc = case()
    with pytest.raises(ValueError, match="U0"):
        run_campaign(cfg, grid, model, ilc, CampaignOptions(iterations=0, U0=np.zeros((3, 2))))


def test_acceleration_feedforward_learns_the_fast_eight_with_no_input_refused():
    """omega = 2 rad/s, s = 1 m (2.8 m/s, 0.9 g) with acceleration feed-forward and the shipped
    configuration: every learned input passes the setpoint checks (the B-spline's end steps
    were accelerations the learner did not bound, and from j = 2 they were refused), and the
    error falls below position-only's plateau (7.5 cm) by j = 2."""
    from gcs.study.study import _build
    from mission.config import load_config

    cfg = load_config(
        None, {"trajectory.omega": 2.0, "trajectory.feedforward": "velocity+acceleration"}
    )
    _, grid, model, learner = _build(cfg, None, None)
    trials = run_campaign(cfg, grid, model, learner, CampaignOptions(iterations=2, floor_trials=0))
    assert [t.flight.status for t in trials] == ["ok"] * 3
    e = [t.e_pos for t in trials]
    assert e[2] < 0.035 and e[2] < 0.3 * e[0], e


def test_the_acceleration_weight_lets_feed_forward_learn_past_the_start():
    """The shipped configuration (acceleration feed-forward, w_acc = 0.03) at omega = 1: by
    j = 3 the error is below 0.3 cm, as position-only's. Without the weight the update kicks
    U_j at the start of the trial, where the model does not hold PX4's anti-windup, and the
    error goes up and down above 1 cm (8.1 / 1.5 / 3.3 / 1.1 cm, against 8.1 / 0.32 / 0.54 /
    0.15 cm)."""
    from gcs.study.study import _build
    from mission.config import load_config

    e = {}
    for w_acc in (0.0, None):
        over = {} if w_acc is None else {"learner.w_acc": w_acc}
        cfg = load_config(None, over)
        assert cfg.trajectory.feedforward == "velocity+acceleration"
        _, grid, model, learner = _build(cfg, None, None)
        opts = CampaignOptions(iterations=3, floor_trials=0)
        e[w_acc] = [t.e_pos for t in run_campaign(cfg, grid, model, learner, opts)]
    assert e[None][3] < 0.003 and e[None][3] < 0.3 * e[0.0][3], e
    assert max(e[0.0][2:]) > 0.01, e


class _RefusedUpdates:
    """The small case's learner, whose every update returns an input 50 m off (outside the
    geofence: its setpoints are refused)."""

    def __init__(self, ilc):
        self.ilc = ilc

    def __getattr__(self, name):
        return getattr(self.ilc, name)

    def update(self, U, Y, x0=None):
        return self.ilc.update(U, Y, x0=x0) + 50.0


def test_a_refused_input_keeps_u_j_with_the_learner_state_rolled_back(case):
    """As in a flight: the learned input's setpoints fail the checks, so U_j is flown again,
    the learner's state is the one before the update and the trial's note says why."""
    from gcs.study.study import TrialRecorder

    cfg, _, grid, model, ilc = case()
    learner = _RefusedUpdates(ilc)
    recorder = TrialRecorder(grid)
    opts = CampaignOptions(iterations=1, floor_trials=0, seed=1)
    trials = run_campaign(cfg, grid, model, learner, opts, on_trial=recorder.add)
    assert [t.flight.status for t in trials] == ["ok", "ok"]
    for t in trials:
        assert t.note.startswith(f"learner failed, keeping U_{t.j}"), t.note
        np.testing.assert_array_equal(t.U_next, t.U)
        assert int(t.learner_state["iteration"]) == 0
    np.testing.assert_array_equal(trials[1].U, trials[0].U)
    assert recorder.records[0].meta["learner_note"] == trials[0].note
