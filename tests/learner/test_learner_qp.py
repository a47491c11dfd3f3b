import numpy as np
import pytest
from dense_reference import dense_qp, kkt_certificate, solve_reference
from learner_cases import DT, figure_eight, nominal_model

from learner import InputConstraints, InputQP, LearnerError, LiftedModel, Weights
from learner.qp import constraint_violation

TOL = 1e-6  # constraint satisfaction, solver tolerance


def _closed_form(F, c, U_ref, U_nom, we, wdu, wu, wv):
    """Unconstrained minimiser of eq. 2.60 with diagonal W (weights as (N, n) arrays)."""
    we2, wdu2, wu2, wv2 = (np.asarray(w, float).reshape(-1) ** 2 for w in (we, wdu, wu, wv))
    H = F.T @ (we2[:, None] * F) + np.diag(wdu2 + wu2 + wv2)
    g = -F.T @ (we2 * c.reshape(-1)) + wdu2 * U_ref.reshape(-1) + wv2 * U_nom.reshape(-1)
    return np.linalg.solve(H, g).reshape(U_ref.shape)


def _problem(N=120, seed=0):
    rng = np.random.default_rng(seed)
    Yd = figure_eight(N)
    c = -Yd + 0.05 * rng.normal(size=Yd.shape)
    return Yd, c


def test_unconstrained_matches_closed_form_with_per_sample_weights_squared():
    N = 100
    model = nominal_model(N)
    Yd, c = _problem(N)
    rng = np.random.default_rng(5)
    we = rng.uniform(0.0, 2.0, size=(N, 3))  # per-sample W_e (entries > 1: squares matter)
    w = Weights(e=we, du=[0.6, 0.3, 1.5], u=0.1, v=0.2)
    U_nom = Yd + 0.01
    U = InputQP(model, w).solve(c, Yd, U_nom)
    ref = _closed_form(
        model.F,
        c,
        Yd,
        U_nom,
        we,
        np.tile([0.6, 0.3, 1.5], (N, 1)),
        np.full((N, 3), 0.1),
        np.full((N, 3), 0.2),
    )
    np.testing.assert_allclose(U, ref, atol=1e-7)


def test_equality_constraints_only_match_the_kkt_closed_form():
    N = 80
    model = nominal_model(N)
    Yd, c = _problem(N)
    cons = InputConstraints(first="keep", last=[0.1, np.nan, -0.2])
    U = InputQP(model, Weights(e=1.0, du=0.6), cons).solve(c, Yd, Yd)
    F = model.F
    n = 3 * N
    H = F.T @ F + 0.36 * np.eye(n)
    g = -F.T @ c.reshape(-1) + 0.36 * Yd.reshape(-1)
    rows = [0, 1, 2, (N - 1) * 3 + 0, (N - 1) * 3 + 2]
    vals = [Yd[0, 0], Yd[0, 1], Yd[0, 2], 0.1, -0.2]
    E = np.zeros((len(rows), n))
    E[np.arange(len(rows)), rows] = 1.0
    K = np.block([[H, E.T], [E, np.zeros((len(rows), len(rows)))]])
    ref = np.linalg.solve(K, np.concatenate([g, vals]))[:n].reshape(N, 3)
    np.testing.assert_allclose(U, ref, atol=1e-9)


def test_w_v_pulls_to_u_nom_and_w_u_pulls_to_zero():
    # the V term uses W~_v as eq. 2.65 does (the unnumbered expansion of J^(V) writes W~_u)
    N = 60
    model = nominal_model(N, 1)
    Yd, c = _problem(N)
    Yd, c = Yd[:, :1], c[:, :1]
    U_nom = np.full((N, 1), 0.7)
    U_v = InputQP(model, Weights(e=1.0, du=0.0, u=0.0, v=1e3)).solve(c, Yd, U_nom)
    np.testing.assert_allclose(U_v, U_nom, atol=1e-3)
    U_u = InputQP(model, Weights(e=1.0, du=0.0, u=1e3, v=0.0)).solve(c, Yd, U_nom)
    np.testing.assert_allclose(U_u, 0.0, atol=1e-3)


@pytest.mark.parametrize("constrained", [False, True])
def test_sparse_and_dense_formulations_agree(constrained):
    N = 150
    model = nominal_model(N)
    Yd, c = _problem(N)
    c = 3 * c  # large errors so that the constraints bind
    cons = (
        InputConstraints(u_abs=[1.2, 4.0, 4.0], du_dt=6.0, d2u_dt2=20.0, first="keep", last=0.0)
        if constrained
        else None
    )
    w = Weights(e=1.0, du=0.6)
    Us = InputQP(model, w, cons, formulation="sparse").solve(c, Yd, Yd)
    Ud = InputQP(model, w, cons, formulation="dense").solve(c, Yd, Yd)
    markov = LiftedModel.from_markov(model.markov, dt=DT)  # no state space: dense path only
    Um = InputQP(markov, w, cons).solve(c, Yd, Yd)
    if constrained:
        np.testing.assert_allclose(Us, Ud, atol=1e-5)
        np.testing.assert_allclose(Um, Ud, atol=1e-5)
        for U in (Us, Ud, Um):
            assert max(constraint_violation(U, cons, DT, Yd).values()) < TOL
    else:
        np.testing.assert_allclose(Us, Ud, atol=1e-8)
        np.testing.assert_allclose(Um, Ud, atol=1e-8)


def test_state_variable_form_matches_output_form_and_coupled_mimo():
    N = 80
    siso = nominal_model(N, 1).blocks[0]
    ltv = LiftedModel.from_state_space([siso.A] * N, siso.B, siso.C, n_samples=N, dt=DT)
    Yd, c = _problem(N)
    Yd, c = Yd[:, :1], c[:, :1]
    cons = InputConstraints(u_abs=0.5, du_dt=3.0)
    U_out = InputQP(siso, Weights(), cons).solve(c, Yd, Yd)  # difference-equation form
    U_state = InputQP(ltv, Weights(), cons).solve(c, Yd, Yd)  # states as variables
    np.testing.assert_allclose(U_out, U_state, atol=1e-5)
    # coupled MIMO state space: sparse (states) vs dense
    A = np.array([[0.9, 0.1], [0.0, 0.8]])
    B = np.array([[0.1, 0.0], [0.05, 0.1]])
    C = np.array([[1.0, 0.0], [0.0, 1.0]])
    m = LiftedModel.from_state_space(A, B, C, n_samples=N, dt=DT)
    rng = np.random.default_rng(3)
    c2 = rng.normal(size=(N, 2))
    U_ref = np.zeros((N, 2))
    Us = InputQP(m, Weights(du=0.3), formulation="sparse").solve(c2, U_ref, U_ref)
    Ud = InputQP(m, Weights(du=0.3), formulation="dense").solve(c2, U_ref, U_ref)
    np.testing.assert_allclose(Us, Ud, atol=1e-7)


def test_every_constraint_holds_where_the_unconstrained_optimum_violates_it():
    N = 200
    model = nominal_model(N)
    Yd, c = _problem(N)
    c = 4 * c + 0.5  # demands big, fast input moves
    w = Weights(e=1.0, du=0.1)
    cons = InputConstraints(
        u_abs=[1.0, 1.5, np.inf],
        du_dt=[2.0, 4.0, 1.0],
        d2u_dt2=[10.0, 20.0, 5.0],
        first=[0.0, np.nan, 0.0],
        last="keep",
    )
    free = InputQP(model, w).solve(c, Yd, Yd)
    viol_free = constraint_violation(free, cons, DT, Yd)
    assert all(viol_free[k] > 1e-2 for k in ("u_abs", "du_dt", "d2u_dt2", "first"))
    U = InputQP(model, w, cons).solve(c, Yd, Yd)
    viol = constraint_violation(U, cons, DT, Yd)
    assert max(viol.values()) < TOL, viol
    assert np.all(np.isfinite(U))
    # the bounds bind (the result is not merely conservative)
    assert np.max(np.abs(U[:, 0])) > 1.0 - 1e-3
    assert np.max(np.abs(np.diff(U[:, 2]))) > 1.0 * DT * (1 - 1e-3)
    assert U[0, 0] == 0.0 and U[0, 2] == 0.0
    np.testing.assert_array_equal(U[-1], Yd[-1])  # "keep" holds the current input's last sample


def test_an_input_at_rest_past_its_ends_bounds_its_end_steps_like_second_differences():
    """rest = True: u(-1) = u(0) and u(N) = u(N-1), so |u(1) - u(0)| and |u(N-1) - u(N-2)|
    stay within d2u_dt2 dt^2 (a stream that starts and ends at rest turns them into its
    accelerations there); without it the end steps are only first differences."""
    N = 160
    model = nominal_model(N)
    Yd, c = _problem(N, seed=4)
    c = 4 * c + 0.5
    w = Weights(e=1.0, du=0.1)
    d2 = 10.0
    ends = {}
    for rest in (False, True):
        cons = InputConstraints(d2u_dt2=d2, du_dt=4.0, first=0.0, last="keep", rest=rest)
        U = InputQP(model, w, cons).solve(c, Yd, Yd)
        viol = constraint_violation(U, cons, DT, Yd)
        assert max(viol.values()) < TOL, viol
        ends[rest] = np.abs(np.concatenate([U[1] - U[0], U[-1] - U[-2]])).max() / DT**2
    assert ends[False] > 1.5 * d2  # the end steps exceed the bound when nothing holds them
    assert ends[True] <= d2 * (1 + 1e-6)
    # and the check of a result counts the end steps once rest is asked for
    U_free = InputQP(model, w, InputConstraints(d2u_dt2=d2, first=0.0)).solve(c, Yd, Yd)
    rest = InputConstraints(d2u_dt2=d2, first=0.0, rest=True)
    assert constraint_violation(U_free, rest, DT)["d2u_dt2"] > 0.5 * d2 * DT**2


def test_obviously_infeasible_constraints_name_the_constraint():
    N = 50
    model = nominal_model(N)
    Yd, c = _problem(N)
    qp = InputQP(model, Weights(), InputConstraints(u_abs=1.0, first=[0.0, 2.0, 0.0]))
    with pytest.raises(LearnerError, match=r"'first'.*'u_abs'") as info:
        qp.solve(c, Yd, Yd)
    assert info.value.constraint == "first"
    assert isinstance(info.value, ValueError)
    qp = InputQP(model, Weights(), InputConstraints(u_abs=5.0, du_dt=0.1, first=0.0, last=3.0))
    with pytest.raises(LearnerError, match="du_dt") as info:
        qp.solve(c, Yd, Yd)
    assert info.value.constraint == "du_dt"
    keep = InputQP(model, Weights(), InputConstraints(u_abs=0.1, last="keep"))
    with pytest.raises(LearnerError, match="'last'"):
        keep.solve(c, np.full((N, 3), 0.5), Yd)


def test_bad_weights_and_constraints_raise_value_error_naming_them():
    model = nominal_model(20)
    for kwargs, name in (
        (dict(e=-1.0), "weights.e"),
        (dict(du=[0.1, -0.2, 0.1]), "weights.du"),
        (dict(u=np.nan), "weights.u"),
        (dict(v=np.ones((3, 3))), "weights.v"),
    ):
        with pytest.raises(ValueError, match=name):
            InputQP(model, Weights(**kwargs))
    for kwargs, name in (
        (dict(u_abs=-1.0), "u_abs"),
        (dict(du_dt=[1.0, 2.0]), "du_dt"),
        (dict(d2u_dt2=np.nan), "d2u_dt2"),
        (dict(dt=0.1, du_dt=1.0), "dt"),
        (dict(first="start"), "first"),
        (dict(last=np.inf), "last"),
    ):
        with pytest.raises(ValueError, match=name):
            InputQP(model, Weights(), InputConstraints(**kwargs))
    qp = InputQP(model, Weights())
    with pytest.raises(ValueError, match="c"):
        qp.solve(np.full((20, 3), np.nan), np.zeros((20, 3)), np.zeros((20, 3)))


def test_singular_equality_system_still_gives_the_least_error():
    # no input weights and a delayed model: the last inputs move no output, the KKT matrix of
    # the equality-only problem is singular; the minimum error is still found
    N = 60
    model = nominal_model(N, 1)
    Yd, c = _problem(N)
    Yd, c = Yd[:, :1], c[:, :1]
    U = InputQP(model, Weights(e=1.0, du=0.0)).solve(c, Yd, Yd)
    assert np.all(np.isfinite(U))
    F = model.F
    best = np.linalg.lstsq(F, -c[:, 0], rcond=None)[0]
    cost = np.sum((F @ U[:, 0] + c[:, 0]) ** 2)
    assert cost <= np.sum((F @ best + c[:, 0]) ** 2) + 1e-6


def test_sparse_and_dense_agree_for_an_exact_fractional_delay_model():
    N = 90
    model = LiftedModel.from_transfer_functions(
        [([1.71], [1, 1.8, 1.71], 0.07)] * 2, dt=DT, n_samples=N, fractional_delay="exact"
    )
    Yd, c = _problem(N)
    Yd, c = Yd[:, :2], c[:, :2]
    Us = InputQP(model, Weights(), formulation="sparse").solve(c, Yd, Yd)
    Ud = InputQP(model, Weights(), formulation="dense").solve(c, Yd, Yd)
    np.testing.assert_allclose(Us, Ud, atol=1e-8)


def test_solver_failure_raises_learner_error_with_the_reason():
    # one interior-point iteration: neither Solved nor a passing KKT check, so no input
    N = 50
    model = nominal_model(N)
    Yd, c = _problem(N)
    qp = InputQP(model, Weights(), InputConstraints(u_abs=0.3), solver_settings={"max_iter": 1})
    with pytest.raises(LearnerError, match=r"status MaxIterations.*KKT check does not pass") as e:
        qp.solve(c, Yd, Yd)
    assert e.value.details["status"] == "MaxIterations" and e.value.details["iterations"] == 1
    assert max(e.value.details[k] for k in ("stationarity", "feasibility")) > 1e-9


# ------------------------------------------------------------------ against the dense reference
REL_COST, ABS_U = 1e-6, 1e-5  # relative cost [-], input [m]


def _check_against_reference(model, w, cons, c, U_ref, U_nom, U):
    """The shipped answer ``U`` against the dense QP built here from ``F`` and np.diff rows and
    solved by quadprog: cost, input and the KKT certificate. Returns the binding rows."""
    N, nu = U.shape
    sq = lambda v, n: np.broadcast_to(np.asarray(v, float), (N, n)) ** 2  # noqa: E731
    b = {
        k: np.broadcast_to(np.asarray(v, float), (nu,))
        for k, v in vars(cons).items()
        if k != "dt" and v is not None and not isinstance(v, str)
    }
    first = U_ref[0] if isinstance(cons.first, str) else b.get("first", np.full(nu, np.nan))
    last = U_ref[-1] if isinstance(cons.last, str) else b.get("last", np.full(nu, np.nan))
    inf = np.full(nu, np.inf)
    qp = dense_qp(
        model.F, c, U_ref, U_nom, sq(w.e, model.ny), sq(w.du, nu), sq(w.u, nu), sq(w.v, nu),
        b.get("u_abs", inf), b.get("du_dt", inf) * DT, b.get("d2u_dt2", inf) * DT**2,
        first, last, np.broadcast_to(np.asarray(w.acc, float), (nu,)) ** 2, DT,
    )  # fmt: skip
    u_ref = solve_reference(qp)
    cert_ref = kkt_certificate(qp, u_ref)
    assert cert_ref["stationarity"] < 1e-7 and cert_ref["feasibility"] < 1e-8, cert_ref
    cert = kkt_certificate(qp, U)
    assert cert["stationarity"] < 1e-7, cert
    assert cert["feasibility"] < 1e-9, cert
    assert cert["min_multiplier"] >= 0.0 and cert["complementarity"] < 1e-9, cert
    J, J_ref = qp.cost(U), qp.cost(u_ref)
    assert J_ref + REL_COST * abs(J_ref) >= J, (J, J_ref)
    assert abs(J - J_ref) <= REL_COST * abs(J_ref), (J, J_ref)
    assert np.max(np.abs(U.reshape(-1) - u_ref)) <= ABS_U
    return cert["binding"]


def _random_case(rng, N, nu):
    w = Weights(
        e=rng.uniform(0.5, 2.0, (N, nu)),
        du=rng.uniform(0.1, 1.0, nu),
        u=rng.choice([0.0, 0.05]),
        v=rng.choice([0.0, 0.1]),
        acc=rng.choice([0.0, 0.01, 0.05]),
    )
    cons = InputConstraints(
        u_abs=rng.choice([rng.uniform(0.4, 1.5), np.inf], nu),
        du_dt=rng.uniform(0.5, 3.0, nu),
        d2u_dt2=rng.choice([rng.uniform(1.0, 10.0), np.inf], nu),
        first=rng.choice([0.0, np.nan], nu),
        last=rng.choice(["keep", None]),
    )
    return w, cons


@pytest.mark.parametrize("seed", range(6))
def test_random_problems_match_the_dense_reference_over_sequential_updates(seed):
    # one InputQP reused for several updates on drifting data, as in a campaign
    rng = np.random.default_rng(seed)
    N = 90
    model = nominal_model(N)
    Yd = figure_eight(N)
    w, cons = _random_case(rng, N, 3)
    qp = InputQP(model, w, cons)
    c = 2.0 * (-Yd + 0.1 * rng.normal(size=Yd.shape))
    U_ref, U_nom = Yd.copy(), Yd + 0.05 * rng.normal(size=Yd.shape)
    binding = 0
    for _ in range(3):
        c = c * rng.uniform(0.9, 1.1) + 0.02 * rng.normal(size=c.shape)
        U = qp.solve(c, U_ref, U_nom)
        binding += _check_against_reference(model, w, cons, c, U_ref, U_nom, U)
        U_ref = U
    assert binding > 0


@pytest.mark.parametrize("formulation", ["sparse", "dense"])
@pytest.mark.parametrize("acc", [0.0, 0.03])
def test_binding_campaign_matches_the_dense_reference(formulation, acc):
    # the gcs set-up: U(0) and U(N-1) pinned, a second-difference bound that binds over tens
    # of samples and a first-difference bound over a few; K-ILC-like drifting offsets; with
    # and without the feed-forward preset's acceleration weight
    N = 120
    model = nominal_model(N)
    Yd = 1.5 * figure_eight(N)
    rng = np.random.default_rng(11)
    w = Weights(e=1.0, du=0.1, acc=acc)
    cons = InputConstraints(u_abs=4.0, du_dt=2.0, d2u_dt2=1.0, first=Yd[0], last=Yd[-1])
    qp = InputQP(model, w, cons, formulation=formulation)
    U = Yd.copy()
    c = -Yd - 0.05
    for j in range(3):
        c = c + 0.01 * rng.normal(size=c.shape)
        U_next = qp.solve(c, U, Yd)
        binding = _check_against_reference(model, w, cons, c, U, Yd, U_next)
        assert binding >= 10, (j, binding)
        U = U_next


def test_pinned_steps_bind_where_the_second_difference_bound_does_not_imply_them():
    # U(0) = U(N-1) = 0 and an offset that wants +1 m: the steps bind at full du near both
    # ends, while mid-series steps are implied by the d2 bound and the pins (and may be left
    # out of the QP); the answer must still be the optimum of the whole constraint set
    N = 60
    model = nominal_model(N, n_axes=1)
    w = Weights(e=1.0, du=0.1)
    cons = InputConstraints(u_abs=4.0, du_dt=0.8, d2u_dt2=1.0, first=0.0, last=0.0)
    qp = InputQP(model, w, cons)
    rng = np.random.default_rng(5)
    U_ref = np.zeros((N, 1))
    for _ in range(2):
        c = -1.0 + 0.05 * rng.normal(size=(N, 1))
        U = qp.solve(c, U_ref, U_ref)
        _check_against_reference(model, w, cons, c, U_ref, U_ref, U)
        steps = np.abs(np.diff(U, axis=0))
        assert np.all(steps[:5] >= 0.8 * DT - 1e-7) and np.all(steps[-5:] >= 0.8 * DT - 1e-7)
        U_ref = U


def test_coupled_mimo_state_form_matches_the_dense_reference():
    # a coupled 2x2 state space: the sparse QP keeps the states as variables
    N = 70
    A = np.array([[0.9, 0.1], [0.0, 0.8]])
    B = np.array([[0.1, 0.0], [0.05, 0.1]])
    model = LiftedModel.from_state_space(A, B, np.eye(2), n_samples=N, dt=DT)
    rng = np.random.default_rng(4)
    w = Weights(e=[1.0, 2.0], du=0.3, v=0.1)
    cons = InputConstraints(u_abs=[0.6, 0.8], du_dt=[2.0, 1.0], first=0.0)
    qp = InputQP(model, w, cons)
    assert qp.formulation == "sparse" and len(qp.parts) == 1
    U_ref = np.zeros((N, 2))
    for _ in range(2):
        c = rng.normal(size=(N, 2))
        U = qp.solve(c, U_ref, U_ref)
        assert _check_against_reference(model, w, cons, c, U_ref, U_ref, U) > 0
        U_ref = U


@pytest.mark.parametrize("formulation", ["sparse", "dense"])
def test_the_acceleration_weight_damps_the_fast_part_of_the_change(formulation):
    """W_a weights D2 (U - U_j) / dt^2: an offset with a slow and a fast part is followed
    slowly as before and fast far less; a huge W_a leaves only a straight-line change."""
    N = 200
    model = nominal_model(N)
    t = np.arange(N) * DT
    slow = 0.05 * np.sin(2 * np.pi * 0.1 * t)  # 0.1 Hz, 5 cm
    fast = 0.01 * np.sin(2 * np.pi * 2.0 * t)  # 2 Hz, 1 cm
    U_ref = np.zeros((N, 3))
    c = -np.column_stack([slow + fast] * 3)

    def change(acc):
        return InputQP(model, Weights(e=1.0, du=0.1, acc=acc), formulation=formulation).solve(
            c, U_ref, U_ref
        )[:, 0]

    def part(x, f):  # amplitude of the f [Hz] component of x
        return 2 * abs(np.exp(-2j * np.pi * f * t) @ x) / N

    d0, d1 = change(0.0), change(0.03)
    assert part(d1, 0.1) > 0.9 * part(d0, 0.1) > 0.04  # the slow part is followed as before
    assert part(d1, 2.0) < 0.3 * part(d0, 2.0)  # the fast part far less
    big = change(1e3)
    line = np.polyval(np.polyfit(t, big, 1), t)
    assert np.max(np.abs(big - line)) < 1e-3 * np.max(np.abs(d0))
    with pytest.raises(ValueError, match=r"weights\.acc"):
        InputQP(model, Weights(acc=[0.1, 0.1]))
    with pytest.raises(ValueError, match=r"weights\.acc"):
        InputQP(model, Weights(acc=-1.0))
