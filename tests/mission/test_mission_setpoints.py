"""Setpoint streams (interpolation, feed-forward), the geofence and the pre-flight checks."""

import numpy as np
import pytest

from mission.grid import IlcGrid
from mission.setpoints import (
    Geofence,
    SetpointError,
    SetpointSeries,
    check_series,
    check_setpoint,
    stream_series,
)
from mission.trajectory import figure_eight

FENCE = Geofence((-6.0, -3.0, -4.0), (6.0, 3.0, 0.0))


@pytest.fixture(scope="module")
def grid():
    return IlcGrid.from_trajectory(figure_eight(), f_ilc=20.0, axes="ne")


def test_linear_stream_hits_ilc_samples_and_interpolates(grid) -> None:
    rng = np.random.default_rng(5)
    U = grid.y_desired + 0.01 * rng.normal(size=grid.y_desired.shape)
    s = stream_series(grid, U, rate_hz=50.0)
    assert s.vel is None and s.rate_hz == 50.0
    np.testing.assert_allclose(np.diff(s.t), 0.02)
    assert s.t[0] == 0.0 and s.t[-1] >= grid.t_u[-1] and s.t[-2] < grid.t_u[-1]
    full = grid.full_setpoints(U)
    # every 2nd ILC sample (0.1 s) is a common tick of the 20 Hz and 50 Hz grids
    for k in range(0, grid.n_samples, 2):
        i = round(grid.t_u[k] * 50)
        np.testing.assert_allclose(s.pos[i], full[k], atol=1e-12)
    # midway between two ILC samples (t = 0.05 k + 0.03 is not a tick; 0.1 k + 0.04 is)
    for k in (0, 20, 101):
        t_mid = grid.t_u[2 * k] + 0.04
        i = round(t_mid * 50)
        a, b = full[2 * k], full[2 * k + 1]
        np.testing.assert_allclose(s.pos[i], a + 0.8 * (b - a), atol=1e-12)
    np.testing.assert_allclose(s.pos[:, 2], -1.5)
    # no overshoot: each setpoint lies between its neighbouring ILC samples
    k = np.clip(np.searchsorted(grid.t_u, s.t, side="right") - 1, 0, grid.n_samples - 2)
    lo = np.minimum(full[k], full[k + 1]) - 1e-12
    hi = np.maximum(full[k], full[k + 1]) + 1e-12
    inside = s.t <= grid.t_u[-1]
    assert np.all((s.pos[inside] >= lo[inside]) & (s.pos[inside] <= hi[inside]))


def test_velocity_feedforward_is_the_derivative_of_the_interpolated_U(grid) -> None:
    U = grid.y_desired
    for method in ("linear", "pchip"):
        s = stream_series(grid, U, rate_hz=100.0, feedforward="velocity", interpolation=method)
        assert s.vel is not None and s.vel.shape == s.pos.shape
        inside = (s.t > 0.05) & (s.t < grid.t_u[-1] - 0.05)
        # the integral of the velocity reproduces the positions (trapezoid over 10 ms)
        dp = np.diff(s.pos, axis=0)[inside[1:]]
        if method == "pchip":
            v_mid = 0.5 * (s.vel[1:] + s.vel[:-1])[inside[1:]]
            # (the velocity sent is the mean over the setpoint's period: to O(T^2) where
            # pchip's second derivative jumps at the ILC samples)
            np.testing.assert_allclose(dp, v_mid * 0.01, atol=5e-5)
        else:
            np.testing.assert_allclose(dp, s.vel[:-1][inside[1:]] * 0.01, atol=1e-9)
        # and tracks the trajectory's own velocity (U = Y_d is the path one sample ahead)
        traj_vel = figure_eight().at(s.t + grid.dt)[1]
        err = np.abs(s.vel[inside] - traj_vel[inside]).max()
        assert err < 0.1, method
        if method == "linear":
            np.testing.assert_allclose(s.vel[s.t > grid.t_u[-1]], 0.0)
        else:  # means over each setpoint's period: held, they add up to the path exactly
            np.testing.assert_allclose(s.vel.sum(axis=0) * 0.01, s.pos[-1] - s.pos[0], atol=1e-9)
        np.testing.assert_allclose(s.vel[:, 2], 0.0, atol=1e-12)
    # pchip velocity is continuous, linear is piecewise constant with jumps
    lin = stream_series(grid, U, 100.0, "velocity", "linear")
    smooth = stream_series(grid, U, 100.0, "velocity", "pchip")
    assert np.abs(np.diff(smooth.vel, axis=0)).max() < np.abs(np.diff(lin.vel, axis=0)).max()


def test_stream_arguments(grid) -> None:
    with pytest.raises(ValueError, match="feedforward"):
        stream_series(grid, grid.y_desired, feedforward="acc")
    with pytest.raises(ValueError, match="interpolation"):
        stream_series(grid, grid.y_desired, interpolation="akima")
    with pytest.raises(ValueError, match="rate_hz"):
        stream_series(grid, grid.y_desired, rate_hz=0.0)
    with pytest.raises(ValueError, match="U: expected shape"):
        stream_series(grid, grid.y_desired[:-1])


def test_geofence() -> None:
    assert FENCE.contains((0, 0, -1.5), margin=0.3)
    assert not FENCE.contains((5.8, 0, -1.5), margin=0.3)
    assert FENCE.contains((5.8, 0, -1.5))
    assert not FENCE.contains((0, 0, np.nan))
    lo, hi = FENCE.inner(0.5)
    np.testing.assert_allclose(lo, [-5.5, -2.5, -3.5])
    np.testing.assert_allclose(hi, [5.5, 2.5, -0.5])
    with pytest.raises(ValueError, match="max: must exceed min"):
        Geofence((0, 0, 0), (1, 1, 0))
    with pytest.raises(ValueError, match="min"):
        Geofence((0, 0), (1, 1, 1))
    with pytest.raises(ValueError, match="margin"):
        FENCE.inner(2.5)


def test_check_series_passes_a_good_series_and_names_the_first_bad_one(grid) -> None:
    s = stream_series(grid, grid.y_desired, 50.0, "velocity")
    check_series(s, FENCE, margin=0.3, max_step=0.1, max_speed=3.0, start=grid.start)

    def broken(i, value, field="pos"):
        pos, vel = s.pos.copy(), s.vel.copy()
        (pos if field == "pos" else vel)[i] = value
        return SetpointSeries(s.t, pos, vel, s.rate_hz)

    cases = [
        (broken(40, [np.nan, 0, -1.5]), 40, "not finite"),
        (broken(41, [0.0, 2.9, -1.5]), 41, "e = 2.900 m is outside the geofence"),
        (broken(42, s.pos[42] + np.array([0.3, 0, 0])), 42, "from the previous setpoint > 0.1 m"),
        (broken(43, [np.inf, 0, 0], "vel"), 43, "velocity"),
        (broken(44, [5.0, 0, 0], "vel"), 44, "5.000 m/s > 3.0"),
    ]
    for series, index, reason in cases:
        with pytest.raises(SetpointError) as info:
            check_series(series, FENCE, margin=0.3, max_step=0.1, max_speed=3.0)
        assert info.value.index == index
        assert reason in info.value.reason
        assert str(info.value).startswith(f"setpoint {index}: ")
    # the first failing index wins, whatever the kind of failure
    two = broken(50, [0.0, 2.9, -1.5])
    two.pos[30] = np.nan
    with pytest.raises(SetpointError, match="setpoint 30: "):
        check_series(two, FENCE, 0.3, 0.1)
    # from the start point: a first setpoint far from the vehicle is refused
    with pytest.raises(SetpointError, match="setpoint 0: step"):
        check_series(s, FENCE, 0.3, 0.1, start=grid.start + np.array([0.5, 0, 0]))
    # a series of a steady walk with steps just under/over the bound
    t = np.arange(100) / 50.0
    walk = np.stack([0.099 * np.arange(100) - 4.9, np.zeros(100), -np.ones(100)], axis=1)
    check_series(SetpointSeries(t, walk, None, 50.0), FENCE, 0.3, 0.1)
    walk[60:] += 0.002
    with pytest.raises(SetpointError, match="setpoint 60: step"):
        check_series(SetpointSeries(t, walk, None, 50.0), FENCE, 0.3, 0.1)


def test_check_setpoint_single() -> None:
    check_setpoint(None, (0, 0, -1), FENCE, 0.3, 0.1)
    check_setpoint((0, 0, -1), (0.05, 0.05, -1), FENCE, 0.3, 0.1, vel=(1, 0, 0), max_speed=2.0)
    with pytest.raises(SetpointError, match="setpoint 7: step") as info:
        check_setpoint((0, 0, -1), (0.2, 0, -1), FENCE, 0.3, 0.1, index=7)
    assert info.value.index == 7
    with pytest.raises(SetpointError, match=r"^setpoint: d = 0\.100 m is outside"):
        check_setpoint(None, (0, 0, 0.1), FENCE, 0.3, 0.1)
    with pytest.raises(SetpointError, match="velocity feed-forward"):
        check_setpoint(None, (0, 0, -1), FENCE, 0.3, 0.1, vel=(3, 0, 0), max_speed=2.0)
    with pytest.raises(ValueError, match="max_step"):
        check_setpoint(None, (0, 0, -1), FENCE, 0.3, 0.0)


@pytest.mark.parametrize("shape", ["figure_eight", "circle", "lissajous"])
@pytest.mark.parametrize("feedforward", ["none", "velocity"])
def test_shipped_defaults_give_a_series_that_passes_the_checks(shape, feedforward) -> None:
    from mission.config import load_config
    from mission.plan import build_grid

    overrides = {"trajectory.shape": shape, "trajectory.feedforward": feedforward}
    if shape == "lissajous":
        overrides |= {"trajectory.omega": 0.4, "trajectory.scale": 0.8}
    cfg = load_config(overrides=overrides)
    _, grid = build_grid(cfg)
    tc, gf = cfg.trajectory, cfg.geofence
    s = stream_series(grid, grid.y_desired, tc.stream_rate, tc.feedforward, tc.interpolation)
    check_series(
        s, Geofence.from_config(gf), gf.margin, gf.max_step, cfg.safety.max_speed, grid.start
    )
    assert (s.vel is None) == (feedforward == "none")
