import io

import numpy as np
import pytest
from learner_cases import (
    DT,
    figure_eight,
    mismatched_plant,
    nominal_model,
    repetitive_disturbance,
)

from learner import (
    InputConstraints,
    KalmanILC,
    KalmanParams,
    LearnerError,
    PTypeILC,
    QuadraticILC,
    Weights,
)
from learner.metrics import position_error
from learner.qp import constraint_violation

# Table 3.1
REFERENCE_WEIGHTS = Weights(e=1.0, du=0.6)
REFERENCE_KALMAN = KalmanParams(p0=100.0, sigma=0.1, eta=0.01)
REFERENCE_CONSTRAINTS = InputConstraints(u_abs=4.0, du_dt=25.0, d2u_dt2=20.0)


def _campaign(ilc, plant, Yd, dist, sigma_noise, n_iter, seed, constraints=None):
    rng = np.random.default_rng(seed)
    U = ilc.initial_input()
    inputs, errors = [U], []
    for _ in range(n_iter):
        Y = plant.predict(U) + dist + rng.normal(0.0, sigma_noise, Y_shape(Yd))
        errors.append(position_error(Y, Yd))
        U = ilc.update(U, Y)
        inputs.append(U)
    return inputs, np.array(errors)


def Y_shape(Yd):
    return Yd.shape


def test_kilc_with_eta_to_zero_gives_the_qilc_input():
    N = 160
    model, plant = nominal_model(N), mismatched_plant(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    kw = dict(weights=REFERENCE_WEIGHTS, constraints=REFERENCE_CONSTRAINTS)
    for eta in (0.0, 1e-12):
        k = KalmanILC(model, Yd, kalman=KalmanParams(p0=100.0, sigma=0.1, eta=eta), **kw)
        q = QuadraticILC(model, Yd, **kw)
        Uk, _ = _campaign(k, plant, Yd, dist, 0.005, 5, seed=7)
        Uq, _ = _campaign(q, plant, Yd, dist, 0.005, 5, seed=7)
        for a, b in zip(Uk, Uq, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
    # and with a real measurement-noise model the two differ
    k = KalmanILC(model, Yd, kalman=KalmanParams(p0=1.0, sigma=0.01, eta=0.1), **kw)
    Uk, _ = _campaign(k, plant, Yd, dist, 0.005, 3, seed=7)
    assert np.max(np.abs(Uk[-1] - Uq[3])) > 1e-3


def test_kilc_reference_parameters_learn_a_mismatched_plant_to_the_noise_floor():
    N = 260
    model, plant = nominal_model(N), mismatched_plant(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    sigma_noise = 0.005
    ilc = KalmanILC(
        model,
        Yd,
        weights=REFERENCE_WEIGHTS,
        kalman=REFERENCE_KALMAN,
        constraints=REFERENCE_CONSTRAINTS,
    )
    inputs, e = _campaign(ilc, plant, Yd, dist, sigma_noise, 20, seed=11)
    floor = sigma_noise * 2.0 * np.sqrt(2.0 / np.pi)  # E|n| for 3D white noise (chi, 3 dof)
    ratio = e / e[0]
    assert ratio[: 6 + 1].min() <= 0.05, ratio
    # falls every iteration until it reaches (twice) the noise floor ...
    j_floor = int(np.argmax(e <= 2.0 * floor))
    assert e[j_floor] <= 2.0 * floor, e / floor
    assert np.all(np.diff(e[: j_floor + 1]) < 0), e / floor
    # ... and stays there for the remaining iterations
    assert j_floor <= 14 and np.all(e[j_floor:] <= 2.5 * floor), e / floor
    # every input ever returned meets every constraint and is finite
    for U in inputs:
        assert np.all(np.isfinite(U))
        assert max(constraint_violation(U, REFERENCE_CONSTRAINTS, DT).values()) < 1e-6
    assert ilc.iteration == 20
    assert ilc.covariance.shape == (N, 3) and np.all(ilc.covariance > 0)


def test_ptype_with_q_filter_learns_and_is_zero_phase():
    N = 260
    model, plant = nominal_model(N), mismatched_plant(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    ilc = PTypeILC(model, Yd, gain=0.5, cutoff_hz=0.5)
    assert list(ilc.shift) == [int(np.argmax(np.abs(model.markov[:, 0, 0])))] * 3
    _, e = _campaign(ilc, plant, Yd, dist, 0.0, 12, seed=0)
    assert e[-1] < 0.1 * e[0]
    # the Q-filter is zero-phase: a slow sine passes with no shift of its peak
    t = np.arange(N) * DT
    ilc0 = PTypeILC(model, np.zeros((N, 3)), gain=0.0, cutoff_hz=0.5)
    U = np.column_stack([np.sin(2 * np.pi * 0.1 * t)] * 3)
    Uf = ilc0.update(U, np.zeros((N, 3)))
    mid = slice(40, N - 40)
    assert np.argmax(Uf[mid, 0]) == np.argmax(U[mid, 0])
    np.testing.assert_allclose(Uf[mid], U[mid], atol=2e-2)
    # ... and removes fast content
    noisy = U + 0.1 * np.sin(2 * np.pi * 5.0 * t)[:, None]
    assert np.max(np.abs(ilc0.update(noisy, np.zeros((N, 3)))[mid] - U[mid])) < 0.02


def test_ptype_projects_onto_constraints():
    N = 100
    model = nominal_model(N)
    Yd = 3 * figure_eight(N)
    cons = InputConstraints(u_abs=0.8, du_dt=2.0, first="keep")
    ilc = PTypeILC(model, Yd, gain=2.0, constraints=cons)
    U0 = ilc.initial_input()
    assert max(constraint_violation(U0, cons, DT).values()) < 1e-6
    U1 = ilc.update(U0, np.zeros((N, 3)))
    assert max(constraint_violation(U1, cons, DT, U0).values()) < 1e-6


def test_predicted_output_matches_a_perfectly_modelled_trial():
    N = 120
    model = nominal_model(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    for ilc in (
        KalmanILC(model, Yd, kalman=KalmanParams(p0=100.0, sigma=0.1, eta=0.0)),
        QuadraticILC(model, Yd),
    ):
        U = ilc.initial_input()
        for _ in range(2):
            U = ilc.update(U, model.predict(U) + dist)
        np.testing.assert_allclose(ilc.predicted_output(U), model.predict(U) + dist, atol=1e-9)


def _starts(model, n):
    """n start states (nx,): the model held at offsets of a few cm, then kicked (a gust)."""
    rng = np.random.default_rng(4)
    out = []
    for _ in range(n):
        x = model.equilibrium_state(rng.uniform(-0.05, 0.05, model.nu))
        out.append(x + rng.normal(0.0, 0.02, model.nx))
    return out


def test_start_state_correction_predicts_the_plant_from_any_start():
    # the plant is the model plus a repetitive disturbance; every trial starts elsewhere. With
    # a prior that is right for the first start, the prediction from any start is the plant's
    # output from it, whatever the Kalman gains
    N = 120
    model = nominal_model(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    starts = _starts(model, 5)

    def plant(U, x0):
        return model.predict(U, x0=x0) + dist

    d0 = model.predict(Yd) - Yd + dist + model.free_response(starts[0])  # z of trial 0
    ilc = KalmanILC(model, Yd, weights=Weights(e=1.0, du=1e-3), kalman=REFERENCE_KALMAN, d0=d0)
    U = ilc.initial_input()
    for x0 in starts[:4]:
        U = ilc.update(U, plant(U, x0), x0=x0)
    x_next = starts[4]
    np.testing.assert_allclose(ilc.predicted_output(U, x0=x_next), plant(U, x_next), atol=1e-9)
    # the starts behind the estimate are in it: ignoring the coming one's is off
    assert np.max(np.abs(ilc.predicted_output(U) - plant(U, x_next))) > 1e-3
    # and the input for that start flies it closer to the path than the planned one
    U_x = ilc.input_for_start(x_next)
    e_x, e_plan = (position_error(plant(V, x_next), Yd) for V in (U_x, U))
    assert e_x < 0.2 * e_plan, (e_x, e_plan)


@pytest.mark.parametrize("make", ["kilc", "qilc"])
def test_a_repeating_start_is_corrected_by_nothing(make):
    # a constant bias: every trial starts at the same offset state; its effect repeats, so it
    # belongs to the disturbance, and the learner flies exactly as without the correction
    N = 100
    model, plant = nominal_model(N), mismatched_plant(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    offset = np.array([0.04, -0.03, 0.02])  # held 4 / 3 / 2 cm off the start point
    x_bias, x_plant = model.equilibrium_state(offset), plant.equilibrium_state(offset)
    cls = KalmanILC if make == "kilc" else QuadraticILC
    a, b = (cls(model, Yd, constraints=REFERENCE_CONSTRAINTS) for _ in range(2))
    U = V = a.initial_input()
    for _ in range(3):
        Y = plant.predict(U, x0=x_plant) + dist
        U, V = a.update(U, Y, x0=x_bias), b.update(V, Y)
        np.testing.assert_allclose(a.start_correction(x_bias), 0.0, atol=1e-12)
        np.testing.assert_allclose(a.input_for_start(x_bias), U, atol=1e-6)
    np.testing.assert_allclose(U, V, atol=1e-9)
    np.testing.assert_allclose(a.disturbance, b.disturbance, atol=1e-9)


def test_start_response_survives_a_state_dict_round_trip():
    N = 80
    model = nominal_model(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    a, b = (KalmanILC(model, Yd) for _ in range(2))
    U = a.initial_input()
    assert a.input_for_start(np.zeros(model.nx)) is None  # nothing learned: nothing to correct
    starts = _starts(model, 3)
    for x0 in starts[:2]:
        U = a.update(U, model.predict(U, x0=x0) + dist, x0=x0)
    b.load_state_dict(a.state_dict())
    assert b.n_starts == 2
    np.testing.assert_allclose(b.input_for_start(starts[2]), a.input_for_start(starts[2]))
    Y = model.predict(U, x0=starts[2]) + dist
    b.update(U, Y, x0=starts[2])
    a.update(U, Y, x0=starts[2])
    np.testing.assert_allclose(b.start_response, a.start_response, atol=1e-12)


@pytest.mark.parametrize("make", ["kilc", "qilc", "ptype"])
def test_state_dict_round_trip_resumes_identically(make):
    N = 80
    model, plant = nominal_model(N), mismatched_plant(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)

    def new():
        if make == "kilc":
            return KalmanILC(model, Yd, constraints=REFERENCE_CONSTRAINTS)
        if make == "qilc":
            return QuadraticILC(model, Yd, constraints=REFERENCE_CONSTRAINTS)
        return PTypeILC(model, Yd, gain=0.5, cutoff_hz=1.0)

    ilc = new()
    inputs, _ = _campaign(ilc, plant, Yd, dist, 0.005, 3, seed=3)
    buf = io.BytesIO()
    np.savez(buf, **ilc.state_dict())
    buf.seek(0)
    restored = new()
    with np.load(buf, allow_pickle=False) as data:
        restored.load_state_dict(dict(data))
    assert restored.iteration == ilc.iteration == 3
    np.testing.assert_array_equal(restored.last_input, inputs[-1])
    np.testing.assert_array_equal(restored.disturbance, ilc.disturbance)
    np.testing.assert_array_equal(restored.covariance, ilc.covariance)
    U = inputs[-1]
    Y = plant.predict(U) + dist
    np.testing.assert_allclose(restored.predicted_output(U), ilc.predicted_output(U), atol=0)
    # a fresh solver vs one reused across iterations: equal to solver tolerance
    np.testing.assert_allclose(restored.update(U, Y), ilc.update(U, Y), atol=1e-6, rtol=0)
    other = QuadraticILC(model, Yd) if make != "qilc" else KalmanILC(model, Yd)
    with pytest.raises(ValueError, match="algorithm"):
        other.load_state_dict(ilc.state_dict())


def test_bad_measurements_and_parameters_raise_value_errors_naming_them():
    N = 40
    model = nominal_model(N)
    Yd = figure_eight(N)
    ilc = KalmanILC(model, Yd)
    U = ilc.initial_input()
    Y = model.predict(U)
    bad_Y = Y.copy()
    bad_Y[5, 1] = np.nan
    with pytest.raises(ValueError, match="Y"):
        ilc.update(U, bad_Y)
    bad_Y[5, 1] = np.inf
    with pytest.raises(ValueError, match="Y"):
        ilc.update(U, bad_Y)
    with pytest.raises(ValueError, match="U"):
        ilc.update(U[:-1], Y)
    with pytest.raises(ValueError, match="Y"):
        ilc.update(U, Y[:, :2])
    with pytest.raises(ValueError, match="x0"):
        ilc.update(U, Y, x0=np.zeros(3))
    assert ilc.iteration == 0
    for kwargs, name in (
        (dict(weights=Weights(e=-1.0)), "weights.e"),
        (dict(weights=Weights(du=-0.6)), "weights.du"),
        (dict(kalman=KalmanParams(p0=-1.0)), "p0"),
        (dict(kalman=KalmanParams(sigma=-0.1)), "sigma"),
        (dict(kalman=KalmanParams(eta=-0.01)), "eta"),
        (dict(constraints=InputConstraints(u_abs=-4.0)), "u_abs"),
        (dict(u_nom=np.zeros((N, 2))), "u_nom"),
        (dict(initial="zero"), "initial"),
    ):
        with pytest.raises(ValueError, match=name):
            KalmanILC(model, Yd, **kwargs)
    with pytest.raises(ValueError, match="y_desired"):
        KalmanILC(model, np.full((N, 3), np.nan))
    with pytest.raises(ValueError, match="model"):
        KalmanILC("not a model", Yd)
    with pytest.raises(ValueError, match="gain"):
        PTypeILC(model, Yd, gain=-1.0)
    with pytest.raises(ValueError, match="cutoff_hz"):
        PTypeILC(model, Yd, cutoff_hz=50.0)
    with pytest.raises(ValueError, match="shift"):
        PTypeILC(model, Yd, shift=-2)


def test_failed_update_keeps_the_learner_unchanged():
    N = 40
    model = nominal_model(N)
    Yd = figure_eight(N)
    ilc = KalmanILC(model, Yd, constraints=InputConstraints(u_abs=1.0, first=[0.0, 0.0, 0.0]))
    U = ilc.initial_input()
    U1 = ilc.update(U, model.predict(U) + 0.01)
    state = ilc.state_dict()
    ilc_bad = KalmanILC(model, Yd, constraints=InputConstraints(u_abs=1.0, first=[0.0, 3.0, 0.0]))
    ilc_bad.load_state_dict(state)
    with pytest.raises(LearnerError, match="first"):
        ilc_bad.update(U1, model.predict(U1))
    after = ilc_bad.state_dict()
    for key, value in state.items():
        np.testing.assert_array_equal(after[key], value)


def test_binding_constraints_hold_over_a_campaign():
    N = 200
    model, plant = nominal_model(N), mismatched_plant(N)
    Yd, dist = 2.0 * figure_eight(N), repetitive_disturbance(N)
    cons = InputConstraints(u_abs=1.1, du_dt=0.9, d2u_dt2=2.0, first="keep", last="keep")
    ilc = KalmanILC(model, Yd, weights=REFERENCE_WEIGHTS, kalman=REFERENCE_KALMAN, constraints=cons)
    rng = np.random.default_rng(5)
    U = ilc.initial_input()
    e = []
    for _ in range(8):
        Y = plant.predict(U) + dist + rng.normal(0.0, 0.005, Yd.shape)
        e.append(position_error(Y, Yd))
        U_next = ilc.update(U, Y)
        assert max(constraint_violation(U_next, cons, DT, U).values()) < 1e-6
        U = U_next
    # the bounds bind (the path is faster than du_dt allows) and learning still reduces the
    # error within what the bounds allow
    assert np.max(np.abs(np.diff(U, axis=0))) > 0.9 * DT * (1 - 1e-6)
    assert np.all(np.diff(e) < 0), e


def test_sequential_updates_equal_a_fresh_learner_and_keep_the_bounds():
    # the gcs set-up: pinned first/last samples, bounds that bind over a few samples. The
    # campaign's learner (solver set up once, then updated) gives the answer a fresh learner
    # loaded from the same state gives, and every answer meets the bounds
    N = 400
    model, plant = nominal_model(N), mismatched_plant(N)
    Yd, dist = figure_eight(N), repetitive_disturbance(N)
    cons = InputConstraints(u_abs=4.0, du_dt=25.0, d2u_dt2=1.0, first=0.0, last=0.0)
    kw = dict(
        weights=Weights(e=1.0, du=0.1),
        kalman=KalmanParams(p0=100.0, sigma=[0.1, 0.05, 0.025, 0.0125, 0.006], eta=0.01),
        constraints=cons,
    )
    ilc = KalmanILC(model, Yd, **kw)
    rng = np.random.default_rng(5)
    U = ilc.initial_input()
    binding = 0
    for _ in range(5):
        Y = plant.predict(U) + dist + rng.normal(0.0, 0.005, Yd.shape)
        state = ilc.state_dict()
        U_next = ilc.update(U, Y)
        fresh = KalmanILC(model, Yd, **kw)
        fresh.load_state_dict(state)
        # both are interior-point answers, each within the QP's 1e-5 m of the exact optimum
        np.testing.assert_allclose(U_next, fresh.update(U, Y), atol=1e-5)
        assert max(constraint_violation(U_next, cons, DT, U).values()) < 1e-9
        d2 = np.abs(np.diff(U_next, n=2, axis=0))
        binding += int(np.count_nonzero(d2 >= DT**2 * (1.0 - 1e-6)))
        U = U_next
    assert binding >= 10, binding  # the bounds do bind
