"""The ILC grid (one-step shift, axes, window) and resampling the measured path onto it."""

import numpy as np
import pytest

from mission.grid import CoverageError, IlcGrid, resample
from mission.trajectory import figure_eight, lissajous


@pytest.fixture(scope="module")
def traj():
    return figure_eight(scale=1.0, omega=1.0, altitude=1.5, spline_time=3.0)


def test_one_step_shift_and_shapes(traj) -> None:
    g = IlcGrid.from_trajectory(traj, f_ilc=20.0, axes="ne")
    n = int(np.ceil(traj.duration * 20))
    assert g.n_samples == n and g.dt == pytest.approx(0.05)
    np.testing.assert_allclose(g.t_u, np.arange(n) * 0.05)
    np.testing.assert_allclose(g.t_y, (np.arange(n) + 1) * 0.05)
    assert g.y_desired.shape == (n, 2) and g.axes == (0, 1) and g.ny == 2
    np.testing.assert_allclose(g.y_desired, traj.at(g.t_y)[0][:, :2])
    assert g.t_y[-1] >= traj.duration  # the outputs cover the whole trajectory
    np.testing.assert_allclose(g.y_desired[-1], traj.hover[:2], atol=1e-12)
    g3 = IlcGrid.from_trajectory(traj, f_ilc=10.0, axes="ned")
    assert g3.y_desired.shape == (g3.n_samples, 3) and g3.axes == (0, 1, 2)


def test_window_mask_is_the_eight_only(traj) -> None:
    g = IlcGrid.from_trajectory(traj, f_ilc=20.0)
    w0, w1 = traj.window
    assert g.window_mask.dtype == bool
    np.testing.assert_array_equal(g.window_mask, (g.t_y >= w0 - 1e-9) & (g.t_y <= w1 + 1e-9))
    # on the eight the desired path is eq. 3.1; outside it is on a spline
    tau = g.t_y[g.window_mask] - w0
    np.testing.assert_allclose(g.y_desired[g.window_mask, 1], np.cos(tau), atol=1e-12)
    assert 0 < g.window_mask.sum() < g.n_samples
    assert g.window_mask.sum() == pytest.approx(2 * np.pi * 20, abs=1.5)


def test_full_setpoints_holds_the_other_axes(traj) -> None:
    g = IlcGrid.from_trajectory(traj, f_ilc=20.0, axes="ne")
    U = g.y_desired + 0.1
    sp = g.full_setpoints(U)
    assert sp.shape == (g.n_samples, 3)
    np.testing.assert_allclose(sp[:, :2], U)
    np.testing.assert_allclose(sp[:, 2], -1.5)
    np.testing.assert_allclose(g.hold, traj.hover)
    # a 3D path: the held down axis follows the desired path, the learned ones come from U
    lj = lissajous(amplitude=(0.5, 0.5, 0.2), frequency=(1, 2, 1), omega=0.5)
    g2 = IlcGrid.from_trajectory(lj, f_ilc=20.0, axes="ne")
    sp2 = g2.full_setpoints(np.zeros((g2.n_samples, 2)))
    np.testing.assert_allclose(sp2[:, 2], g2.y_desired_full[:, 2])
    assert np.ptp(sp2[:, 2]) > 0.3
    with pytest.raises(ValueError, match="U: expected shape"):
        g.full_setpoints(np.zeros((g.n_samples, 3)))
    with pytest.raises(ValueError, match="U: non-finite"):
        g.full_setpoints(np.full((g.n_samples, 2), np.nan))


def test_bad_grid_arguments(traj) -> None:
    with pytest.raises(ValueError, match="axes"):
        IlcGrid.from_trajectory(traj, axes="xy")
    with pytest.raises(ValueError, match="f_ilc"):
        IlcGrid.from_trajectory(traj, f_ilc=0.0)


def _mocap(traj, rate, t_end, rng, jitter=0.0, offset=0.0, noise=0.0):
    t = np.arange(-0.5, t_end, 1.0 / rate)
    t = t + rng.uniform(-jitter, jitter, t.size)
    pos = traj.at(t)[0] + noise * rng.normal(size=(t.size, 3))
    return t + offset, pos


def test_resample_recovers_the_path_with_jitter_and_small_gaps(traj) -> None:
    g = IlcGrid.from_trajectory(traj, f_ilc=20.0, axes="ned")
    rng = np.random.default_rng(3)
    t, pos = _mocap(traj, 120.0, traj.duration + 0.5, rng, jitter=2e-3, offset=100.0)
    keep = np.ones(t.size, bool)
    keep[300:306] = False  # a 50 ms dropout
    t, pos = t[keep], pos[keep]
    perm = rng.permutation(t.size)  # arrival order does not matter
    Y = resample(t[perm], pos[perm], g, max_gap=0.1, t0=100.0)
    assert Y.shape == (g.n_samples, 3)
    # linear interpolation error on a 1.4 m/s path sampled at 120 Hz: well under 1 mm
    np.testing.assert_allclose(Y, g.y_desired, atol=1e-3)


def test_resample_takes_the_output_one_step_after_the_input(traj) -> None:
    g = IlcGrid.from_trajectory(traj, f_ilc=20.0, axes="ne")
    t = np.linspace(-1, traj.duration + 1, 5000)
    pos = np.stack([t, 2 * t, np.zeros_like(t)], axis=1)  # position = time, easy to read
    Y = resample(t, pos, g)
    np.testing.assert_allclose(Y[:, 0], g.t_y, atol=1e-12)
    np.testing.assert_allclose(Y[:, 1], 2 * g.t_y, atol=1e-12)
    np.testing.assert_allclose(Y[0, 0], g.dt)


def test_resample_averages_repeated_timestamps(traj) -> None:
    g = IlcGrid.from_trajectory(traj, f_ilc=20.0, axes="ne")
    t = np.repeat(np.linspace(0, traj.duration + 0.2, 2000), 2)
    pos = np.zeros((t.size, 3))
    pos[0::2, 0] = 1.0
    pos[1::2, 0] = 3.0
    Y = resample(t, pos, g)
    np.testing.assert_allclose(Y[:, 0], 2.0)


def test_resample_coverage_errors(traj) -> None:
    g = IlcGrid.from_trajectory(traj, f_ilc=20.0, axes="ne")
    rng = np.random.default_rng(4)
    t, pos = _mocap(traj, 100.0, traj.duration + 0.5, rng)
    short = t < g.t_u[-1]  # stopped with the last setpoint: y(N) is missing
    with pytest.raises(CoverageError, match="span"):
        resample(t[short], pos[short], g)
    late = t > 0.2
    with pytest.raises(CoverageError, match="span"):
        resample(t[late], pos[late], g)
    gap = (t < 4.0) | (t > 4.3)
    with pytest.raises(CoverageError, match=r"gap of 0\.3"):
        resample(t[gap], pos[gap], g, max_gap=0.1)
    # the same gap is fine with a larger allowance
    assert resample(t[gap], pos[gap], g, max_gap=0.5).shape == (g.n_samples, 2)
    with pytest.raises(ValueError, match="pos_samples"):
        resample(t, pos[:, :2], g)
    bad = pos.copy()
    bad[10, 0] = np.nan
    with pytest.raises(ValueError, match="pos_samples: non-finite"):
        resample(t, bad, g)
    with pytest.raises(ValueError, match="max_gap"):
        resample(t, pos, g, max_gap=0.0)
