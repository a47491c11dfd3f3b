"""The iteration-varying sigma_j schedule: fast early learning, lower converged noise level."""

import itertools

import numpy as np
import pytest

from gcs.study.spec import STUDY_DEFAULTS, StudyError, study_options
from learner import KalmanILC, KalmanParams, LiftedModel, Weights
from learner.metrics import position_error
from mission.config import ConfigError, load_config
from mission.learning import sigma_schedule


def _campaign(sigma, n_iter=20, seed=0):
    """K-ILC on a mismatched LTI loop learning from noisy measurements; e_pos per iteration of
    the true output (the noise the learned input copies shows, the sensor noise itself not)."""
    N, dt = 120, 0.05
    model = LiftedModel.from_transfer_functions([([1.7], [1, 1.5, 1.7], 0.1)], dt=dt, n_samples=N)
    plant = LiftedModel.from_transfer_functions([([2.0], [1, 1.2, 2.0], 0.15)], dt=dt, n_samples=N)
    t = np.arange(1, N + 1) * dt
    yd = np.sin(1.5 * t)[:, None] * (1 - np.exp(-t))[:, None]
    d = 0.05 * np.cos(0.7 * t)[:, None]  # repetitive disturbance
    ilc = KalmanILC(
        model, yd, weights=Weights(e=1.0, du=0.1), kalman=KalmanParams(100, sigma, 0.01)
    )
    rng = np.random.default_rng(seed)
    U, e = ilc.initial_input(), []
    for _ in range(n_iter):
        Y_true = plant.predict(U) + d
        e.append(position_error(Y_true, yd))  # what the input achieves, without sensor noise
        U = ilc.update(U, Y_true + rng.normal(0.0, 0.01, (N, 1)))
    return np.array(e)


def test_schedule_learns_as_fast_and_converges_lower():
    lcfg = load_config().learner  # the shipped default: the exponential schedule
    f = sigma_schedule(lcfg)
    sched = [f(j) for j in range(25)]
    assert sched[0] == pytest.approx(0.1) and sched[-1] == pytest.approx(lcfg.sigma_final, 1e-3)
    assert all(a >= b for a, b in itertools.pairwise(sched))

    def mean_curve(schedule):
        return np.mean([_campaign(schedule, seed=s) for s in range(3)], axis=0)

    const, varying = mean_curve(0.1), mean_curve(f)
    # sigma_j enters P_{j+1}, so the two first differ in the gain of update 2: e_pos_3 on
    early = slice(3, 6)
    assert np.any(varying[early] != const[early])
    assert varying[early].mean() < 1.2 * const[early].mean()  # early learning as fast
    assert varying[-8:].mean() < 0.85 * const[-8:].mean()  # converged noise level lower
    # the early criterion tells a schedule that drops too soon: the final sigma from the
    # start, or a decay 10x faster than the shipped one, learn too slowly
    lo = lcfg.sigma_final
    for too_soon in (lo, lambda j: lo + (0.1 - lo) * (lcfg.sigma_decay / 10) ** j):
        assert mean_curve(too_soon)[early].mean() > 1.2 * const[early].mean()


def test_constant_schedule_and_option_checks():
    assert sigma_schedule(load_config(None, {"learner.sigma_schedule": "constant"}).learner) == 0.1
    assert sigma_schedule(load_config(None, {"learner.preset": "reference"}).learner) == 0.1
    with pytest.raises(ConfigError, match=r"learner\.sigma_decay"):
        load_config(None, {"learner.sigma_decay": 1.5})
    with pytest.raises(ConfigError, match=r"learner\.sigma_schedule"):
        load_config(None, {"learner.sigma_schedule": "linear"})
    with pytest.raises(StudyError, match=r"study\.bogus"):
        study_options({"bogus": 1})
    assert set(STUDY_DEFAULTS) >= {"iterations", "initial_offset", "pretrain_omega"}
    opts = study_options({"bias_wind": 1, "gust": 2.0, "gust_s": 0.3})
    assert (opts["bias_wind"], opts["gust"], opts["gust_s"]) == (1.0, 2.0, 0.3)
    with pytest.raises(StudyError, match=r"study\.gust"):
        study_options({"gust": -1.0})
