"""The correction library: time mapping, transfer across speeds, plain-array round trip."""

import numpy as np
import pytest

from learner.corrections import (
    Correction,
    CorrectionLibrary,
    knots_of,
    speed_ratio,
    time_map,
    trajectory_key,
    transfer,
)
from mission.grid import IlcGrid
from mission.trajectory import figure_eight

TAU, INERTIA = (
    0.6,
    0.25,
)  # a lag-plus-inertia loop: the exact inverse is U = Yd + TAU Yd' + INERTIA Yd''


def _case(omega: float, f_ilc: float = 20.0):
    traj = figure_eight(scale=1.0, omega=omega, spline_time=3.0)
    grid = IlcGrid.from_trajectory(traj, f_ilc=f_ilc, axes="ne")
    t = grid.t_u
    _, vel, acc = traj.at(t + grid.dt)
    ideal = TAU * vel[:, :2] + INERTIA * acc[:, :2]  # correction an ideal learner converges to
    return traj, grid, ideal


def test_time_map_and_speed_ratio_are_piecewise_linear():
    ks = [0.0, 3.0, 15.0, 18.0]
    kd = [0.0, 3.0, 9.0, 12.0]
    assert np.allclose(time_map(ks, kd, [0.0, 1.5, 6.0, 10.5, 12.0]), [0.0, 1.5, 9.0, 16.5, 18.0])
    assert np.allclose(speed_ratio(ks, kd, [1.0, 6.0, 11.0]), [1.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="knots_dst"):
        time_map(ks, [0.0, 1.0], [0.5])


def test_derivative_transfer_predicts_the_fast_correction_from_the_slow_one():
    slow_traj, slow_grid, slow_ideal = _case(0.5)
    fast_traj, fast_grid, fast_ideal = _case(1.0, f_ilc=25.0)
    c = Correction.from_learning(
        trajectory_key(shape="figure_eight", scale=1.0, axes="ne"),
        0.5,
        slow_grid.t_u,
        knots_of(slow_traj.duration, slow_traj.window),
        slow_grid.y_desired,
        slow_grid.y_desired + slow_ideal,
    )
    knots = knots_of(fast_traj.duration, fast_traj.window)
    scale = np.abs(fast_ideal).mean()
    err = {
        m: np.abs(
            transfer(c, fast_grid.t_u, knots, fast_grid.y_desired, method=m) - fast_ideal
        ).mean()
        for m in ("derivatives", "amplitude", "time")
    }
    assert err["derivatives"] < 0.05 * scale
    assert err["derivatives"] < 0.25 * err["time"]
    assert err["amplitude"] < err["time"]


def test_library_nearest_speed_initial_input_and_round_trip():
    lib = CorrectionLibrary()
    key = trajectory_key(shape="figure_eight", scale=1.0, axes="ne")
    for omega in (0.5, 0.8):
        traj, grid, ideal = _case(omega)
        lib.add(
            Correction.from_learning(
                key,
                omega,
                grid.t_u,
                knots_of(traj.duration, traj.window),
                grid.y_desired,
                grid.y_desired + ideal,
                iterations=5,
                e_pos=0.01,
            )
        )
    assert lib.speeds(key) == [0.5, 0.8]
    assert lib.nearest(key, 1.0).omega == 0.8
    assert lib.nearest("other", 1.0) is None
    traj, grid, ideal = _case(1.0)
    knots = knots_of(traj.duration, traj.window)
    assert lib.initial_input("other", 1.0, grid.t_u, knots, grid.y_desired) is None
    U0 = lib.initial_input(key, 1.0, grid.t_u, knots, grid.y_desired)
    assert U0.shape == grid.y_desired.shape
    assert np.abs(U0 - grid.y_desired - ideal).mean() < 0.05 * np.abs(ideal).mean()
    back = CorrectionLibrary.from_arrays(lib.to_arrays())
    assert back.speeds(key) == [0.5, 0.8]
    U0b = back.initial_input(key, 1.0, grid.t_u, knots, grid.y_desired)
    assert np.array_equal(U0, U0b)


def test_bad_input_names_the_argument():
    traj, grid, ideal = _case(1.0)
    knots = knots_of(traj.duration, traj.window)
    with pytest.raises(ValueError, match="omega"):
        Correction.from_learning("k", -1.0, grid.t_u, knots, grid.y_desired, grid.y_desired)
    with pytest.raises(ValueError, match="U"):
        Correction.from_learning("k", 1.0, grid.t_u, knots, grid.y_desired, grid.y_desired[:, :1])
    c = Correction.from_learning("k", 1.0, grid.t_u, knots, grid.y_desired, grid.y_desired + ideal)
    with pytest.raises(ValueError, match="method"):
        transfer(c, grid.t_u, knots, grid.y_desired, method="magic")
    with pytest.raises(ValueError, match="knots"):
        transfer(c, grid.t_u, knots[:2], grid.y_desired)
    with pytest.raises(ValueError, match="omega"):
        trajectory_key(omega=1.0)
    with pytest.raises(ValueError, match="arrays"):
        CorrectionLibrary.from_arrays({})


# ---------------------------------------------------------------------- start-state correction
@pytest.mark.parametrize("kind", ["bias", "gust"])
def test_bias_and_gust_offsets_start_off_target_with_the_setpoint_on_it(case, kind):
    """The study's offset cases: the gate holds the start point, a steady wind (bias) or a gust
    in the dwell moves the vehicle; the x0 given to the learner is the model's state of the
    recorded gate window, whose output is the measured start (within mocap noise)."""
    from tools.sim_trial import CampaignOptions, run_campaign

    loose = {"gate.radius": 0.3, "gate.speed": 0.5} if kind == "gust" else {}
    cfg, _, grid, model, ilc = case(**{"learner.initial_state_correction": True, **loose})
    push = {"bias_wind": 1.0} if kind == "bias" else {"gust": 2.0}
    trials = run_campaign(
        cfg, grid, model, ilc, CampaignOptions(iterations=1, floor_trials=0, seed=3, **push)
    )
    axes = list(grid.axes)
    start = np.asarray(grid.start, dtype=float)
    assert max(np.linalg.norm((t.flight.start_pos - start)[axes]) for t in trials) > 0.02
    for t in trials:
        f = t.flight
        np.testing.assert_array_equal(f.setpoint, start)
        assert f.gate_t.size > 10 and f.gate_t[-1] <= 0.0
        off = (f.start_pos - start)[axes]  # pushed off the start point
        y0 = np.concatenate(
            [b.C @ t.x0[k * b.nx : (k + 1) * b.nx] for k, b in enumerate(model.blocks)]
        )
        np.testing.assert_allclose(y0, off, atol=0.01)
        if kind == "gust":
            assert np.linalg.norm(f.start_vel[axes]) > 0.02  # still moving at u(0)
