"""Closed-loop step identification: setpoint -> position per axis as 2nd order + dead time.

Model per axis (python-control vocabulary): num = [wn^2], den = [1, 2 zeta wn, wn^2], unity DC
gain (the velocity integrators remove static error), and a pure delay `delay` s:
G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2) e^{-delay s}. Fitted with scipy least_squares on the
response to a position step from hover, sampled every controller tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.optimize import least_squares

from .config import SimConfig
from .simulator import Simulator


@dataclass(frozen=True)
class StepModel:
    """Second-order-plus-delay fit of one axis; rms is the fit residual on the unit step."""

    axis: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: float
    wn: float
    zeta: float
    rms: float


def step_response(
    cfg: SimConfig | None, axis: int, size: float, duration: float, hover=(0.0, 0.0, -1.5)
) -> tuple[np.ndarray, np.ndarray]:
    """Normalized response y(t)/size (N,) at times t (N,) s to a position step on `axis`."""
    sim = Simulator(cfg, seed=0)
    sim.arm()
    sim.set_target(pos=hover)
    sim.step(10.0)
    target = np.array(hover, dtype=float)
    target[axis] += size
    p0 = sim.state.pos[axis]
    sim.set_target(pos=target)
    n = round(duration / sim.dt)
    y = np.empty(n)
    for k in range(n):
        y[k] = sim.step(sim.dt).pos[axis] - p0
    return np.arange(1, n + 1) * sim.dt, y / size


def _model(theta: np.ndarray, t: np.ndarray) -> np.ndarray:
    wn, zeta, delay = theta
    grid = np.linspace(0.0, t[-1] + 1.0, 4001)
    _, yg = signal.step(signal.lti([wn * wn], [1.0, 2 * zeta * wn, wn * wn]), T=grid)
    return np.interp(t - delay, grid, yg, left=0.0)


def fit_step_model(t: np.ndarray, y: np.ndarray, axis: str = "") -> StepModel:
    """Least-squares fit of (wn, zeta, delay) to a normalized step response."""
    res = least_squares(
        lambda th: _model(th, t) - y,
        x0=[1.5, 0.7, 0.1],
        bounds=([0.05, 0.05, 0.0], [50.0, 5.0, 2.0]),
    )
    wn, zeta, delay = (float(v) for v in res.x)
    return StepModel(
        axis=axis,
        num=(wn * wn,),
        den=(1.0, 2 * zeta * wn, wn * wn),
        delay=delay,
        wn=wn,
        zeta=zeta,
        rms=float(np.sqrt(np.mean(res.fun**2))),
    )


def identify(cfg: SimConfig | None = None, size: float = 0.5, duration: float = 15.0):
    """StepModel per axis N, E, D (the down step goes up by `size`)."""
    out = []
    for axis, name in enumerate("NED"):
        step = -size if axis == 2 else size
        t, y = step_response(cfg, axis, step, duration)
        out.append(fit_step_model(t, y, name))
    return out


if __name__ == "__main__":
    for m in identify():
        print(
            f"{m.axis}: num={[round(v, 4) for v in m.num]} den={[round(v, 4) for v in m.den]} "
            f"delay={m.delay:.4f} s (wn={m.wn:.3f} rad/s, zeta={m.zeta:.3f}, rms={m.rms:.4f})"
        )
