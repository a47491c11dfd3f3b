"""The gate and the deviation bound fitted to the vehicle's own hover (pure, no I/O).

A PX4 does not hold a point to the millimetre: PX4 SITL (release/1.14, SIH) hovered 10-28 cm
RMS about its setpoint, a tuned lab vehicle a centimetre or two. A 5 cm gate that the vehicle
cannot hold times out on every trial; so before the first trial the campaign measures the
hover at the start point (`gate.fit_s` seconds: the distance from the start point by mocap,
the speed PX4 reports) and widens `gate.radius` and `gate.speed` to FIT_MARGIN times their
95th percentiles, and `safety.max_deviation` to DEVIATION_MARGIN times the distance's, never
narrowing the configuration. A vehicle that needs a gate wider than `gate.max_radius` cannot
hold the configured gate in any useful sense: `fit_gate` says so (`GateFit.refusal`).

This goes beyond the reference (`kilc-thesis.md`), which assumes the gate is met: with a
fitted gate the remaining start offset is what `learner.initial_state_correction` removes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DEVIATION_MARGIN", "FIT_MARGIN", "QUANTILE", "GateFit", "HoverNoise", "fit_gate"]

QUANTILE = 95.0
"""The percentile of the hover the gate must contain [%]."""
FIT_MARGIN = 1.5
"""Gate radius and speed: this many times the hover's QUANTILE, so that the dwell passes."""
DEVIATION_MARGIN = 3.0
"""safety.max_deviation: at least this many times the hover's distance QUANTILE."""


@dataclass(frozen=True)
class HoverNoise:
    """The vehicle told to hold the start point: `distance` and `speed` at the QUANTILE [m],
    [m/s], `rms_ned` (3,) [m] per axis about the start point, over `duration_s` [s] of `n`
    samples."""

    distance: float
    speed: float
    rms_ned: tuple[float, float, float]
    duration_s: float
    n: int

    @classmethod
    def measure(cls, t, pos, vel, start) -> HoverNoise:
        """From samples `t` (M,) [s], mocap `pos` (M, 3) NED [m], PX4's `vel` (M, 3) NED
        [m/s] and the `start` point (3,) [m]; ValueError with fewer than 10 samples."""
        t, pos, vel = np.asarray(t, float), np.asarray(pos, float), np.asarray(vel, float)
        ok = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(vel), axis=1)
        if int(ok.sum()) < 10:
            raise ValueError(f"{int(ok.sum())} usable hover samples (need 10)")
        off = pos[ok] - np.asarray(start, float)[None, :]
        dist = np.linalg.norm(off, axis=1)
        speed = np.linalg.norm(vel[ok], axis=1)
        rms = np.sqrt(np.mean(off**2, axis=0))
        return cls(
            float(np.percentile(dist, QUANTILE)), float(np.percentile(speed, QUANTILE)),
            (float(rms[0]), float(rms[1]), float(rms[2])), float(t[ok][-1] - t[ok][0]),
            int(ok.sum()),
        )  # fmt: skip

    def describe(self) -> str:
        n, e, d = (100 * v for v in self.rms_ned)
        return (f"hovers within {100 * self.distance:.1f} cm and {self.speed:.2f} m/s "
                f"({QUANTILE:g} %; RMS N/E/D {n:.1f} / {e:.1f} / {d:.1f} cm over "
                f"{self.duration_s:.1f} s)")  # fmt: skip


@dataclass(frozen=True)
class GateFit:
    """The gate and deviation bound to fly with: `radius` [m], `speed` [m/s], `max_deviation`
    [m]; `noise` the hover they were fitted to (None: the configuration as it is);
    `widened` the keys made wider; `refusal` why the campaign cannot go on ("" if it can)."""

    radius: float
    speed: float
    max_deviation: float
    noise: HoverNoise | None = None
    widened: tuple[str, ...] = ()
    refusal: str = ""

    def message(self) -> str:
        """One line for the operator."""
        if self.noise is None:
            return f"gate {100 * self.radius:.1f} cm, {self.speed:.2f} m/s as configured"
        head = f"the vehicle {self.noise.describe()}"
        if self.refusal:
            return f"{head}: {self.refusal}"
        if not self.widened:
            return f"{head}: the configured gate fits"
        return (f"{head}: widened {', '.join(self.widened)} to gate {100 * self.radius:.1f} "
                f"cm, {self.speed:.2f} m/s, max_deviation {self.max_deviation:.2f} m")  # fmt: skip


def fit_gate(gate, safety, noise: HoverNoise | None) -> GateFit:
    """The gate of `gate` (`[gate]`: radius, speed, max_radius) and `safety.max_deviation`,
    widened to `noise` (never narrowed); unchanged when `noise` is None."""
    if noise is None:
        return GateFit(gate.radius, gate.speed, safety.max_deviation)
    radius = max(gate.radius, FIT_MARGIN * noise.distance)
    speed = max(gate.speed, FIT_MARGIN * noise.speed)
    dev = max(safety.max_deviation, DEVIATION_MARGIN * noise.distance)
    widened = tuple(k for k, new, old in (
        ("gate.radius", radius, gate.radius), ("gate.speed", speed, gate.speed),
        ("safety.max_deviation", dev, safety.max_deviation),
    ) if new > old)  # fmt: skip
    refusal = ""
    if radius > gate.max_radius:
        refusal = (
            f"it cannot hold the configured gate: it needs {100 * radius:.0f} cm, more than "
            f"gate.max_radius {100 * gate.max_radius:.0f} cm (tune its position control and "
            "EKF2_EVP_NOISE, or raise gate.max_radius)"
        )
    return GateFit(radius, speed, dev, noise, widened, refusal)
