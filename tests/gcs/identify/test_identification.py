"""learner.identification on synthetic data from known transfer functions (fast)."""

import numpy as np
import pytest

from learner import identification as idf

DT = 0.01


def _step_doublet(t: np.ndarray, amp: float = 1.0) -> np.ndarray:
    return amp * ((t >= 1.0).astype(float) - 2.0 * (t >= 6.0) + (t >= 11.0))


def _second(k: float, wn: float, zeta: float) -> tuple[list[float], list[float]]:
    return [k * wn**2], [1.0, 2.0 * zeta * wn, wn**2]


def test_second_order_plus_delay_recovered_within_a_few_percent() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 15.0, DT)
    u = 0.4 + _step_doublet(t)
    num, den = _second(0.97, 1.4, 0.65)
    y = 2.0 + idf.simulate(num, den, 0.13, t, u - u[0]) + rng.normal(0.0, 0.005, t.size)
    fit = idf.fit_axis(t, u, y)
    assert fit.structure == "second"
    assert fit.params["K"] == pytest.approx(0.97, rel=0.02)
    assert fit.params["wn"] == pytest.approx(1.4, rel=0.03)
    assert fit.params["zeta"] == pytest.approx(0.65, rel=0.03)
    assert fit.delay == pytest.approx(0.13, abs=0.01)
    assert fit.offsets[0] == pytest.approx(2.0, abs=0.01)
    assert fit.den[0] == 1.0 and len(fit.den) == 3 and len(fit.num) == 1
    assert fit.num[0] == pytest.approx(0.97 * 1.4**2, rel=0.04)
    assert fit.vaf > 99.0 and fit.nrmse < 0.05
    # The fitted model reproduces the noise-free response.
    clean = 2.0 + idf.simulate(num, den, 0.13, t, u - u[0])
    assert np.max(np.abs(idf.predict(fit, t, u, y0=2.0) - clean)) < 0.02


def test_several_segments_share_gain_shape_and_delay() -> None:
    rng = np.random.default_rng(2)
    num, den = _second(1.0, 2.5, 0.8)
    ts, us, ys = [], [], []
    for amp, y0 in ((0.5, 0.0), (-0.8, 0.5), (1.0, -0.3)):
        t = np.arange(0.0, 5.0, DT)
        u = y0 + amp * (t >= 0.5)
        ts.append(t)
        us.append(u)
        ys.append(y0 + idf.simulate(num, den, 0.08, t, u - u[0]) + rng.normal(0, 0.003, t.size))
    fit = idf.fit_axis(ts, us, ys, delay_max=0.3)
    assert fit.params["wn"] == pytest.approx(2.5, rel=0.03)
    assert fit.params["zeta"] == pytest.approx(0.8, rel=0.03)
    assert fit.delay == pytest.approx(0.08, abs=0.01)
    assert np.allclose(fit.offsets, [0.0, 0.5, -0.3], atol=0.01)
    assert fit.n_samples == 3 * ts[0].size


def test_first_order_plus_delay() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 10.0, DT)
    u = (t >= 1.0).astype(float) - (t >= 5.5)
    y = idf.simulate([1.2], [0.6, 1.0], 0.2, t, u) + rng.normal(0.0, 0.004, t.size)
    fit = idf.fit_axis(t, u, y, structure="first")
    assert fit.params["tau"] == pytest.approx(0.6, rel=0.03)
    assert fit.params["K"] == pytest.approx(1.2, rel=0.02)
    assert fit.delay == pytest.approx(0.2, abs=0.01)
    # num/den normalised to a monic denominator: K/tau / (s + 1/tau).
    assert fit.den == pytest.approx((1.0, 1.0 / 0.6), rel=0.03)
    assert fit.vaf > 99.0


def test_structure_choice_matters_on_an_oscillatory_plant() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 15.0, DT)
    u = _step_doublet(t)
    num, den = _second(1.0, 2.0, 0.3)
    y = idf.simulate(num, den, 0.05, t, u) + rng.normal(0.0, 0.005, t.size)
    first = idf.fit_axis(t, u, y, structure="first")
    second = idf.fit_axis(t, u, y, structure="second")
    assert second.nrmse < 0.5 * first.nrmse
    assert second.vaf > first.vaf


def test_third_order_option_fits_a_lagged_second_order_plant() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 10.0, DT)
    u = (t >= 1.0).astype(float) - (t >= 5.5)
    wn, zeta, tau = 2.0, 0.6, 0.3
    den = np.polymul([tau, 1.0], [1.0, 2 * zeta * wn, wn**2])
    y = idf.simulate([wn**2], den, 0.05, t, u) + rng.normal(0.0, 0.003, t.size)
    second = idf.fit_axis(t, u, y, structure="second", delay_max=0.3)
    third = idf.fit_axis(t, u, y, structure="third", delay_max=0.3)
    assert len(third.den) == 4 and len(third.num) == 2
    assert third.nrmse < second.nrmse
    assert third.vaf > 99.5
    assert third.params["K"] == pytest.approx(1.0, rel=0.03)


def test_metrics_are_textbook_values() -> None:
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert idf.nrmse(y, y) == 0.0
    assert idf.vaf(y, y) == 100.0
    assert idf.nrmse(y, np.full(4, y.mean())) == pytest.approx(1.0)
    assert idf.vaf(y, y + 5.0) == pytest.approx(100.0)  # a constant offset costs no variance
    assert idf.vaf(y, np.zeros(4)) == pytest.approx(0.0)


def test_simulate_matches_scipy_lsim() -> None:
    from scipy import signal

    t = np.arange(0.0, 5.0, DT)
    u = np.sin(2.0 * t) + (t > 1.0)
    num, den = _second(1.0, 3.0, 0.5)
    _, y_ref, _ = signal.lsim((num, den), u - u[0], t)
    assert np.max(np.abs(idf.simulate(num, den, 0.0, t, u - u[0]) - y_ref)) < 1e-6


def test_uniform_resample() -> None:
    t = np.array([0.0, 0.011, 0.019, 0.032, 0.04])
    t_u, x_u = idf.uniform_resample(t, 2.0 * t, 0.01)
    assert np.allclose(t_u, [0.0, 0.01, 0.02, 0.03, 0.04])
    assert np.allclose(x_u, 2.0 * t_u)
    with pytest.raises(ValueError, match="max_gap"):
        idf.uniform_resample(np.array([0.0, 0.01, 0.5]), np.zeros(3), 0.01, max_gap=0.1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"structure": "fourth"}, "structure"),
        ({"delay_max": -0.1}, "delay_max"),
        ({"delay_step": 0.0}, "delay_step"),
    ],
)
def test_bad_options_raise(kwargs: dict, match: str) -> None:
    t = np.arange(0.0, 2.0, DT)
    u = (t > 0.5).astype(float)
    with pytest.raises(ValueError, match=match):
        idf.fit_axis(t, u, u, **kwargs)


def test_bad_data_raise() -> None:
    t = np.arange(0.0, 2.0, DT)
    u = (t > 0.5).astype(float)
    with pytest.raises(ValueError, match="u has no excitation"):
        idf.fit_axis(t, np.zeros_like(t), u)
    with pytest.raises(ValueError, match="y must have the shape"):
        idf.fit_axis(t, u, u[:-1])
    bad = u.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="y must be finite"):
        idf.fit_axis(t, u, bad)
    jitter = t.copy()
    jitter[10] += 0.004
    with pytest.raises(ValueError, match="uniformly spaced"):
        idf.fit_axis(jitter, u, u)
    with pytest.raises(ValueError, match="at least 10 samples"):
        idf.fit_axis(t[:5], u[:5], u[:5])
    with pytest.raises(ValueError, match="same number of segments"):
        idf.fit_axis([t, t], [u], [u, u])
    with pytest.raises(ValueError, match="same sampling interval"):
        t2 = np.arange(0.0, 2.0, 0.02)
        idf.fit_axis([t, t2], [u, (t2 > 0.5) * 1.0], [u, (t2 > 0.5) * 1.0])
    with pytest.raises(ValueError, match="den"):
        idf.simulate([1.0], [0.0, 1.0], 0.0, t, u)
    with pytest.raises(ValueError, match="delay"):
        idf.simulate([1.0], [1.0, 1.0], -1.0, t, u)
