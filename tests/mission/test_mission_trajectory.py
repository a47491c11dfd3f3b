"""Trajectories: eq. 3.1, continuity of the joining splines, other shapes, CSV waypoints."""

import numpy as np
import pytest

from mission.trajectory import (
    Trajectory,
    circle,
    figure_eight,
    from_csv,
    from_waypoints,
    lissajous,
    quintic_coefficients,
)


def _fd_check(traj: Trajectory, t_join: float, h: float = 1e-4) -> None:
    """Position, velocity and acceleration agree from both sides of t_join, and the stored
    derivatives match finite differences of the position on each side."""
    left = traj.at(np.array([t_join - h, t_join - 2 * h, t_join - 3 * h]))
    right = traj.at(np.array([t_join + h, t_join + 2 * h, t_join + 3 * h]))
    exact = traj.at(t_join)
    for side in (left, right):
        p, v, a = side
        np.testing.assert_allclose(p[0], exact[0], atol=3 * h)
        np.testing.assert_allclose(v[0], exact[1], atol=1e-3)
        np.testing.assert_allclose(a[0], exact[2], atol=1e-2)
    # one-sided finite differences (second order) of position and velocity at the join
    pl, vl, _ = left
    pr, vr, _ = right
    p0, v0, a0 = exact
    v_fd_left = (3 * p0 - 4 * pl[0] + pl[1]) / (2 * h)
    v_fd_right = (-3 * p0 + 4 * pr[0] - pr[1]) / (2 * h)
    a_fd_left = (3 * v0 - 4 * vl[0] + vl[1]) / (2 * h)
    a_fd_right = (-3 * v0 + 4 * vr[0] - vr[1]) / (2 * h)
    np.testing.assert_allclose(v_fd_left, v0, atol=1e-5)
    np.testing.assert_allclose(v_fd_right, v0, atol=1e-5)
    np.testing.assert_allclose(a_fd_left, a0, atol=1e-4)
    np.testing.assert_allclose(a_fd_right, a0, atol=1e-4)
    # the second derivative of position itself, both sides (second-order one-sided stencil)
    H = 1e-3
    pl = traj.at(t_join - H * np.arange(1, 4))[0]
    pr = traj.at(t_join + H * np.arange(1, 4))[0]
    a_fd2_left = (2 * p0 - 5 * pl[0] + 4 * pl[1] - pl[2]) / H**2
    a_fd2_right = (2 * p0 - 5 * pr[0] + 4 * pr[1] - pr[2]) / H**2
    np.testing.assert_allclose(a_fd2_left, a0, atol=1e-3)
    np.testing.assert_allclose(a_fd2_right, a0, atol=1e-3)


def test_eq_3_1_values_on_the_eight() -> None:
    s, w, h, ts = 1.3, 0.8, 1.7, 2.5
    traj = figure_eight(scale=s, omega=w, altitude=h, spline_time=ts, hover_ne=(0.4, -0.2))
    rng = np.random.default_rng(0)
    t = rng.uniform(traj.window[0], traj.window[1], 50)
    pos, vel, acc = traj.at(t)
    tau = t - ts
    np.testing.assert_allclose(pos[:, 0], 0.4 + s / 2 * np.sin(2 * w * tau), atol=1e-12)
    np.testing.assert_allclose(pos[:, 1], -0.2 + s * np.cos(w * tau), atol=1e-12)
    np.testing.assert_allclose(pos[:, 2], -h, atol=1e-12)
    np.testing.assert_allclose(vel[:, 0], s * w * np.cos(2 * w * tau), atol=1e-12)
    np.testing.assert_allclose(vel[:, 1], -s * w * np.sin(w * tau), atol=1e-12)
    np.testing.assert_allclose(acc[:, 0], -2 * s * w**2 * np.sin(2 * w * tau), atol=1e-12)
    np.testing.assert_allclose(acc[:, 1], -s * w**2 * np.cos(w * tau), atol=1e-12)
    assert traj.window == pytest.approx((ts, ts + 2 * np.pi / w))
    assert traj.duration == pytest.approx(2 * ts + 2 * np.pi / w)


def test_eight_starts_at_0_s_not_at_centre_and_rests_at_hover() -> None:
    traj = figure_eight(scale=1.0, omega=1.0, altitude=1.5, spline_time=3.0)
    p, v, a = traj.at(traj.window[0])
    np.testing.assert_allclose(p, [0.0, 1.0, -1.5], atol=1e-12)
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(a, [0.0, -1.0, 0.0], atol=1e-12)
    for t_end in (0.0, traj.duration):
        p, v, a = traj.at(t_end)
        np.testing.assert_allclose(p, [0.0, 0.0, -1.5], atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.start, traj.hover)
    # outside the trajectory it rests at its ends
    p, v, a = traj.at(np.array([-1.0, traj.duration + 1.0]))
    np.testing.assert_allclose(p, [traj.hover, traj.hover], atol=1e-12)
    np.testing.assert_allclose(v, 0.0)
    np.testing.assert_allclose(a, 0.0)


@pytest.mark.parametrize(
    "traj",
    [
        figure_eight(scale=1.0, omega=1.0, spline_time=3.0),
        figure_eight(scale=2.0, omega=0.5, spline_time=1.5, hover_ne=(1.0, 0.5), loops=2),
        circle(radius=0.8, omega=1.2, spline_time=2.0),
        lissajous(amplitude=(0.5, 0.7, 0.2), frequency=(3, 2, 1), omega=0.4),
    ],
    ids=["eight", "eight-2loops", "circle", "lissajous-3d"],
)
def test_joins_are_continuous_to_second_derivative(traj: Trajectory) -> None:
    for t_join in traj.window:
        _fd_check(traj, t_join)
    # velocity and acceleration are the derivatives of position everywhere (central differences)
    t = np.linspace(0.01, traj.duration - 0.01, 400)
    h = 1e-5
    pp, _, _ = traj.at(t + h)
    pm, _, _ = traj.at(t - h)
    _, v0, a0 = traj.at(t)
    np.testing.assert_allclose((pp - pm) / (2 * h), v0, atol=1e-6)
    vp = traj.at(t + h)[1]
    vm = traj.at(t - h)[1]
    np.testing.assert_allclose((vp - vm) / (2 * h), a0, atol=1e-5)


def test_quintic_matches_its_boundary_values_exactly() -> None:
    rng = np.random.default_rng(1)
    b = rng.normal(size=(6, 3))
    T = 1.7
    c = quintic_coefficients(*b, T)
    k = np.arange(6)
    for tau, (p, v, a) in ((0.0, b[:3]), (T, b[3:])):
        pw = tau ** k.astype(float)
        np.testing.assert_allclose(pw @ c, p, atol=1e-12)
        np.testing.assert_allclose((k[1:] * pw[:-1]) @ c[1:], v, atol=1e-12)
        np.testing.assert_allclose((k[2:] * (k[2:] - 1) * pw[:-2]) @ c[2:], a, atol=1e-12)


def test_max_speed_matches_reference_for_s1_omega1() -> None:
    traj = figure_eight(scale=1.0, omega=1.0, altitude=1.5, spline_time=3.0, dt=0.001)
    vmax = traj.max_speed()
    # eq. 3.1 peaks at sqrt(2) s omega; the reference quotes "about 1.48 m/s" (flown)
    assert vmax == pytest.approx(np.sqrt(2.0), abs=1e-5)
    assert vmax == pytest.approx(1.48, rel=0.05)
    # the splines do not exceed the eight
    splines = (traj.t < traj.window[0]) | (traj.t > traj.window[1])
    assert np.linalg.norm(traj.vel[splines], axis=1).max() <= vmax


def test_samples_at_any_rate_agree_with_at() -> None:
    traj = figure_eight()
    for rate in (20.0, 50.0, 333.0):
        s = traj.sample(rate)
        assert np.allclose(np.diff(s.t)[:-1], 1.0 / rate)
        assert s.t[-1] == pytest.approx(traj.duration)
        p, v, a = traj.at(s.t)
        np.testing.assert_allclose(s.pos, p)
        np.testing.assert_allclose(s.vel, v)
        np.testing.assert_allclose(s.acc, a)
    assert traj.pos.shape == (traj.t.size, 3)
    assert traj.at(1.0)[0].shape == (3,)


def test_circle_and_lissajous_shapes() -> None:
    c = circle(radius=0.8, omega=1.0, altitude=2.0)
    inside = (c.t >= c.window[0]) & (c.t <= c.window[1])
    r = np.linalg.norm(c.pos[inside, :2] - c.hover[:2], axis=1)
    np.testing.assert_allclose(r, 0.8, atol=1e-12)
    np.testing.assert_allclose(c.pos[:, 2], -2.0, atol=1e-12)
    lj = lissajous(amplitude=(0.5, 0.7, 0.2), frequency=(3, 2, 1), phase=(0, 0.3, 0), omega=0.4)
    t = np.linspace(*lj.window, 37)
    tau = t - lj.window[0]
    p = lj.at(t)[0]
    np.testing.assert_allclose(p[:, 0], 0.5 * np.sin(3 * 0.4 * tau), atol=1e-12)
    np.testing.assert_allclose(p[:, 1], 0.7 * np.sin(2 * 0.4 * tau + 0.3), atol=1e-12)
    np.testing.assert_allclose(p[:, 2], -1.5 + 0.2 * np.sin(0.4 * tau), atol=1e-12)


def test_csv_waypoints_smooth_and_through_points() -> None:
    text = (
        "# a square-ish path\nt,n,e,d\n0,0,0,-1.5\n2,1,0,-1.5\n4,1,1,-1.8\n6,0,1,-1.5\n8,0,0,-1.5\n"
    )
    traj = from_csv(text)
    pts = np.array([[0, 0, -1.5], [1, 0, -1.5], [1, 1, -1.8], [0, 1, -1.5], [0, 0, -1.5]])
    np.testing.assert_allclose(traj.at(np.array([0, 2, 4, 6, 8.0]))[0], pts, atol=1e-12)
    for t_end in (0.0, 8.0):
        _, v, a = traj.at(t_end)
        np.testing.assert_allclose(v, 0.0, atol=1e-9)
        np.testing.assert_allclose(a, 0.0, atol=1e-9)
    _fd_check(traj, 4.0)
    assert traj.window == (0.0, 8.0)
    # header in another order, or no header at all, gives the same path
    same = from_csv(
        "d,t,e,n\n" + "\n".join(f"{p[2]},{2 * i},{p[1]},{p[0]}" for i, p in enumerate(pts))
    )
    np.testing.assert_allclose(same.pos, traj.pos, atol=1e-12)
    bare = from_csv("\n".join(f"{2 * i},{p[0]},{p[1]},{p[2]}" for i, p in enumerate(pts)))
    np.testing.assert_allclose(bare.pos, traj.pos, atol=1e-12)


def test_csv_and_waypoint_errors() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        from_csv("0,0,0,-1\n1,1,0,-1\n1,2,0,-1\n")
    with pytest.raises(ValueError, match="lacks column"):
        from_csv("t,n,e\n0,0,0\n1,1,1\n")
    with pytest.raises(ValueError, match="not all numbers"):
        from_csv("t,n,e,d\n0,0,0,x\n1,1,1,1\n")
    with pytest.raises(ValueError, match="no rows"):
        from_csv("# nothing\n")
    with pytest.raises(ValueError, match="pos"):
        from_waypoints([0, 1], np.zeros((2, 2)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scale": 0.0}, "scale"),
        ({"omega": -1.0}, "omega"),
        ({"altitude": float("nan")}, "altitude"),
        ({"spline_time": 0.0}, "spline_time"),
        ({"loops": 1.5}, "loops"),
        ({"hover_ne": (0.0,)}, "hover_ne"),
    ],
)
def test_bad_arguments_are_named(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        figure_eight(**kwargs)
