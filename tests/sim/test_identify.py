"""The closed-loop step fit reproduces the simulated response (the GCS's default model)."""

import numpy as np

from tools.sim.identify import _model, fit_step_model, step_response


def test_fit_recovers_a_known_model():
    t = np.arange(1, 2501) * 0.004
    y = _model(np.array([2.0, 0.6, 0.12]), t)
    m = fit_step_model(t, y)
    assert abs(m.wn - 2.0) < 1e-3 and abs(m.zeta - 0.6) < 1e-3 and abs(m.delay - 0.12) < 1e-3
    assert m.num == (m.wn**2,) and m.den[1] == 2 * m.zeta * m.wn


def test_second_order_plus_delay_fits_the_north_axis():
    t, y = step_response(None, axis=0, size=0.5, duration=12.0)
    m = fit_step_model(t, y, "N")
    assert m.rms < 0.01  # within 1 % of the step everywhere on average
    assert 0.8 < m.wn < 2.5 and 0.3 < m.zeta < 1.0 and 0.05 < m.delay < 0.3
