"""The `Trajectory` type: a timed reference path in NED, sampled and exactly evaluable, and
`TrajectoryError`, the error of a wrong argument of the code that builds one.

Conventions: time in s from the start of the trajectory (t = 0 at the hover point), positions in
m, NED (north, east, down; down = -altitude), arrays time-major `(M, 3)`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

# A curve maps times (M,) to (pos, vel, acc), each (M, 3).
Curve = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]

DEFAULT_DT = 0.01
"""Sample period [s] of the stored samples of a trajectory (evaluate at any time with `at`)."""
MAX_DURATION_S = 3600.0
"""Longest trajectory accepted [s], refused before anything is sampled."""


class TrajectoryError(ValueError):
    """A wrong argument of a trajectory constructor: `arg` names the argument to change as the
    constructor spells it ("omega", "hover_ne"), `why` says what is allowed.

    `involves` lists every argument the reason concerns when it is more than `arg` (e.g.
    ("amplitude", "frequency") for a curve that does not move). `str(exc)` is
    "<involves joined by '/', or arg>: <why>".
    """

    def __init__(self, arg: str, why: str, *, involves: tuple[str, ...] = ()) -> None:
        super().__init__(f"{'/'.join(involves) or arg}: {why}")
        self.arg = arg
        self.why = why
        self.involves = involves or (arg,)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A timed reference path in NED.

    Attributes:
        t: (M,) sample times [s], uniform from 0 (the last step may be shorter).
        pos, vel, acc: (M, 3) NED position [m], velocity [m/s], acceleration [m/s^2] at `t`.
        window: (start, end) [s] of the main shape (e.g. the figure-eight without its splines).
        hover: (3,) NED hover point [m]; the trajectory starts and ends there at rest.
        curve: exact evaluator behind `at` (times (K,) -> pos, vel, acc (K, 3)).
        name: short description of the shape.
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    window: tuple[float, float]
    hover: np.ndarray
    curve: Curve = field(repr=False)
    name: str = ""

    @classmethod
    def from_curve(
        cls,
        curve: Curve,
        duration: float,
        window: tuple[float, float],
        hover: Sequence[float],
        dt: float = DEFAULT_DT,
        name: str = "",
    ) -> Trajectory:
        """Sample `curve` on [0, duration] every `dt` s (the end point always included)."""
        check_positive("duration", duration)
        check_positive("dt", dt)
        n = int(np.floor(duration / dt + 1e-9))
        t = np.arange(n + 1) * dt
        if duration - t[-1] > 1e-9:
            t = np.append(t, duration)
        t[-1] = min(t[-1], duration)
        pos, vel, acc = curve(t)
        hover_arr = np.asarray(hover, dtype=float).reshape(3)
        for arr in (pos, vel, acc, hover_arr):
            arr.setflags(write=False)
        t.setflags(write=False)
        return cls(
            t=t,
            pos=pos,
            vel=vel,
            acc=acc,
            window=(float(window[0]), float(window[1])),
            hover=hover_arr,
            curve=curve,
            name=name,
        )

    @property
    def duration(self) -> float:
        """Length of the trajectory [s]."""
        return float(self.t[-1])

    @property
    def start(self) -> np.ndarray:
        """(3,) NED position at t = 0 [m] (the point the initial-state gate waits at)."""
        return self.pos[0]

    def at(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact position, velocity and acceleration at time(s) `t` [s].

        A scalar `t` gives three (3,) arrays, an array (K,) gives three (K, 3) arrays. Outside
        [0, duration] the trajectory rests at its end points (zero velocity and acceleration).
        """
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        if not np.all(np.isfinite(tt)):
            raise TrajectoryError("t", "times must be finite")
        clipped = np.clip(tt, 0.0, self.duration)
        pos, vel, acc = self.curve(clipped)
        outside = (tt < 0.0) | (tt > self.duration)
        if np.any(outside):
            vel = vel.copy()
            acc = acc.copy()
            vel[outside] = 0.0
            acc[outside] = 0.0
        if scalar:
            return pos[0], vel[0], acc[0]
        return pos, vel, acc

    def sample(self, rate_hz: float) -> Trajectory:
        """The same trajectory with its stored samples at `rate_hz` [Hz]."""
        check_positive("rate_hz", rate_hz)
        return Trajectory.from_curve(
            self.curve, self.duration, self.window, self.hover, dt=1.0 / rate_hz, name=self.name
        )

    def max_speed(self) -> float:
        """Largest speed of the stored samples [m/s]."""
        return float(np.max(np.linalg.norm(self.vel, axis=1)))


def check_positive(name: str, value: float) -> None:
    """TrajectoryError naming the argument `name` unless `value` is a finite number > 0."""
    if not (isinstance(value, int | float | np.floating | np.integer) and np.isfinite(value)):
        raise TrajectoryError(name, f"must be a finite number, got {value!r}")
    if value <= 0:
        raise TrajectoryError(name, f"must be > 0, got {value!r}")
