import numpy as np
import pytest

from learner import IterationKalman, KalmanParams


def _run(params: KalmanParams, zs: list[np.ndarray], N: int, ny: int) -> IterationKalman:
    kf = IterationKalman(N, ny, params)
    for z in zs:
        kf.update(z)
    return kf


def test_scalar_fast_path_matches_full_matrix_path_with_schedule():
    N, ny = 15, 2
    rng = np.random.default_rng(0)
    zs = [rng.normal(size=(N, ny)) for _ in range(6)]
    sched = [1.0, 0.5, 0.1]  # held at 0.1 after the third iteration
    fast = _run(KalmanParams(p0=100.0, sigma=sched, eta=0.01), zs, N, ny)
    full = _run(KalmanParams(p0=100.0, sigma=sched, eta=0.01, full=True), zs, N, ny)
    assert np.ndim(fast.P) == 0  # P stayed p * I
    assert full.P.shape == (N * ny, N * ny)
    np.testing.assert_allclose(fast.D, full.D, atol=1e-12)
    np.testing.assert_allclose(fast.covariance_matrix, full.P, atol=1e-12)
    # hand-computed scalar recursion (eqs. 2.48-2.50)
    p, d = 100.0, np.zeros((N, ny))
    for j, z in enumerate(zs):
        k = p / (p + 0.01)
        d = d + k * (z - d)
        p = (1 - k) * p + sched[min(j, 2)]
    np.testing.assert_allclose(fast.D, d, atol=1e-12)
    assert abs(float(fast.P) - p) < 1e-12


def test_diagonal_scalings_match_full_path_and_callable_schedule():
    N, ny = 8, 3
    rng = np.random.default_rng(1)
    zs = [rng.normal(size=(N, ny)) for _ in range(4)]
    S_E = np.tile([1.0, 2.0, 0.5], (N, 1))  # per-axis scaling (eq. 2.57), as (N, ny)
    S_H = 0.3
    params = dict(p0=5.0, sigma=lambda j: 0.2 / (1 + j), eta=0.05, S_E=S_E, S_H=S_H)
    diag = _run(KalmanParams(**params), zs, N, ny)
    full = _run(KalmanParams(**params, full=True), zs, N, ny)
    assert np.ndim(diag.P) == 1
    np.testing.assert_allclose(diag.D, full.D, atol=1e-12)
    np.testing.assert_allclose(np.diag(full.P).reshape(N, ny), diag.variance, atol=1e-12)
    # a full scaling matrix selects the general path
    M = np.eye(N * ny) + 0.1 * np.diag(np.ones(N * ny - 1), 1)
    kf = _run(KalmanParams(p0=5.0, sigma=0.1, eta=0.05, S_E=M), zs, N, ny)
    assert kf.full and kf.P.shape == (N * ny, N * ny)
    assert np.allclose(kf.P, kf.P.T)


def test_eta_zero_trusts_the_measurement_and_large_eta_ignores_it():
    N, ny = 5, 1
    z = np.arange(N, dtype=float)[:, None]
    kf = IterationKalman(N, ny, KalmanParams(p0=100.0, sigma=0.1, eta=0.0))
    np.testing.assert_allclose(kf.update(z), z)  # K = I (eq. 2.44)
    kf = IterationKalman(N, ny, KalmanParams(p0=1e-9, sigma=0.0, eta=1e3))
    assert np.max(np.abs(kf.update(z))) < 1e-9  # K ~ 0 (eq. 2.45)


def test_state_round_trip_and_bad_arguments():
    kf = IterationKalman(4, 2, KalmanParams())
    kf.update(np.ones((4, 2)))
    state = kf.state_dict()
    kf2 = IterationKalman(4, 2, KalmanParams())
    kf2.load_state_dict(state)
    z = np.full((4, 2), 2.0)
    np.testing.assert_allclose(kf.update(z), kf2.update(z))
    for bad in (dict(p0=-1.0), dict(sigma=-0.1), dict(eta=-1e-3), dict(sigma=[0.1, -0.1])):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=name):
            kf = IterationKalman(4, 2, KalmanParams(**bad))
            kf.update(z)
            kf.update(z)
    with pytest.raises(ValueError, match="sigma"):
        IterationKalman(4, 2, KalmanParams(sigma=lambda j: -1.0))
    with pytest.raises(ValueError, match="z"):
        IterationKalman(4, 2, KalmanParams()).update(np.full((4, 2), np.nan))
    with pytest.raises(ValueError, match="S_E"):
        IterationKalman(4, 2, KalmanParams(S_E=np.ones(3)))


def test_full_matrix_path_with_non_commuting_P_and_H_follows_eqs_2_48_to_2_50():
    # P and H that do not commute: a gain applied transposed ((P + H)^-1 P instead of
    # P (P + H)^-1) gives different numbers here (with P = p I it would not)
    N, ny = 6, 2
    n = N * ny
    rng = np.random.default_rng(2)
    S_H = np.eye(n) + 0.3 * rng.normal(size=(n, n))
    S_E = np.eye(n) + 0.2 * rng.normal(size=(n, n))
    kf = IterationKalman(N, ny, KalmanParams(p0=1.0, sigma=0.05, eta=0.2, S_E=S_E, S_H=S_H))
    L = rng.normal(size=(n, n))
    P, D = L @ L.T + 0.5 * np.eye(n), rng.normal(size=n)
    kf.load_state_dict({"D_hat": D.reshape(N, ny), "P": P, "j": np.array(0)})
    H, Sigma = 0.2 * S_H @ S_H.T, 0.05 * S_E @ S_E.T
    assert np.max(np.abs(P @ H - H @ P)) > 0.1
    for _ in range(3):
        z = rng.normal(size=n)
        K = P @ np.linalg.inv(P + H)  # eq. 2.48
        assert np.max(np.abs(K - np.linalg.inv(P + H) @ P)) > 0.05  # the transposed gain
        D = D + K @ (z - D)  # eq. 2.49
        P = (np.eye(n) - K) @ P + Sigma  # eq. 2.50
        kf.update(z.reshape(N, ny))
        np.testing.assert_allclose(kf.D.reshape(n), D, atol=1e-10)
        np.testing.assert_allclose(kf.P, 0.5 * (P + P.T), atol=1e-10)
