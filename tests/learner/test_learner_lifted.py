import numpy as np
import pytest
from learner_cases import DT, closed_loop, nominal_model
from scipy import signal

from learner import LiftedModel


def test_transfer_function_matches_scipy_zoh_step_with_delay():
    N = 200
    model = LiftedModel.from_transfer_functions([([1.71], [1, 1.8, 1.71], 0.1)], dt=DT, n_samples=N)
    assert model.delays == [2]
    # reference: scipy's own ZOH discretisation simulated with dlsim, input delayed by 2 samples
    sys_d = signal.cont2discrete(signal.tf2ss([1.71], [1, 1.8, 1.71]), DT, method="zoh")
    u = np.ones(N + 1)
    u_delayed = np.concatenate([np.zeros(2), u[:-2]])
    _, y_ref, _ = signal.dlsim(sys_d, u_delayed)
    y = model.predict(u[:N, None])  # y(1..N) for u(0..N-1)
    np.testing.assert_allclose(y[:, 0], y_ref[1 : N + 1, 0], atol=1e-12)
    # one-step shift + 2 samples delay: y(1), y(2) are zero, y(3) is the first non-zero sample
    assert abs(y[0, 0]) < 1e-12 and abs(y[1, 0]) < 1e-12 and y[2, 0] > 1e-3
    assert abs(y[-1, 0] - 1.0) < 1e-3  # unit DC gain


def test_fractional_delay_is_rounded_to_whole_samples():
    m = LiftedModel.from_transfer_functions(
        [closed_loop(delay=0.06), closed_loop(delay=0.08), closed_loop(delay=0.0)],
        dt=DT,
        n_samples=10,
    )
    assert m.delays == [1, 2, 0]


def test_dense_F_predict_and_markov_agree_and_blocks_stay_decoupled():
    N = 60
    model = nominal_model(N)
    rng = np.random.default_rng(0)
    U = rng.normal(size=(N, 3))
    y = model.predict(U)
    assert all(b._F is None for b in model.blocks)  # prediction does not build dense matrices
    F = model.F
    assert F.shape == (3 * N, 3 * N)
    np.testing.assert_allclose((F @ U.reshape(-1)).reshape(N, 3), y, atol=1e-12)
    # decoupled: axis 0 input does not move axis 1 output
    assert np.all(F.reshape(N, 3, N, 3)[:, 1, :, 0] == 0)
    # strictly causal with the one-step shift: block (k, m) is zero for m > k
    F4 = F.reshape(N, 3, N, 3)
    assert np.all(F4[0, :, 1:, :] == 0)
    markov_model = LiftedModel.from_markov(model.markov, dt=DT)
    assert markov_model.blocks is not None and not markov_model.has_state_space
    np.testing.assert_allclose(markov_model.predict(U), y, atol=1e-12)
    np.testing.assert_allclose(markov_model.F, F, atol=1e-14)


def test_ltv_sequences_reproduce_lti_and_time_variation_matters():
    N = 30
    siso = nominal_model(N, 1).blocks[0]
    A, B, C = siso.A, siso.B, siso.C
    ltv = LiftedModel.from_state_space([A] * N, [B] * N, [C] * N, n_samples=N)
    assert ltv.time_varying
    np.testing.assert_allclose(ltv.F, siso.F, atol=1e-14)
    u = np.random.default_rng(1).normal(size=(N, 1))
    np.testing.assert_allclose(ltv.predict(u), siso.predict(u), atol=1e-12)
    # a gain step at k = 10 in C only changes outputs from y(11) on
    Cs = [C * (2.0 if k >= 10 else 1.0) for k in range(N)]
    ltv2 = LiftedModel.from_state_space(A, B, Cs, n_samples=N)
    y1, y2 = siso.predict(u), ltv2.predict(u)
    np.testing.assert_allclose(y2[:10], y1[:10], atol=1e-12)
    np.testing.assert_allclose(y2[10:], 2 * y1[10:], atol=1e-12)
    np.testing.assert_allclose((ltv2.F @ u[:, 0])[:, None], y2, atol=1e-12)


def test_mimo_coupled_state_space():
    A = np.array([[0.9, 0.1], [0.0, 0.8]])
    B = np.array([[1.0, 0.0], [0.5, 1.0]])
    C = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 2.0]])
    N = 20
    m = LiftedModel.from_state_space(A, B, C, n_samples=N, dt=0.1)
    assert (m.nx, m.nu, m.ny) == (2, 2, 3)
    U = np.random.default_rng(2).normal(size=(N, 2))
    x = np.zeros(2)
    y = []
    for k in range(N):
        x = A @ x + B @ U[k]
        y.append(C @ x)
    np.testing.assert_allclose(m.predict(U), np.array(y), atol=1e-12)
    np.testing.assert_allclose((m.F @ U.reshape(-1)).reshape(N, 3), np.array(y), atol=1e-12)


def test_free_response_and_equilibrium():
    N = 200
    model = nominal_model(N)
    x0 = model.equilibrium_state([1.0, -2.0, 0.5])
    # holding the input keeps the output at the equilibrium (unit DC gain)
    y_hold = model.predict(np.tile([1.0, -2.0, 0.5], (N, 1)), x0=x0)
    np.testing.assert_allclose(y_hold, np.tile([1.0, -2.0, 0.5], (N, 1)), atol=1e-9)
    # free response D0 = y(k) = C A^k x0: starts at the held output and decays to zero
    d0 = model.free_response(x0)
    np.testing.assert_allclose(d0[0], [1.0, -2.0, 0.5], atol=1e-9)
    assert np.all(np.abs(d0[-1]) < 1e-3)
    # superposition: predict(U, x0) = predict(U) + free_response(x0)
    U = np.random.default_rng(3).normal(size=(N, 3))
    np.testing.assert_allclose(model.predict(U, x0), model.predict(U) + d0, atol=1e-12)


def test_bad_arguments_raise_value_error_naming_them():
    with pytest.raises(ValueError, match="strictly proper"):
        LiftedModel.from_transfer_functions([([1, 1], [1, 1], 0.0)], dt=DT, n_samples=10)
    with pytest.raises(ValueError, match="delay_s"):
        LiftedModel.from_transfer_functions([([1], [1, 1], -0.1)], dt=DT, n_samples=10)
    with pytest.raises(ValueError, match="dt"):
        LiftedModel.from_transfer_functions([([1], [1, 1], 0.0)], dt=0.0, n_samples=10)
    with pytest.raises(ValueError, match="n_samples"):
        LiftedModel.from_state_space(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), n_samples=0)
    with pytest.raises(ValueError, match="B"):
        LiftedModel.from_state_space(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), n_samples=5)
    with pytest.raises(ValueError, match="A"):
        LiftedModel.from_state_space([np.eye(2)] * 4, np.ones((2, 1)), np.ones((1, 2)), n_samples=5)
    with pytest.raises(ValueError, match="A"):
        LiftedModel.from_state_space(np.array([[np.nan]]), [[1.0]], [[1.0]], n_samples=5)
    m = nominal_model(10)
    with pytest.raises(ValueError, match="U"):
        m.predict(np.zeros((9, 3)))
    with pytest.raises(ValueError, match="x0"):
        m.free_response(np.zeros(2))
    with pytest.raises(ValueError, match="x0"):
        LiftedModel.from_markov(m.markov).free_response(np.zeros(m.nx))


@pytest.mark.parametrize("delay", [0.03, 0.07, 0.12])
def test_exact_fractional_delay_matches_a_fine_continuous_simulation(delay):
    N, fine = 100, 200  # the delay is a whole number of fine steps
    u = np.random.default_rng(4).normal(size=N)
    t_fine = np.arange(N * fine) * DT / fine
    shift = round(delay / (DT / fine))
    u_fine = np.concatenate([np.zeros(shift), np.repeat(u, fine)[:-shift]])
    _, y_fine, _ = signal.lsim(([1.71], [1, 1.8, 1.71]), u_fine, t_fine, interp=False)
    ref = y_fine[fine::fine][: N - 1]  # y(1..N-1) at the sample instants
    exact = LiftedModel.from_transfer_functions(
        [([1.71], [1, 1.8, 1.71], delay)], dt=DT, n_samples=N, fractional_delay="exact"
    )
    rounded = LiftedModel.from_transfer_functions(
        [([1.71], [1, 1.8, 1.71], delay)], dt=DT, n_samples=N
    )
    np.testing.assert_allclose(exact.predict(u[:, None])[:-1, 0], ref, atol=1e-9)
    assert np.max(np.abs(rounded.predict(u[:, None])[:-1, 0] - ref)) > 1e-3
    assert exact.delays == [int(np.ceil(delay / DT))]
