"""Feed-forward of the streamed U_j (velocity and acceleration are its exact derivatives), yaw
following, the model of each feed-forward mode and the vehicle's limits as input bounds."""

import numpy as np
import pytest
from scipy.interpolate import BSpline

from mission.config import ConfigError, load_config
from mission.grid import IlcGrid
from mission.learning import build_learner, build_model
from mission.limits import LimitsError, VehicleLimits, check_desired, vehicle_limits
from mission.model_file import ModelFileError, default_model, model_to_toml
from mission.setpoints import follow_yaw, smooth_steps, stream_series
from mission.trajectory import circle, figure_eight, follow_heading, max_yaw_rate

RNG = np.random.default_rng(13)


@pytest.fixture(scope="module")
def grid():
    return IlcGrid.from_trajectory(figure_eight(omega=1.5), f_ilc=20.0, axes="ne")


def noisy_input(grid):
    """A learned-looking U: the desired path plus a few mm of sample-to-sample roughness."""
    return grid.y_desired + 0.003 * RNG.standard_normal(grid.y_desired.shape)


def test_bspline_stream_is_the_b_spline_of_u_and_the_means_of_its_derivatives(grid) -> None:
    U = noisy_input(grid)
    rate = 50.0
    s = stream_series(grid, U, rate, "velocity+acceleration", "bspline")
    # an independent evaluation: scipy's BSpline with U (ends repeated) as control points
    full = grid.full_setpoints(U)
    ctrl = np.vstack([full[:1], full, full[-1:], full[-1:]])
    dt = grid.dt
    knots = (np.arange(ctrl.shape[0] + 4) - 3) * dt  # uniform, P[k] centred on k dt
    ref = BSpline(knots, ctrl, 3, extrapolate=False)
    t_end = grid.t_u[-1]
    np.testing.assert_allclose(s.pos, ref(np.minimum(s.t, t_end)), atol=1e-12)
    # each derivative sent is the mean of the exact one over the setpoint's period (within
    # the curve), so held for that period it integrates exactly to the change of the curve
    lo, hi = (np.clip(s.t + d, 0.0, t_end) for d in (-0.5 / rate, 0.5 / rate))
    np.testing.assert_allclose(s.vel, (ref(hi) - ref(lo)) * rate, atol=1e-9)
    np.testing.assert_allclose(s.acc, (ref.derivative(1)(hi) - ref.derivative(1)(lo)) * rate,
                               atol=1e-7)  # fmt: skip
    np.testing.assert_allclose(s.vel.sum(axis=0) / rate, s.pos[-1] - s.pos[0], atol=1e-9)


def test_held_feedforward_of_one_sample_moves_the_vehicle_like_its_neighbour(grid) -> None:
    """The vehicle's response to raising one sample u(k) is the same for k and k + 1 (the
    stream's 2.5 setpoints per ILC sample fall differently between them) and dies out. With
    the derivatives sampled at the setpoints instead of averaged over them, the acceleration
    of such a change integrated to a velocity error: PX4's loop drifted for seconds, by
    -1.1 and +1.1 times the change for k and k + 1, which no lifted model describes."""
    from gcs.study.study import _build
    from tools.sim_trial import SimRig

    cfg = load_config(None, {"trajectory.feedforward": "velocity+acceleration",
                             "sim.mocap_noise_m": 0.0, "sim.mocap_noise_deg": 0.0})  # fmt: skip
    _, g, model, learner = _build(cfg, None, None)
    U0 = learner.initial_input()
    k = g.n_samples // 2
    amp = 1e-3

    def fly(U):
        return SimRig(cfg, g, seed=0).fly(U).Y[:, 0]

    y0 = fly(U0)
    resp = []
    for kk in (k, k + 1):
        U = U0.copy()
        U[kk, 0] += amp
        resp.append((fly(U) - y0)[kk - 2 : kk + 40] / amp)  # y(kk - 1) .. y(kk + 40)
    a, b = resp
    np.testing.assert_allclose(a, b, atol=0.06)
    assert np.abs(a[15:]).max() < 0.05  # no drift: below 5 % from 0.7 s on
    pulse = np.zeros((g.n_samples, 1))
    pulse[k] = 1.0
    pred = model.blocks[0].predict(pulse)[k - 2 : k + 40, 0]
    assert np.abs(a - pred).max() < 0.12  # and the model of the mode describes it


@pytest.mark.parametrize("interp", ["bspline", "cubic", "pchip"])
def test_velocity_and_acceleration_are_the_derivatives_of_the_sent_position(grid, interp) -> None:
    U = noisy_input(grid)
    s = stream_series(grid, U, 1000.0, "velocity+acceleration", interp)
    h = 1e-3
    inside = (s.t > 0.01) & (s.t < grid.t_u[-1] - 0.01)
    i = np.flatnonzero(inside[1:-1]) + 1
    # central differences of what is sent equal the feed-forward sent with it (to O(h^2);
    # the acceleration of these piecewise cubics kinks or jumps at the ILC samples, so there
    # only within one step of it)
    ev = np.abs((s.pos[i + 1] - s.pos[i - 1]) / (2 * h) - s.vel[i]).max(axis=1)
    ea = np.abs((s.vel[i + 1] - s.vel[i - 1]) / (2 * h) - s.acc[i]).max(axis=1)
    assert np.quantile(ev, 0.9) < 2e-4 and ev.max() < 1e-2, interp
    assert np.quantile(ea, 0.9) < 1e-6, interp
    # the velocity series integrates to the positions
    np.testing.assert_allclose(
        np.cumsum(0.5 * (s.vel[1:] + s.vel[:-1]) * h, axis=0)[-1], s.pos[-1] - s.pos[0], atol=1e-4
    )


def test_bspline_feedforward_is_the_smoothest(grid) -> None:
    """On a rough U the cubic interpolants' accelerations are twice the B-spline's or more:
    acceleration feed-forward would fly the roughness."""
    U = noisy_input(grid)
    peak = {
        m: np.abs(stream_series(grid, U, 200.0, "velocity+acceleration", m).acc).max()
        for m in ("bspline", "cubic", "pchip")
    }
    assert 2 * peak["bspline"] < min(peak["cubic"], peak["pchip"]), peak


def test_bspline_feedforward_never_exceeds_the_bounds_on_u(grid) -> None:
    """The QP bounds the first and second differences of U; with the B-spline the velocity
    and acceleration sent are convex combinations of them, so the bounds hold for the
    stream itself."""
    U = noisy_input(grid)
    s = stream_series(grid, U, 50.0, "velocity+acceleration", "bspline")
    d1 = np.abs(np.diff(U, axis=0)).max(axis=0) / grid.dt
    d2 = np.abs(np.diff(U, n=2, axis=0)).max(axis=0) / grid.dt**2
    assert np.all(np.abs(s.vel[:, :2]).max(axis=0) <= d1 + 1e-9)
    assert np.all(np.abs(s.acc[:, :2]).max(axis=0) <= d2 + 1e-9)
    # and it never leaves the hull of U (no overshoot past the geofence)
    assert np.all(s.pos[:, :2] >= U.min(axis=0) - 1e-12)
    assert np.all(s.pos[:, :2] <= U.max(axis=0) + 1e-12)


def test_modes_send_what_they_say(grid) -> None:
    U = grid.y_desired
    none = stream_series(grid, U, 50.0, "none", "bspline")
    assert none.vel is None and none.acc is None
    vel = stream_series(grid, U, 50.0, "velocity", "bspline")
    assert vel.vel is not None and vel.acc is None
    with pytest.raises(ValueError, match="acceleration feed-forward needs"):
        stream_series(grid, U, 50.0, "velocity+acceleration", "linear")
    with pytest.raises(ConfigError, match=r"trajectory\.interpolation"):
        load_config(
            None, {"trajectory.feedforward": "velocity+acceleration",
                   "trajectory.interpolation": "linear"}
        )  # fmt: skip


def test_smooth_steps_carry_exact_derivatives() -> None:
    s = smooth_steps((0.0, 0.0, -1.5), 1, [0.5, 0.0], ramp=1.0, hold=2.0, rate_hz=500.0,
                     feedforward="velocity+acceleration")  # fmt: skip
    h = 1 / 500.0
    i = np.arange(1, len(s) - 1)
    np.testing.assert_allclose((s.pos[i + 1, 1] - s.pos[i - 1, 1]) / (2 * h), s.vel[i, 1],
                               atol=2e-4)  # fmt: skip
    ea = np.abs((s.vel[i + 1, 1] - s.vel[i - 1, 1]) / (2 * h) - s.acc[i, 1])
    assert np.quantile(ea, 0.99) < 3e-3  # (within a step of a ramp's ends: its sampling)
    assert abs(np.abs(s.vel[:, 1]).max() - 1.875 * 0.5) < 0.01  # quintic peak speed
    np.testing.assert_allclose(s.pos[-1], (0.0, 0.0, -1.5))
    assert np.all(s.vel[:, [0, 2]] == 0.0)


# ------------------------------------------------------------------------ yaw following


def test_heading_follows_a_circle_exactly_when_the_rate_allows() -> None:
    traj = circle(radius=1.0, omega=1.0, spline_time=3.0)
    t = np.arange(0.0, traj.duration, 0.02)
    psi = follow_heading(traj, t, max_rate=np.radians(90.0))
    _, vel, _ = traj.at(t)
    tangent = np.arctan2(vel[:, 1], vel[:, 0])
    gap = (psi - tangent + np.pi) % (2 * np.pi) - np.pi
    on_circle = (t >= traj.window[0] + 1.0) & (t <= traj.window[1])  # turning at omega
    assert np.abs(gap[on_circle]).max() < 1e-9
    rate = np.abs(np.diff(psi)) / 0.02
    assert rate.max() <= np.radians(90.0) + 1e-9


def test_heading_rate_is_bounded_and_catches_up_with_the_tangent() -> None:
    traj = figure_eight(omega=1.0)
    dt = 0.02
    t = np.arange(0.0, traj.duration, dt)
    _, vel, _ = traj.at(t)
    tangent = np.arctan2(vel[:, 1], vel[:, 0])
    moving = np.hypot(vel[:, 0], vel[:, 1]) >= 0.05
    bound = np.radians(90.0)
    assert max_yaw_rate(traj) > bound  # the eight's tips turn at about 160 deg/s
    psi = follow_heading(traj, t, max_rate=bound)
    step = np.abs(np.diff(psi))
    assert np.all(step <= bound * dt + 1e-12)
    # off the tangent only while turning at the bound towards it
    gap = np.abs((psi - tangent + np.pi) % (2 * np.pi) - np.pi)
    off = np.flatnonzero((gap[1:] > 1e-9) & moving[1:])
    assert off.size > 0
    np.testing.assert_allclose(step[off], bound * dt, rtol=1e-9)
    assert np.mean(gap[moving] < 1e-9) > 0.25  # on it about a third of the time at 90 deg/s
    # with a bound above the tangent's fastest turn it is on the tangent wherever it moves
    fast = follow_heading(traj, t, max_rate=1.01 * max_yaw_rate(traj))
    gap_fast = np.abs((fast - tangent + np.pi) % (2 * np.pi) - np.pi)
    assert gap_fast[moving].max() < 1e-6


def test_follow_yaw_matches_the_stream(grid) -> None:
    traj = figure_eight(omega=1.5)
    yaw = follow_yaw(traj, grid, 50.0, 90.0)
    s = stream_series(grid, grid.y_desired, 50.0)
    assert yaw.shape == s.t.shape
    cfg = load_config(None, {"trajectory.yaw": "follow"})
    assert cfg.trajectory.yaw == "follow" and cfg.trajectory.max_yaw_rate == 90.0
    with pytest.raises(ConfigError, match=r"trajectory\.yaw"):
        load_config(None, {"trajectory.yaw": "tangent"})


# ------------------------------------------------------------------------ model per mode


def test_the_model_is_the_model_of_the_mode_flown(grid) -> None:
    cfg_va = load_config(None, {"trajectory.feedforward": "velocity+acceleration",
                                "trajectory.interpolation": "bspline"})  # fmt: skip
    m_none = build_model(load_config(None, {"trajectory.feedforward": "none"}), grid)
    m_va = build_model(cfg_va, grid)
    # with feed-forward the vehicle barely lags: the model's response to the desired path
    # follows it far closer than the position-only model's
    start = np.asarray(grid.start)[list(grid.axes)]
    lag_none = np.abs(start + m_none.predict(grid.y_desired - start) - grid.y_desired).max()
    lag_va = np.abs(start + m_va.predict(grid.y_desired - start) - grid.y_desired).max()
    assert lag_va < 0.3 * lag_none
    # a model file of another mode is refused, naming the key and the remedy
    text = model_to_toml(default_model("none"))
    with pytest.raises(ModelFileError, match=r"meta\.feedforward.*gcs identify"):
        build_model(cfg_va, grid, model_text=text)
    build_model(cfg_va, grid, model_text=model_to_toml(default_model("velocity+acceleration")))


# ------------------------------------------------------------------------ limits


PX4_DEFAULTS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
                "MPC_ACC_HOR_MAX": 5.0, "MPC_TILTMAX_AIR": 45.0}  # fmt: skip


def test_bounds_follow_from_px4_limits() -> None:
    lcfg = load_config().learner
    lim = vehicle_limits(lcfg, PX4_DEFAULTS, "the autopilot")
    du, d2 = lim.bounds((0, 1, 2), margin=0.5)
    np.testing.assert_allclose(du, [6.0, 6.0, 0.75])  # MPC_XY_VEL_MAX, min(UP, DN)
    g_tan = 9.80665 * np.tan(np.radians(45.0))
    np.testing.assert_allclose(d2[:2], 0.5 * g_tan)  # the tilt limit, not MPC_ACC_HOR_MAX
    assert np.isinf(d2[2])
    assert "MPC_TILTMAX_AIR 45 deg" in lim.describe()
    # set in [learner]: wins over the vehicle, and MPC_ACC_HOR_MAX then bounds the input
    lcfg2 = load_config(None, {"learner.acc_max_xy": 3.0, "learner.vel_max_xy": 2.0}).learner
    lim2 = vehicle_limits(lcfg2, PX4_DEFAULTS, "the autopilot")
    du2, d22 = lim2.bounds((0, 1), margin=1.0)
    np.testing.assert_allclose(du2, 2.0)
    np.testing.assert_allclose(d22, 3.0)
    with pytest.raises(LimitsError, match=r"learner\.tilt_max.*MPC_TILTMAX_AIR"):
        vehicle_limits(lcfg, {k: v for k, v in PX4_DEFAULTS.items() if k != "MPC_TILTMAX_AIR"},
                       "the autopilot")  # fmt: skip
    with pytest.raises(LimitsError, match="tilt_max"):
        VehicleLimits(12.0, 3.0, 1.5, 5.0, 95.0)


def test_the_learner_never_asks_beyond_the_limits(grid) -> None:
    cfg = load_config(None, {"learner.limits_margin": 0.9,
                             "trajectory.feedforward": "velocity+acceleration"})  # fmt: skip
    lim = vehicle_limits(cfg.learner, {**PX4_DEFAULTS, "MPC_TILTMAX_AIR": 30.0}, "test")
    model = build_model(cfg, grid)
    ilc = build_learner(cfg, model, grid, limits=lim)
    # a measured path lagging and noisy: the update wants large corrections
    U = ilc.initial_input()
    Y = grid.y_desired + 0.3 * np.roll(np.diff(grid.y_desired, axis=0, prepend=grid.y_desired[:1]),
                                       3, axis=0) / grid.dt * 0.1  # fmt: skip
    U1 = ilc.update(U, Y + 0.002 * RNG.standard_normal(Y.shape))
    a = np.abs(np.diff(U1, n=2, axis=0)).max() / grid.dt**2
    assert a <= 0.9 * 9.80665 * np.tan(np.radians(30.0)) + 1e-6
    # position-only the vehicle lags U_j: its limits do not bound U_j's derivatives
    none = load_config(None, {"learner.limits_margin": 0.9, "trajectory.feedforward": "none"})
    U1n = build_learner(none, build_model(none, grid), grid, limits=lim).update(U, Y)
    assert np.abs(np.diff(U1n, n=2, axis=0)).max() / grid.dt**2 > a
    # a desired path beyond them is refused before anything flies
    fast = IlcGrid.from_trajectory(figure_eight(omega=2.5), 20.0, "ne")
    with pytest.raises(LimitsError, match="desired path needs"):
        check_desired(fast.y_desired, fast.dt, *lim.bounds((0, 1), 0.9), (0, 1))
