"""The gate fitted to the vehicle's hover (`mission.hover`), in milliseconds."""

from __future__ import annotations

import numpy as np
import pytest

from mission.config import load_config
from mission.hover import DEVIATION_MARGIN, FIT_MARGIN, HoverNoise, fit_gate

CFG = load_config()
START = np.array([0.0, 0.0, -1.5])


def hover(sigma_m: float, speed: float = 0.02, n: int = 500, seed: int = 1) -> HoverNoise:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.02
    pos = START + rng.normal(0.0, sigma_m, (n, 3))
    vel = rng.normal(0.0, speed, (n, 3))
    return HoverNoise.measure(t, pos, vel, START)


def test_the_measure_is_the_hovers_quantile_and_rms() -> None:
    noise = hover(0.04)
    # |N(0, s^2 I_3)| is Maxwell: its 95th percentile is 2.80 s
    assert noise.distance == pytest.approx(2.80 * 0.04, rel=0.1)
    assert np.allclose(noise.rms_ned, 0.04, rtol=0.15)
    assert noise.duration_s == pytest.approx(9.98) and noise.n == 500


def test_a_steady_vehicle_keeps_the_configured_gate() -> None:
    fit = fit_gate(CFG.gate, CFG.safety, hover(0.005, speed=0.005))
    assert (fit.radius, fit.speed) == (CFG.gate.radius, CFG.gate.speed)
    assert fit.max_deviation == CFG.safety.max_deviation
    assert fit.widened == () and fit.refusal == "" and "fits" in fit.message()


def test_a_noisy_vehicle_widens_the_gate_and_the_deviation_never_narrows() -> None:
    noise = hover(0.06, speed=0.05)
    fit = fit_gate(CFG.gate, CFG.safety, noise)
    assert fit.radius == pytest.approx(FIT_MARGIN * noise.distance)
    assert fit.speed == pytest.approx(FIT_MARGIN * noise.speed)
    assert fit.max_deviation == max(CFG.safety.max_deviation, DEVIATION_MARGIN * noise.distance)
    assert fit.widened[:2] == ("gate.radius", "gate.speed") and not fit.refusal
    assert "widened gate.radius" in fit.message()


def test_a_vehicle_that_cannot_hold_the_widest_gate_is_refused_saying_why() -> None:
    fit = fit_gate(CFG.gate, CFG.safety, hover(0.3))
    assert fit.radius > CFG.gate.max_radius
    assert "cannot hold the configured gate" in fit.refusal
    assert "gate.max_radius 50 cm" in fit.message()


def test_no_measure_means_the_configuration_as_it_is() -> None:
    fit = fit_gate(CFG.gate, CFG.safety, None)
    assert (fit.radius, fit.speed, fit.max_deviation) == (
        CFG.gate.radius, CFG.gate.speed, CFG.safety.max_deviation)  # fmt: skip
    with pytest.raises(ValueError, match="usable hover samples"):
        HoverNoise.measure([0.0] * 5, np.zeros((5, 3)), np.zeros((5, 3)), START)
