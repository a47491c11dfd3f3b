"""The offboard setpoint stream of a trial and the checks every setpoint passes before it is sent.

`stream_series` turns the learner's series U_j (at f_ILC, on the learning axes) into NED position
setpoints at the stream rate, optionally with feed-forward (the reference's ILC-mode 2,
"input_uj_der1/der2"): `feedforward = "velocity"` sends the time derivative of the streamed
position, `"velocity+acceleration"` also its second derivative, each the mean of the exact one
over the setpoint's period (`_tick_means`), so that held by the vehicle they integrate exactly to
the positions sent. PX4's position controller
(mc_pos_control PositionControl) adds the velocity to its P-loop output and the acceleration to
its velocity-loop output, so the vehicle no longer lags the setpoint: the learner's model must be
the model of that mode (`mission.model_file`).

Interpolation between ILC samples ("auto": linear position-only, bspline with feed-forward).
Piecewise linear is exact at the ILC samples, local (u(k) only moves the setpoints within one
ILC period of t_k, so the causal structure the lifted model assumes is kept), never leaves the
convex hull of neighbouring samples (no overshoot past the geofence or past `u_abs`), and
bounds the step between setpoints by max |u(k+1) - u(k)| * f_ILC / stream_rate. Its velocity is
piecewise constant and it has no acceleration. `"bspline"` is the uniform cubic B-spline with
U's samples as control points: linear in U, local (four samples per segment), twice
continuously differentiable, inside the convex hull of U, and its velocity and acceleration
are convex combinations of U's first and second differences / dt, so the learner's bounds on
those (`learner.InputConstraints`) bound the feed-forward sent. It smooths U slightly (a
sample sits at (u(k-1) + 4 u(k) + u(k+1)) / 6), which the learner corrects like any lag; on a
rough U its accelerations are half those of the interpolating cubics or less. `"pchip"`
(shape-preserving cubic Hermite, scipy) and `"cubic"` (scipy CubicSpline, clamped) interpolate
U exactly; pchip's slopes depend non-linearly on U and both amplify sample-to-sample
roughness in the acceleration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator

from mission.grid import IlcGrid
from mission.trajectory import Trajectory, follow_heading

FEEDFORWARD = ("none", "velocity", "velocity+acceleration")
INTERPOLATION = ("auto", "linear", "pchip", "cubic", "bspline")


class SetpointError(ValueError):
    """A setpoint fails a check: `index` is its sample index (None for a lone setpoint)."""

    def __init__(self, index: int | None, reason: str) -> None:
        where = "setpoint" if index is None else f"setpoint {index}"
        super().__init__(f"{where}: {reason}")
        self.index = index
        self.reason = reason


@dataclass(frozen=True, eq=False)
class SetpointSeries:
    """Setpoints to stream: t (M,) [s] from the first setpoint (u(0) at t = 0), every
    1 / rate_hz s; pos (M, 3) NED [m]; vel (M, 3) NED [m/s] and acc (M, 3) NED [m/s^2]
    feed-forward or None; yaw (M,) heading [rad, NED, 0 = north] or None (the vehicle's held
    heading)."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray | None
    rate_hz: float
    acc: np.ndarray | None = None
    yaw: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.size)


@dataclass(frozen=True)
class Geofence:
    """An axis-aligned box in NED: min, max (3,) [m], min < max on every axis."""

    min: tuple[float, float, float]
    max: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = np.asarray(self.min, dtype=float)
        hi = np.asarray(self.max, dtype=float)
        for name, v in (("min", lo), ("max", hi)):
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: expected 3 finite numbers (NED, m), got {v}")
        if np.any(hi <= lo):
            raise ValueError(f"max: must exceed min on every axis, got min {lo} max {hi}")
        object.__setattr__(self, "min", tuple(float(x) for x in lo))
        object.__setattr__(self, "max", tuple(float(x) for x in hi))

    @classmethod
    def from_config(cls, gf) -> Geofence:
        """From a `GeofenceConfig` (or anything with `min` and `max`)."""
        return cls(tuple(gf.min), tuple(gf.max))

    def inner(self, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """The box shrunk by `margin` [m] on every side: (lo (3,), hi (3,))."""
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin: must be >= 0 [m], got {margin!r}")
        lo = np.asarray(self.min) + margin
        hi = np.asarray(self.max) - margin
        if np.any(hi < lo):
            raise ValueError(f"margin: {margin} m leaves nothing of the geofence")
        return lo, hi

    def contains(self, pos: Sequence[float], margin: float = 0.0) -> bool:
        """Whether the NED point `pos` (3,) lies inside the box shrunk by `margin`."""
        lo, hi = self.inner(margin)
        p = np.asarray(pos, dtype=float)
        return bool(np.all(np.isfinite(p)) and np.all(p >= lo) and np.all(p <= hi))


def stream_series(
    grid: IlcGrid,
    U: np.ndarray,
    rate_hz: float = 50.0,
    feedforward: str = "none",
    interpolation: str = "linear",
) -> SetpointSeries:
    """NED setpoints at `rate_hz` from the series U (N, ny) of the learning axes at `grid.t_u`.

    The other axes follow the desired path (`grid.full_setpoints`). The stream runs from t = 0
    (u(0)) to the first tick at or after t_u[N-1], holding the last sample after it. With
    `feedforward="velocity"` the velocity is the time derivative of the interpolated series,
    with `"velocity+acceleration"` also the acceleration its second derivative, each the mean
    over the setpoint's period of the exact one (`_tick_means`; the linear interpolant's
    velocity is its slope, zero after the end); with "none" `vel` and `acc` are None.
    Acceleration feed-forward needs an interpolation with a second derivative ("bspline",
    "cubic" or "pchip"; ValueError for "linear", whose acceleration is zero between samples and
    impulses at them). "auto" is "linear" position-only and "bspline" with feed-forward.
    """
    if feedforward not in FEEDFORWARD:
        raise ValueError(f"feedforward: must be one of {FEEDFORWARD}, got {feedforward!r}")
    if interpolation not in INTERPOLATION:
        raise ValueError(f"interpolation: must be one of {INTERPOLATION}, got {interpolation!r}")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz: must be > 0 [Hz], got {rate_hz!r}")
    if interpolation == "auto":
        interpolation = "linear" if feedforward == "none" else "bspline"
    with_acc = feedforward == "velocity+acceleration"
    if with_acc and interpolation == "linear":
        raise ValueError(
            'interpolation: acceleration feed-forward needs "bspline", "cubic" or "pchip" (a '
            "linear interpolant has no acceleration)"
        )
    full = grid.full_setpoints(U)  # (N, 3) at t_u, checked
    t_u = grid.t_u
    t_end = float(t_u[-1])
    t = ts = stream_times(grid, rate_hz)
    vel = acc = None
    if interpolation == "linear":
        pos = np.stack([np.interp(ts, t_u, full[:, i]) for i in range(3)], axis=1)
        if feedforward != "none":
            slopes = np.diff(full, axis=0) / grid.dt  # (N-1, 3)
            # segment of each tick (a tick on a knot belongs to the segment after it)
            k = np.clip(np.floor(ts / grid.dt + 1e-9).astype(int), 0, len(t_u) - 2)
            vel = slopes[k]
            vel[ts > t_end] = 0.0
        return SetpointSeries(t=t, pos=pos, vel=vel, rate_hz=float(rate_hz))
    if interpolation == "bspline":

        def curve(x):
            p, d1, _ = _bspline(full, grid.dt, x)
            return p, d1
    else:
        if interpolation == "pchip":
            spline = PchipInterpolator(t_u, full, axis=0, extrapolate=False)
        else:
            spline = CubicSpline(t_u, full, axis=0, bc_type="clamped", extrapolate=False)
        d_spline = spline.derivative()

        def curve(x):
            return spline(x), d_spline(x)

    pos, _ = curve(np.minimum(ts, t_end))
    if feedforward != "none":
        vel, acc = _tick_means(curve, ts, t_end, rate_hz)
        acc = acc if with_acc else None
    return SetpointSeries(t=t, pos=pos, vel=vel, rate_hz=float(rate_hz), acc=acc)


def _tick_means(curve, ts: np.ndarray, t_end: float, rate_hz: float):
    """Velocity and acceleration (M, 3) to send with the setpoints at ticks `ts` (M,) [s]:
    the means of the curve's first and second derivative over each tick's period
    [t - 1/(2 rate), t + 1/(2 rate)] within [0, t_end] (the curve is not extended past its
    ends: there the learner bounds U's first and last steps, `learner.InputConstraints.rest`,
    so the vehicle starts and ends nearly at rest). `curve(x)` gives the position and velocity
    (M, 3) at times x in [0, t_end].

    The vehicle holds each setpoint for its period, so held velocities and accelerations that
    are period means integrate exactly to the curve's changes of position and velocity; the
    derivatives sampled at the ticks do not. Sampled, the acceleration of a sharp change of U
    (a few ILC samples wide) integrates to a velocity error that depends on where the stream's
    ticks fall between ILC samples (2.5 ticks per sample at 50 Hz and 20 Hz): PX4's position
    loop then drifts for seconds, and the vehicle's response to a change of u(k) alternates
    in sign from one sample to the next, which no lifted model describes."""
    h = 0.5 / rate_hz
    lo, hi = np.clip(ts - h, 0.0, t_end), np.clip(ts + h, 0.0, t_end)
    p_lo, v_lo = curve(lo)
    p_hi, v_hi = curve(hi)
    return (p_hi - p_lo) * rate_hz, (v_hi - v_lo) * rate_hz


def _bspline(P: np.ndarray, dt: float, t: np.ndarray):
    """The uniform cubic B-spline with control points P (N, 3) one per ILC sample (P[k] at
    k dt; the ends repeated, so it starts and ends at rest) and its first two derivatives at
    the times t (M,) in [0, (N-1) dt]: three (M, 3) arrays [m, m/s, m/s^2]."""
    n = P.shape[0]
    Q = np.vstack([P[:1], P, P[-1:], P[-1:]])  # Q[i + 1] = P[i]
    x = np.asarray(t, dtype=float) / dt
    k = np.clip(np.floor(x + 1e-9).astype(int), 0, n - 1)
    u = (x - k)[:, None]
    a, b, c, d = Q[k], Q[k + 1], Q[k + 2], Q[k + 3]  # P[k-1], P[k], P[k+1], P[k+2]
    pos = ((1 - u) ** 3 * a + (3 * u**3 - 6 * u**2 + 4) * b
           + (-3 * u**3 + 3 * u**2 + 3 * u + 1) * c + u**3 * d) / 6  # fmt: skip
    vel = (-3 * (1 - u) ** 2 * a + (9 * u**2 - 12 * u) * b + (-9 * u**2 + 6 * u + 3) * c
           + 3 * u**2 * d) / (6 * dt)  # fmt: skip
    acc = ((1 - u) * a + (3 * u - 2) * b + (1 - 3 * u) * c + u * d) / dt**2
    return pos, vel, acc


def stream_times(grid: IlcGrid, rate_hz: float) -> np.ndarray:
    """Times (M,) [s] of the setpoints of a trial: every 1 / rate_hz s from u(0) at t = 0 to
    the first tick at or after t_u[N-1]."""
    m = int(np.ceil(float(grid.t_u[-1]) * rate_hz - 1e-9)) + 1
    return np.arange(m) / rate_hz


def follow_yaw(traj: Trajectory, grid: IlcGrid, rate_hz: float, max_rate_deg: float) -> np.ndarray:
    """Yaw following for a trial's stream (`stream_times`): the heading (M,) [rad, NED]
    along the desired path's tangent at each setpoint's time, the yaw rate bounded by
    `max_rate_deg` [deg/s] (`mission.trajectory.follow_heading`). The same in every trial: it
    depends on the desired path, not on U_j, so the learning problem stays repetitive."""
    return follow_heading(traj, stream_times(grid, rate_hz), np.radians(max_rate_deg))


def with_yaw(series: SetpointSeries, yaw: np.ndarray | None) -> SetpointSeries:
    """`series` with the heading series `yaw` (M,) [rad] (None: the vehicle's held heading)."""
    if yaw is not None:
        yaw = np.asarray(yaw, dtype=float)
        if yaw.shape != series.t.shape or not np.all(np.isfinite(yaw)):
            raise ValueError(f"yaw: expected {series.t.size} finite headings [rad]")
    return SetpointSeries(series.t, series.pos, series.vel, series.rate_hz, series.acc, yaw)


def smooth_steps(
    start: Sequence[float],
    axis: int,
    levels: Sequence[float],
    ramp: float,
    hold: float,
    rate_hz: float,
    feedforward: str = "none",
    pre: float = 1.0,
) -> SetpointSeries:
    """Identification setpoints from rest at `start` (3,) NED [m]: `pre` s at `start`, then on
    `axis` (0, 1, 2 = N, E, D) each offset of `levels` [m] in turn, each reached by a quintic
    ramp of `ramp` s (at rest at both ends: bounded velocity 1.875 h / ramp and acceleration
    5.77 h / ramp^2 for a step h) and held `hold` s. With feed-forward the velocity (and
    acceleration) are the exact derivatives of the position, as `stream_series` sends them, so
    a model identified on these flights describes that mode."""
    if feedforward not in FEEDFORWARD:
        raise ValueError(f"feedforward: must be one of {FEEDFORWARD}, got {feedforward!r}")
    for name, v in (("ramp", ramp), ("hold", hold), ("rate_hz", rate_hz)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be > 0, got {v!r}")
    n_pre, n_ramp, n_hold = (max(1, round(x * rate_hz)) for x in (pre, ramp, hold))
    ramp = n_ramp / rate_hz  # whole ticks
    tau = np.arange(1, n_ramp + 1) / n_ramp  # (0, 1]
    shape = tau**3 * (10 - 15 * tau + 6 * tau**2)  # quintic at rest at both ends
    d1 = 30 * tau**2 * (1 - tau) ** 2 / ramp
    d2 = 60 * tau * (1 - tau) * (1 - 2 * tau) / ramp**2
    p, v, a = [np.zeros(n_pre)], [np.zeros(n_pre)], [np.zeros(n_pre)]
    prev = 0.0
    for level in levels:
        h = float(level) - prev
        p += [prev + h * shape, np.full(n_hold, float(level))]
        v += [h * d1, np.zeros(n_hold)]
        a += [h * d2, np.zeros(n_hold)]
        prev = float(level)
    off = [np.concatenate(x) for x in (p, v, a)]
    pos = np.tile(np.asarray(start, dtype=float), (off[0].size, 1))
    pos[:, axis] += off[0]
    vel = acc = None
    if feedforward != "none":
        vel = np.zeros_like(pos)
        vel[:, axis] = off[1]
    if feedforward == "velocity+acceleration":
        acc = np.zeros_like(pos)
        acc[:, axis] = off[2]
    t = np.arange(pos.shape[0]) / rate_hz
    return SetpointSeries(t=t, pos=pos, vel=vel, rate_hz=float(rate_hz), acc=acc)


def check_setpoint(
    prev: Sequence[float] | None,
    pos: Sequence[float],
    geofence: Geofence,
    margin: float,
    max_step: float,
    vel: Sequence[float] | None = None,
    max_speed: float | None = None,
    index: int | None = None,
    acc: Sequence[float] | None = None,
    max_accel: float | None = None,
) -> None:
    """SetpointError (naming `index` and why) unless the NED setpoint `pos` (3,) [m] is finite,
    inside `geofence` minus `margin` [m], within `max_step` [m] of `prev` (skipped when None),
    its feed-forward `vel` (3,) [m/s], if any, finite and at most `max_speed`, and its
    feed-forward `acc` (3,) [m/s^2], if any, finite and at most `max_accel`."""
    p = np.asarray(pos, dtype=float).reshape(1, 3)
    pr = None if prev is None else np.asarray(prev, dtype=float).reshape(1, 3)
    v = None if vel is None else np.asarray(vel, dtype=float).reshape(1, 3)
    a = None if acc is None else np.asarray(acc, dtype=float).reshape(1, 3)
    bad = _first_failure(p, v, pr, geofence, margin, max_step, max_speed, acc=a,
                         max_accel=max_accel)  # fmt: skip
    if bad is not None:
        raise SetpointError(index, bad[1])


def check_series(
    series: SetpointSeries,
    geofence: Geofence,
    margin: float,
    max_step: float,
    max_speed: float | None = None,
    start: Sequence[float] | None = None,
    max_accel: float | None = None,
) -> None:
    """Check every setpoint of `series` (see `check_setpoint`); the step bound applies between
    consecutive setpoints and, if `start` (3,) NED [m] is given, from `start` to the first.
    Raises SetpointError for the first failing setpoint."""
    prev0 = None if start is None else np.asarray(start, dtype=float).reshape(1, 3)
    bad = _first_failure(
        np.asarray(series.pos, dtype=float),
        None if series.vel is None else np.asarray(series.vel, dtype=float),
        prev0,
        geofence,
        margin,
        max_step,
        max_speed,
        consecutive=True,
        acc=None if series.acc is None else np.asarray(series.acc, dtype=float),
        max_accel=max_accel,
    )
    if bad is not None:
        raise SetpointError(*bad)


def _derivative_failures(
    v: np.ndarray | None, name: str, bound: float | None, unit: str
) -> list[tuple[np.ndarray, object]]:
    """(mask (M,), reason(i)) pairs of a feed-forward series ``v`` (M, 3) [unit]: a sample that
    is not finite, or whose norm exceeds ``bound`` (None: unbounded); none when ``v`` is None."""
    if v is None:
        return []
    finite = np.all(np.isfinite(v), axis=1)
    out = [(~finite, lambda i: f"{name} {v[i].tolist()} is not finite")]
    if bound is not None:
        norm = np.linalg.norm(v, axis=1)
        with np.errstate(invalid="ignore"):
            over = finite & (norm > bound)
        out.append((over, lambda i: f"{name} feed-forward {norm[i]:.3f} {unit} > {bound} {unit}"))
    return out


def _first_failure(
    pos: np.ndarray,
    vel: np.ndarray | None,
    prev: np.ndarray | None,
    geofence: Geofence,
    margin: float,
    max_step: float,
    max_speed: float | None,
    consecutive: bool = False,
    acc: np.ndarray | None = None,
    max_accel: float | None = None,
) -> tuple[int, str] | None:
    """The first (index, reason) failing a check, or None. pos (M, 3); vel, acc (M, 3) or None;
    prev (1, 3) or None: the setpoint before pos[0]; with `consecutive`, pos[i-1] precedes
    pos[i]."""
    if not (np.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step: must be > 0 [m], got {max_step!r}")
    if max_speed is not None and not (np.isfinite(max_speed) and max_speed > 0):
        raise ValueError(f"max_speed: must be > 0 [m/s], got {max_speed!r}")
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (M, 3), got {pos.shape}")
    if max_accel is not None and not (np.isfinite(max_accel) and max_accel > 0):
        raise ValueError(f"max_accel: must be > 0 [m/s^2], got {max_accel!r}")
    if vel is not None and vel.shape != pos.shape:
        raise ValueError(f"vel: expected shape {pos.shape}, got {vel.shape}")
    if acc is not None and acc.shape != pos.shape:
        raise ValueError(f"acc: expected shape {pos.shape}, got {acc.shape}")
    lo, hi = geofence.inner(margin)
    m = pos.shape[0]
    failures: list[tuple[np.ndarray, object]] = []

    finite = np.all(np.isfinite(pos), axis=1)
    failures.append((~finite, lambda i: f"position {pos[i].tolist()} is not finite"))

    def fence_reason(i: int) -> str:
        for ax, name in enumerate("ned"):
            if not lo[ax] <= pos[i, ax] <= hi[ax]:
                return (
                    f"{name} = {pos[i, ax]:.3f} m is outside the geofence minus margin "
                    f"[{lo[ax]:.3f}, {hi[ax]:.3f}] m"
                )
        return "outside the geofence"

    with np.errstate(invalid="ignore"):
        outside = finite & ~np.all((pos >= lo) & (pos <= hi), axis=1)
    failures.append((outside, fence_reason))

    before = np.full((m, 3), np.nan)
    if consecutive and m > 1:
        before[1:] = pos[:-1]
    if prev is not None:
        before[0] = prev[0]
    with np.errstate(invalid="ignore"):
        step = np.linalg.norm(pos - before, axis=1)
        too_far = finite & (step > max_step)
    failures.append(
        (too_far, lambda i: f"step of {step[i]:.4f} m from the previous setpoint > {max_step} m")
    )
    failures += _derivative_failures(vel, "velocity", max_speed, "m/s")
    failures += _derivative_failures(acc, "acceleration", max_accel, "m/s^2")
    first = None
    for mask, reason in failures:
        idx = np.flatnonzero(mask)
        if idx.size and (first is None or idx[0] < first[0]):
            first = (int(idx[0]), reason)
    if first is None:
        return None
    return first[0], first[1](first[0])
