"""The ILC time grid of a trajectory and the measured path resampled onto it.

One-step shift (eqs. 2.2-2.15 of the reference): the inputs u(0..N-1) are the setpoints sent at
t_u[k] = k dt, the outputs y(1..N) the positions measured at t_y[k] = (k + 1) dt. Time 0 is the
moment the first setpoint u(0) is sent (the start of the trajectory, at the hover point).
Signals are time-major `(N, ny)` on the learning axes; lifted vectors are their row-major
flattening.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.trajectory import Trajectory

AXES = {"ne": (0, 1), "ned": (0, 1, 2)}
"""Learning axes by name: indices into NED."""


@dataclass(frozen=True, eq=False)
class IlcGrid:
    """The sampled learning problem of one trajectory.

    Attributes:
        dt: ILC sample period [s] (1 / f_ilc).
        t_u: (N,) input times u(0..N-1) [s], t_u[k] = k dt.
        t_y: (N,) output times y(1..N) [s], t_y = t_u + dt.
        y_desired: (N, ny) desired NED positions at `t_y` on the learning axes [m].
        y_desired_full: (N, 3) desired NED positions at `t_y`, all axes [m].
        axes: learning axes as NED indices, (0, 1) for "ne", (0, 1, 2) for "ned".
        axes_name: "ne" or "ned".
        window_mask: (N,) bool, True where t_y lies in the trajectory's main-shape window
            (e.g. the figure-eight without its splines).
        hold: (3,) the hover point [m]; the non-learned axes follow `y_desired_full` (which equals
            `hold` on them for the constant-altitude shapes).
        start: (3,) NED start point of the trajectory [m] (where the gate waits).
    """

    dt: float
    t_u: np.ndarray
    t_y: np.ndarray
    y_desired: np.ndarray
    y_desired_full: np.ndarray
    axes: tuple[int, ...]
    axes_name: str
    window_mask: np.ndarray
    hold: np.ndarray
    start: np.ndarray

    @classmethod
    def from_trajectory(cls, traj: Trajectory, f_ilc: float = 20.0, axes: str = "ne") -> IlcGrid:
        """Sample `traj` at `f_ilc` [Hz] on the learning `axes` ("ne" or "ned").

        N = ceil(duration * f_ilc), so the outputs cover the whole trajectory; a last output
        past its end holds the final (rest) point.
        """
        if axes not in AXES:
            raise ValueError(f"axes: must be one of {sorted(AXES)}, got {axes!r}")
        if not (np.isfinite(f_ilc) and f_ilc > 0):
            raise ValueError(f"f_ilc: must be > 0 [Hz], got {f_ilc!r}")
        dt = 1.0 / float(f_ilc)
        n = int(np.ceil(traj.duration / dt - 1e-9))
        if n < 2:
            raise ValueError(f"f_ilc: {f_ilc} Hz gives fewer than 2 samples on {traj.duration} s")
        t_u = np.arange(n) * dt
        t_y = t_u + dt
        full, _, _ = traj.at(t_y)
        idx = AXES[axes]
        w0, w1 = traj.window
        tol = 1e-9
        mask = (t_y >= w0 - tol) & (t_y <= w1 + tol)
        arrays = [t_u, t_y, full, full[:, idx], mask, traj.hover.copy(), traj.start.copy()]
        for a in arrays:
            a.setflags(write=False)
        return cls(
            dt=dt,
            t_u=arrays[0],
            t_y=arrays[1],
            y_desired=arrays[3],
            y_desired_full=arrays[2],
            axes=idx,
            axes_name=axes,
            window_mask=arrays[4],
            hold=arrays[5],
            start=arrays[6],
        )

    @property
    def n_samples(self) -> int:
        """N, the number of ILC samples per axis."""
        return int(self.t_u.size)

    @property
    def ny(self) -> int:
        """Number of learning axes."""
        return len(self.axes)

    def full_setpoints(self, U: np.ndarray) -> np.ndarray:
        """NED setpoints (N, 3) [m] to send at `t_u`: the learning axes from U (N, ny), the other
        axes from the desired path (the same "input = desired output" convention as U_0 = Y_d)."""
        U = self.check_signal("U", U)
        out = self.y_desired_full.copy()
        out[:, self.axes] = U
        return out

    def check_signal(self, name: str, X: np.ndarray) -> np.ndarray:
        """X as a finite float array (N, ny); ValueError naming `name` otherwise."""
        X = np.asarray(X, dtype=float)
        if X.shape != (self.n_samples, self.ny):
            raise ValueError(f"{name}: expected shape ({self.n_samples}, {self.ny}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            k = int(np.argwhere(~np.isfinite(X))[0, 0])
            raise ValueError(f"{name}: non-finite value at sample {k}")
        return X


class CoverageError(ValueError):
    """The measured samples do not cover the ILC grid (too short, or a gap too long)."""


def resample(
    t_samples: np.ndarray,
    pos_samples: np.ndarray,
    grid: IlcGrid,
    max_gap: float = 0.1,
    t0: float = 0.0,
) -> np.ndarray:
    """The measured path on the output grid: Y (N, ny) at `grid.t_y` on the learning axes [m].

    Linear interpolation between the (irregular) samples. The one-step shift is in the grid:
    Y[k] is the position at t_y[k] = (k + 1) dt, the output of u(k); so the recording must run
    at least one ILC period past the last setpoint.

    Args:
        t_samples: (M,) sample times [s] (any clock; `t0` is the time u(0) was sent on it).
            Need not be sorted; repeated times are averaged.
        pos_samples: (M, 3) NED positions [m].
        grid: the ILC grid.
        max_gap: largest allowed interval [s] between consecutive samples inside the grid span.
        t0: time of u(0) on the clock of `t_samples` [s].

    Raises:
        CoverageError (a ValueError) when the samples start after t_y[0], end before t_y[-1], or
        have a gap longer than `max_gap` there; ValueError for bad shapes or non-finite values.
    """
    t = np.asarray(t_samples, dtype=float).reshape(-1)
    p = np.asarray(pos_samples, dtype=float)
    if p.ndim != 2 or p.shape != (t.size, 3):
        raise ValueError(f"pos_samples: expected shape ({t.size}, 3), got {p.shape}")
    if not (np.isfinite(max_gap) and max_gap > 0):
        raise ValueError(f"max_gap: must be > 0 [s], got {max_gap!r}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_samples: non-finite time")
    if not np.all(np.isfinite(p)):
        raise ValueError("pos_samples: non-finite position")
    if t.size < 2:
        raise CoverageError(f"t_samples: {t.size} sample(s) cannot cover the grid")
    t = t - t0
    t_unique, inverse = np.unique(t, return_inverse=True)
    if t_unique.size != t.size:
        counts = np.bincount(inverse)
        p = np.stack([np.bincount(inverse, weights=p[:, i]) / counts for i in range(3)], axis=1)
    else:
        order = np.argsort(t, kind="stable")
        p = p[order]
    t = t_unique
    lo, hi = float(grid.t_y[0]), float(grid.t_y[-1])
    eps = 1e-9
    if t[0] > lo + eps or t[-1] < hi - eps:
        raise CoverageError(
            f"t_samples: the samples span [{t[0]:.3f}, {t[-1]:.3f}] s after u(0), the grid "
            f"needs [{lo:.3f}, {hi:.3f}] s (record until one ILC period after the last setpoint)"
        )
    gaps = np.diff(t)
    inside = (t[1:] > lo) & (t[:-1] < hi)
    bad = np.flatnonzero(inside & (gaps > max_gap))
    if bad.size:
        i = int(bad[np.argmax(gaps[bad])])
        raise CoverageError(
            f"t_samples: gap of {gaps[i]:.3f} s (> max_gap {max_gap:.3f} s) from {t[i]:.3f} s "
            f"to {t[i + 1]:.3f} s after u(0)"
        )
    Y = np.stack([np.interp(grid.t_y, t, p[:, i]) for i in grid.axes], axis=1)
    return Y
