"""Reference trajectories in NED: the figure-eight of eq. 3.1, a circle, a Lissajous curve and
timed CSV waypoints, all through one `Trajectory` type (`mission.trajectory_base`, re-exported
here). A wrong argument raises `TrajectoryError` (a ValueError) naming it in `arg`.

Every analytic shape is a periodic "main shape" joined to the hover point by two quintic splines
(section 3.2 of the reference): hover (at rest) -> start of the shape, and end of the shape ->
hover (at rest). The splines match position, velocity and acceleration at both ends, so the
whole path is continuous to the second derivative.

Conventions: time in s from the start of the trajectory (t = 0 at the hover point), positions in
m, NED (north, east, down; down = -altitude), arrays time-major `(M, 3)`.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline

from mission.trajectory_base import (
    DEFAULT_DT,
    MAX_DURATION_S,
    Curve,
    Trajectory,
    TrajectoryError,
    check_positive,
)

__all__ = [
    "DEFAULT_DT",
    "MAX_DURATION_S",
    "Curve",
    "Trajectory",
    "TrajectoryError",
    "circle",
    "figure_eight",
    "follow_heading",
    "from_csv",
    "from_waypoints",
    "lissajous",
    "max_yaw_rate",
    "quintic_coefficients",
]

# --------------------------------------------------------------------------------------------
# quintic splines


def quintic_coefficients(
    p0: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    p1: np.ndarray,
    v1: np.ndarray,
    a1: np.ndarray,
    T: float,
) -> np.ndarray:
    """Coefficients c (6, n) of p(tau) = sum_k c[k] tau^k on [0, T] matching position, velocity
    and acceleration (each (n,)) at tau = 0 and tau = T."""
    check_positive("T", T)
    M = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, T, T**2, T**3, T**4, T**5],
            [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
            [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
        ],
        dtype=float,
    )
    rhs = np.vstack([p0, v0, a0, p1, v1, a1]).astype(float)
    return np.linalg.solve(M, rhs)


def _eval_poly(c: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluate a quintic (coefficients (6, n)) and its first two derivatives at tau (K,)."""
    powers = tau[:, None] ** np.arange(6)[None, :]  # (K, 6)
    k = np.arange(6)
    d1 = np.zeros_like(powers)
    d1[:, 1:] = powers[:, :-1] * k[1:]
    d2 = np.zeros_like(powers)
    d2[:, 2:] = powers[:, :-2] * (k[2:] * (k[2:] - 1))
    return powers @ c, d1 @ c, d2 @ c


# --------------------------------------------------------------------------------------------
# analytic shapes


def _joined(
    shape: Curve,
    shape_duration: float,
    hover: np.ndarray,
    spline_time: float,
) -> Curve:
    """Hover -> quintic -> shape(tau in [0, shape_duration]) -> quintic -> hover, as one curve."""
    zero = np.zeros(3)
    s0 = [x[0] for x in shape(np.array([0.0]))]
    s1 = [x[0] for x in shape(np.array([shape_duration]))]
    c_in = quintic_coefficients(hover, zero, zero, s0[0], s0[1], s0[2], spline_time)
    c_out = quintic_coefficients(s1[0], s1[1], s1[2], hover, zero, zero, spline_time)
    t_a = spline_time
    t_b = spline_time + shape_duration

    def curve(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        pos = np.empty((t.size, 3))
        vel = np.empty((t.size, 3))
        acc = np.empty((t.size, 3))
        parts = (
            (t < t_a, lambda x: _eval_poly(c_in, x)),
            ((t >= t_a) & (t <= t_b), lambda x: shape(x - t_a)),
            (t > t_b, lambda x: _eval_poly(c_out, x - t_b)),
        )
        for mask, fn in parts:
            if np.any(mask):
                pos[mask], vel[mask], acc[mask] = fn(t[mask])
        return pos, vel, acc

    return curve


def _harmonic(
    amplitude: Sequence[float],
    frequency: Sequence[float],
    phase: Sequence[float],
    omega: float,
    offset: np.ndarray,
) -> Curve:
    """Per axis i: offset_i + amplitude_i sin(frequency_i omega tau + phase_i), with derivatives."""
    a = np.asarray(amplitude, dtype=float)
    f = np.asarray(frequency, dtype=float) * omega
    ph = np.asarray(phase, dtype=float)

    def shape(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = tau[:, None] * f[None, :] + ph[None, :]
        s, c = np.sin(arg), np.cos(arg)
        return offset + a * s, a * f * c, -a * f**2 * s

    return shape


def _periodic(
    amplitude: Sequence[float],
    frequency: Sequence[int],
    phase: Sequence[float],
    omega: float,
    altitude: float,
    spline_time: float,
    hover_ne: Sequence[float],
    loops: int,
    dt: float,
    name: str,
) -> Trajectory:
    check_positive("omega", omega)
    check_positive("altitude", altitude)
    check_positive("spline_time", spline_time)
    if int(loops) != loops or loops < 1:
        raise TrajectoryError("loops", f"must be an integer >= 1, got {loops!r}")
    hover_ne = np.asarray(hover_ne, dtype=float)
    if hover_ne.shape != (2,) or not np.all(np.isfinite(hover_ne)):
        raise TrajectoryError(
            "hover_ne", f"must be two finite numbers (north, east) [m], got {hover_ne}"
        )
    hover = np.array([hover_ne[0], hover_ne[1], -altitude])
    shape = _harmonic(amplitude, frequency, phase, omega, hover)
    period = 2.0 * np.pi / omega
    shape_duration = loops * period
    curve = _joined(shape, shape_duration, hover, spline_time)
    duration = 2 * spline_time + shape_duration
    return Trajectory.from_curve(
        curve, duration, (spline_time, spline_time + shape_duration), hover, dt=dt, name=name
    )


def figure_eight(
    scale: float = 1.0,
    omega: float = 1.0,
    altitude: float = 1.5,
    spline_time: float = 3.0,
    hover_ne: Sequence[float] = (0.0, 0.0),
    loops: int = 1,
    dt: float = DEFAULT_DT,
) -> Trajectory:
    """The figure-eight of eq. 3.1, centred on the hover point:

        north = n_h + s/2 sin(2 omega (t - t_i)),  east = e_h + s cos(omega (t - t_i)),
        down = -altitude,

    with t_i = `spline_time`, flown for `loops` periods of 2 pi / omega s. It starts at
    (n_h, e_h + s), not at the centre, with velocity (s omega, 0) and acceleration
    (0, -s omega^2); quintic splines of `spline_time` s join it to the hover point at rest.

    Speed along the eight: s omega sqrt(cos^2(2 tau) + sin^2(tau)), at most sqrt(2) s omega
    (1.41 m/s for s = 1 m, omega = 1 rad/s; the reference quotes "about 1.48 m/s", which is the
    flown rather than the commanded value). The splines stay below that as long as
    `spline_time` >= about 2/omega s.

    Args:
        scale: s [m]. omega: omega_traj [rad/s]. altitude: h_s [m] above the origin (> 0).
        spline_time: duration of each joining spline [s]. hover_ne: hover point (north, east) [m].
        loops: number of periods of the eight. dt: period of the stored samples [s].
    """
    check_positive("scale", scale)
    return _periodic(
        amplitude=(scale / 2.0, scale, 0.0),
        frequency=(2, 1, 0),
        phase=(0.0, np.pi / 2.0, 0.0),
        omega=omega,
        altitude=altitude,
        spline_time=spline_time,
        hover_ne=hover_ne,
        loops=loops,
        dt=dt,
        name=f"figure_eight(s={scale:g}, omega={omega:g})",
    )


def circle(
    radius: float = 1.0,
    omega: float = 1.0,
    altitude: float = 1.5,
    spline_time: float = 3.0,
    hover_ne: Sequence[float] = (0.0, 0.0),
    loops: int = 1,
    dt: float = DEFAULT_DT,
) -> Trajectory:
    """A horizontal circle of `radius` [m] around the hover point, flown at omega [rad/s]:
    north = n_h + r sin(omega tau), east = e_h + r cos(omega tau) (starts at (n_h, e_h + r)
    like the eight), joined to the hover point by quintic splines. Arguments as `figure_eight`."""
    check_positive("radius", radius)
    return _periodic(
        amplitude=(radius, radius, 0.0),
        frequency=(1, 1, 0),
        phase=(0.0, np.pi / 2.0, 0.0),
        omega=omega,
        altitude=altitude,
        spline_time=spline_time,
        hover_ne=hover_ne,
        loops=loops,
        dt=dt,
        name=f"circle(r={radius:g}, omega={omega:g})",
    )


def lissajous(
    amplitude: Sequence[float] = (1.0, 1.0, 0.0),
    frequency: Sequence[int] = (3, 2, 0),
    phase: Sequence[float] = (0.0, np.pi / 2.0, 0.0),
    omega: float = 0.5,
    altitude: float = 1.5,
    spline_time: float = 3.0,
    hover_ne: Sequence[float] = (0.0, 0.0),
    loops: int = 1,
    dt: float = DEFAULT_DT,
) -> Trajectory:
    """A Lissajous curve around the hover point, per NED axis i:
    p_i = hover_i + amplitude_i sin(frequency_i omega tau + phase_i) [m], one period
    2 pi / omega [s] per loop (integer frequencies make it closed), joined to the hover point by
    quintic splines. A non-zero down amplitude gives a 3D path (for "ned" learning). The
    figure-eight is amplitude (s/2, s, 0), frequency (2, 1, 0), phase (0, pi/2, 0)."""
    amplitude = np.asarray(amplitude, dtype=float)
    frequency = np.asarray(frequency)
    phase = np.asarray(phase, dtype=float)
    for name, arr in (("amplitude", amplitude), ("frequency", frequency), ("phase", phase)):
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise TrajectoryError(name, f"must be 3 finite numbers (north, east, down), got {arr}")
    if np.any(amplitude < 0):
        raise TrajectoryError("amplitude", f"must be >= 0 [m], got {amplitude}")
    if np.any(frequency < 0) or not np.all(frequency == np.round(frequency)):
        raise TrajectoryError("frequency", f"must be integers >= 0, got {frequency}")
    if not np.any(amplitude * frequency > 0):
        raise TrajectoryError(  # the frequencies are what usually needs changing
            "frequency", "the curve does not move", involves=("amplitude", "frequency")
        )
    if amplitude[2] >= altitude:
        raise TrajectoryError(
            "amplitude",
            f"the down amplitude {amplitude[2]} m must stay below altitude {altitude} m",
        )
    return _periodic(
        amplitude=amplitude,
        frequency=frequency.astype(float),
        phase=phase,
        omega=omega,
        altitude=altitude,
        spline_time=spline_time,
        hover_ne=hover_ne,
        loops=loops,
        dt=dt,
        name=f"lissajous(A={tuple(amplitude)}, f={tuple(frequency.tolist())}, omega={omega:g})",
    )


# --------------------------------------------------------------------------------------------
# yaw following


def follow_heading(
    traj: Trajectory, t: np.ndarray, max_rate: float, min_speed: float = 0.05
) -> np.ndarray:
    """Yaw following (the reference's "yaw following" toggle): the heading along the path
    tangent, psi = atan2(v_east, v_north) [rad, NED, 0 = north], at the uniform times `t` (M,)
    [s], unwrapped (continuous, may leave [-pi, pi]).

    The yaw rate is bounded by `max_rate` [rad/s]: each step turns towards the tangent by at
    most max_rate * dt, so the heading equals the tangent wherever the tangent turns no faster
    than the bound (after catching up with a faster turn). Where the horizontal speed is below
    `min_speed` [m/s] (at rest at the hover point) the tangent is undefined and the heading is
    held; before the path first moves it is the first tangent, so the vehicle turns to it
    before the trial starts, at rest.
    """
    tt = np.asarray(t, dtype=float).reshape(-1)
    if tt.size == 0 or not np.all(np.isfinite(tt)):
        raise TrajectoryError("t", "expected finite times")
    if tt.size > 1 and not np.allclose(np.diff(tt), tt[1] - tt[0], rtol=1e-6, atol=1e-9):
        raise TrajectoryError("t", "expected uniform times")
    check_positive("max_rate", max_rate)
    _, vel, _ = traj.at(tt)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    moving = speed >= min_speed
    if not np.any(moving):
        raise TrajectoryError("traj", f"the path never moves faster than min_speed {min_speed} m/s")
    tangent = np.arctan2(vel[:, 1], vel[:, 0])
    step = max_rate * (tt[1] - tt[0]) if tt.size > 1 else 0.0
    psi = np.empty(tt.size)
    prev = float(tangent[np.argmax(moving)])
    for k in range(tt.size):
        if moving[k]:
            turn = (tangent[k] - prev + np.pi) % (2 * np.pi) - np.pi
            prev += float(np.clip(turn, -step, step)) if k > 0 else turn
        psi[k] = prev
    return psi


def max_yaw_rate(traj: Trajectory, min_speed: float = 0.05) -> float:
    """Largest turn rate of the path tangent [rad/s] (|v x a| / |v|^2, horizontal), over the
    samples faster than `min_speed` [m/s]: the yaw rate yaw following needs to stay on it."""
    v, a = traj.vel, traj.acc
    sp2 = v[:, 0] ** 2 + v[:, 1] ** 2
    moving = sp2 >= min_speed**2
    if not np.any(moving):
        return 0.0
    rate = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0])[moving] / sp2[moving]
    return float(rate.max())


# --------------------------------------------------------------------------------------------
# waypoints


def from_waypoints(
    t: Sequence[float], pos: np.ndarray, dt: float = DEFAULT_DT, name: str = "waypoints"
) -> Trajectory:
    """Smooth path through timed waypoints: t (K,) [s] strictly increasing, pos (K, 3) NED [m].

    Interpolated with a quintic B-spline (scipy `make_interp_spline`, k = 5, C4) that starts and
    ends at rest (zero velocity and acceleration), so velocities and accelerations are smooth and
    exact derivatives of the position. Times are shifted to start at 0. The first waypoint is
    the hover point; the window is the whole path. Needs at least 2 waypoints.
    """
    tt = np.asarray(t, dtype=float).reshape(-1)
    p = np.asarray(pos, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != tt.size:
        raise TrajectoryError("pos", f"expected shape ({tt.size}, 3), got {p.shape}")
    if tt.size < 2:
        raise TrajectoryError("t", "need at least 2 waypoints")
    if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(p))):
        raise TrajectoryError("pos", "waypoints must be finite", involves=("t", "pos"))
    if np.any(np.diff(tt) <= 0):
        i = int(np.argmax(np.diff(tt) <= 0))
        raise TrajectoryError(
            "t", f"times must be strictly increasing (row {i + 1}: {tt[i + 1]} s)"
        )
    tt = tt - tt[0]
    if tt[-1] > MAX_DURATION_S:  # before anything is sampled
        raise TrajectoryError(
            "t", f"the waypoints span {tt[-1]:.4g} s, more than {MAX_DURATION_S:g} s"
        )
    zero = [(1, np.zeros(3)), (2, np.zeros(3))]
    spline = make_interp_spline(tt, p, k=5, bc_type=(zero, zero))
    d1, d2 = spline.derivative(1), spline.derivative(2)

    def curve(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return spline(x), d1(x), d2(x)

    duration = float(tt[-1])
    return Trajectory.from_curve(curve, duration, (0.0, duration), p[0], dt=dt, name=name)


def from_csv(text: str | os.PathLike, dt: float = DEFAULT_DT) -> Trajectory:
    """Trajectory from CSV text with columns t, n, e, d (time [s], NED position [m]).

    `text` is the CSV text (a str); a `pathlib.Path` (any os.PathLike) is read as a file.

    A header row naming the columns (any order, names `t,n,e,d` or `t,north,east,down`) is
    optional; without one the columns are t, n, e, d. Lines starting with '#' are comments.
    See `from_waypoints` for the interpolation.
    """
    if isinstance(text, os.PathLike):
        text = Path(text).read_text()
    if not isinstance(text, str):
        raise TrajectoryError("text", "expected the CSV text (str) or a pathlib.Path")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise TrajectoryError("text", "the CSV holds no rows")
    first = [c.strip().lower() for c in lines[0].split(",")]
    aliases = {"t": "t", "time": "t", "n": "n", "north": "n", "e": "e", "east": "e"}
    aliases |= {"d": "d", "down": "d"}
    order = [0, 1, 2, 3]
    if not _is_number(first[0]):
        names = [aliases.get(c) for c in first]
        missing = [c for c in "tned" if c not in names]
        if missing:
            raise TrajectoryError(  # the header is not echoed: the file may be anything
                "text", f"the CSV header ({len(first)} column(s)) lacks column(s) {missing}"
            )
        order = [names.index(c) for c in "tned"]
        lines = lines[1:]
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines)), delimiter=",", ndmin=2)
    except ValueError:
        raise TrajectoryError("text", "the CSV rows are not all numbers (t, n, e, d)") from None
    if data.shape[1] < 4:
        raise TrajectoryError("text", f"expected 4 columns t, n, e, d, got {data.shape[1]}")
    data = data[:, order]
    return from_waypoints(data[:, 0], data[:, 1:4], dt=dt, name="csv")


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
