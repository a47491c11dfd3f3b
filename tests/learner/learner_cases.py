"""Learner test cases: a PX4-like closed-loop position model and a mismatched plant."""

from __future__ import annotations

import numpy as np

from learner import LiftedModel

DT = 0.05  # f_ILC = 20 Hz


def closed_loop(gain: float = 1.0, tau: float = 1.0, delay: float = 0.05) -> tuple:
    """``gain * wn^2 / (s^2 + 1.8/tau s + wn^2)`` with ``wn^2 = 1.71 / tau^2``: the nominal
    1.71/(s^2+1.8s+1.71) loop with its time scale stretched by ``tau``."""
    wn2 = 1.71 / tau**2
    return ([gain * wn2], [1.0, 1.8 / tau, wn2], delay)


def nominal_model(n_samples: int, n_axes: int = 3) -> LiftedModel:
    return LiftedModel.from_transfer_functions([closed_loop()] * n_axes, dt=DT, n_samples=n_samples)


def mismatched_plant(n_samples: int) -> LiftedModel:
    """Gain +-20 %, time constant +-30 %, one to two samples of extra delay, per axis."""
    return LiftedModel.from_transfer_functions(
        [closed_loop(1.2, 1.3, 0.10), closed_loop(0.8, 0.7, 0.10), closed_loop(1.2, 0.7, 0.15)],
        dt=DT,
        n_samples=n_samples,
    )


def figure_eight(n_samples: int) -> np.ndarray:
    """A figure-eight-like 3D path ``(N, 3)`` on y(1..N), starting and ending at rest at 0."""
    t = (np.arange(n_samples) + 1) * DT
    T = t[-1]

    def smooth(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3 - 2 * x)

    ramp = min(2.0, T / 4)  # smooth start/stop [s]
    s = smooth(t / ramp) * smooth((T - t) / ramp)
    w = 2 * np.pi / (T - ramp)
    return np.column_stack(
        [0.5 * np.sin(2 * w * t) * s, (np.cos(w * t) - 1.0) * s, 0.2 * np.sin(w * t) * s]
    )


def repetitive_disturbance(n_samples: int) -> np.ndarray:
    t = (np.arange(n_samples) + 1) * DT
    return np.column_stack([0.1 * np.sin(0.3 * t), 0.05 * np.sin(0.7 * t), 0.03 * np.cos(t)])
