"""Wind: steady (repetitive), spatially varying field (repetitive), Dryden turbulence (seeded).

All vectors NED, m/s. The Dryden filters are rotorpy's `GustModelBase` (wind/dryden_utils.py:
H(s) = alpha (1 + b s) / (1 + c s)^2 with b = 2 sqrt(3) L/V, c = 2 L/V, Tustin-discretized) and its
length scales from altitude (`DrydenWind`). rotorpy drives them with the global `np.random` and an
input scaling that makes the output intensity depend on the step; here they are driven by a
seeded `numpy.random.Generator` with Gaussian input scaled so the stationary standard deviation is
exactly `sigma` for any step size.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal


class DrydenAxis:
    """One axis of Dryden turbulence: a 2nd-order shaping filter at fixed step dt."""

    def __init__(self, sigma: float, length: float, airspeed: float, dt: float):
        b = 2.0 * math.sqrt(3.0) * length / airspeed
        c = 2.0 * length / airspeed
        num, den, _ = signal.cont2discrete(([b, 1.0], [c * c, 2.0 * c, 1.0]), dt, "bilinear")
        num = np.ravel(num) / den[0]
        den = np.ravel(den) / den[0]
        self.b0, self.b1, self.b2 = (float(v) for v in num[-3:])
        self.a1, self.a2 = float(den[1]), float(den[2])
        h = signal.lfilter(num, den, np.r_[1.0, np.zeros(int(50 * c / dt) + 200)])
        gain = math.sqrt(float(h @ h))  # output std for a unit-variance white input
        self.scale = sigma / gain if gain > 0 else 0.0
        self.z0 = self.z1 = 0.0

    def step(self, u: float) -> float:
        """Advance by one sample with standard normal input u; returns the gust, m/s."""
        x = u * self.scale
        y = self.b0 * x + self.z0
        self.z0 = self.b1 * x - self.a1 * y + self.z1
        self.z1 = self.b2 * x - self.a2 * y
        return y


class Wind:
    """Wind velocity at a position: steady + gradient @ (p - origin) + column + turbulence.

    steady (3,); gradient (3, 3) 1/s; origin (3,) m; column: dict(speed, direction (3,),
    radius, center (3,)) - rotorpy's `WindTunnel` cylinder of uniform wind along `direction`
    through `center`; dryden_sigma (3,) m/s per axis; dryden_altitude m (sets the length
    scales as rotorpy's DrydenWind); dryden_airspeed m/s (speed through the air mass).
    """

    def __init__(self, cfg, dt: float, rng: np.random.Generator):
        self.steady = np.asarray(cfg.steady, dtype=float)
        self.gradient = np.asarray(cfg.gradient, dtype=float)
        self.origin = np.asarray(cfg.origin, dtype=float)
        self.col_speed = float(cfg.column_speed)
        d = np.asarray(cfg.column_direction, dtype=float)
        self.col_dir = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else d
        self.col_radius = float(cfg.column_radius)
        self.col_center = np.asarray(cfg.column_center, dtype=float)
        self.has_field = bool(np.any(self.gradient) or self.col_speed)
        self.rng = rng
        sig = np.asarray(cfg.dryden_sigma, dtype=float)
        self.turbulent = bool(np.any(sig > 0))
        if self.turbulent:
            lz = 3.281 * cfg.dryden_altitude
            lx = lz / ((0.177 + 0.000823 * lz) ** 1.2)
            lengths = (lx / 3.281, lx / 3.281, lz / 3.281)
            self.axes = [
                DrydenAxis(s, L, cfg.dryden_airspeed, dt) for s, L in zip(sig, lengths, strict=True)
            ]
        self.gust = np.zeros(3)
        self.extra = np.zeros(3)  # externally injected gust (e.g. by a fault), m/s

    def advance(self) -> None:
        """Advance the turbulence state by one step dt."""
        if self.turbulent:
            u = self.rng.standard_normal(3)
            self.gust = np.array([ax.step(ui) for ax, ui in zip(self.axes, u, strict=True)])

    def at(self, pos: np.ndarray) -> np.ndarray:
        """Wind (3,) NED m/s at position pos (3,) NED m, at the current step."""
        w = self.steady + self.gust + self.extra
        if self.has_field:
            rel = pos - self.origin
            w = w + self.gradient @ rel
            if self.col_speed:
                off = pos - self.col_center
                if np.linalg.norm(off - (off @ self.col_dir) * self.col_dir) <= self.col_radius:
                    w = w + self.col_speed * self.col_dir
        return w
