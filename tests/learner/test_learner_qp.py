import numpy as np
import pytest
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
    # guards the fix of eq. 2.65: the V term uses W_v (the reference wrote W_u there)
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
        # the constrained optimum is met to solver tolerance in cost; inputs agree to ~1e-5 m
        np.testing.assert_allclose(Us, Ud, atol=1e-4)
        np.testing.assert_allclose(Um, Ud, atol=1e-4)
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
    np.testing.assert_allclose(U_out, U_state, atol=1e-4)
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


def test_solver_failure_raises_learner_error():
    N = 50
    model = nominal_model(N)
    Yd, c = _problem(N)
    qp = InputQP(
        model,
        Weights(),
        InputConstraints(u_abs=0.3),
        solver_settings={"max_iter": 1},
        active_set_rounds=0,  # straight to Clarabel when a bound binds
    )
    with pytest.raises(LearnerError, match="solver"):
        qp.solve(c, Yd, Yd)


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


def test_singular_equality_system_falls_back_to_the_interior_point_solver():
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


def test_active_set_of_the_last_optimum_is_verified_and_reused():
    N = 150
    model = nominal_model(N)
    Yd, c = _problem(N)
    c = 4 * c + 0.5
    w = Weights(e=1.0, du=0.3)
    cons = InputConstraints(u_abs=[1.0, 1.5, 4.0], du_dt=[2.0, 4.0, 1.0], d2u_dt2=10.0)
    # reference: a fresh interior-point solve to tight tolerances
    tight = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=500)

    def reference(c_):
        return InputQP(model, w, cons, solver_settings=tight).solve(c_, Yd, Yd)

    def cost(U, c_):
        return np.sum((model.predict(U) + c_) ** 2) + 0.09 * np.sum((U - Yd) ** 2)

    qp = InputQP(model, w, cons)
    qp.solve(c, Yd, Yd)
    assert all(p.last_path != "equality" for _, p in qp.parts)  # the bounds bind
    U_ip = InputQP(model, w, cons, active_set_rounds=0).solve(c, Yd, Yd)
    # same data: the rows active at the last optimum, checked by the KKT conditions, give the
    # optimum in a round or two without a new factorisation - closer to it than the
    # default-tolerance interior point
    U2 = qp.solve(c, Yd, Yd)
    for _, p in qp.parts:
        assert p.last_path == "active_set", p.last_stats
        assert p.last_stats["active_set_rounds"] <= 3, p.last_stats
        assert p.last_stats["factorizations"] == 0, p.last_stats
    np.testing.assert_allclose(U2, reference(c), atol=1e-6)
    assert cost(U2, c) <= cost(U_ip, c)
    assert max(constraint_violation(U2, cons, DT).values()) < TOL
    # changed data: active-set steps correct the guess or the interior point takes over; either
    # way the optimum (in cost to 1e-7 relative; a default-tolerance interior point lies up to
    # ~1 mm from the vertex in U)
    for c_new in (c * 1.02, -c):
        U = qp.solve(c_new, Yd, Yd)
        ref = reference(c_new)
        assert cost(U, c_new) <= cost(ref, c_new) * (1 + 1e-7)
        np.testing.assert_allclose(U, ref, atol=2e-3)
        assert max(constraint_violation(U, cons, DT).values()) < TOL


def _both_sides(part, rows) -> bool:
    """Whether ``rows`` hold both sides of a two-sided bound (its "+" and "-" row blocks)."""
    for (_, _, r0, r1), (_, _, s0, _) in zip(part.labels[::2], part.labels[1::2], strict=True):
        plus = rows[(rows >= r0) & (rows < r1)] - r0
        minus = rows[(rows >= s0) & (rows < s0 + r1 - r0)] - s0
        if np.intersect1d(plus, minus).size:
            return True
    return False


def test_interior_point_active_rows_are_the_tight_ones_when_bounds_barely_bind():
    # bounds 0.1 % inside the unconstrained peak: tiny multipliers. Marking rows by a threshold
    # relative to max(z) took hundreds of slack rows (both sides of each bound) as "active",
    # and the KKT system of that guess took seconds to factorise at N = 3000
    N = 300
    model = nominal_model(N)
    Yd, c = _problem(N)
    w = Weights(e=1.0, du=0.3)
    peak = np.max(np.abs(InputQP(model, w).solve(c, Yd, Yd)), axis=0)
    cons = InputConstraints(u_abs=0.999 * peak)
    ip = InputQP(model, w, cons, active_set_rounds=0)  # Clarabel whenever a bound binds
    U_ip = ip.solve(c, Yd, Yd)
    exact = InputQP(model, w, cons)  # active-set rounds from the equality optimum
    U_ex = exact.solve(c, Yd, Yd)
    for (axes, p_ip), (_, p_ex) in zip(ip.parts, exact.parts, strict=True):
        assert p_ip.last_path == "interior_point"
        assert p_ex.last_path == "active_set" and p_ex.last_stats["active_set_rounds"] <= 3
        assert p_ex.last_stats["factorizations"] == 1  # the equality KKT matrix only
        rows = p_ip.active_rows
        slack = p_ip.h - p_ip.G @ U_ip[:, axes[0]]
        assert np.all(slack[rows] <= 1e-3), slack[rows]  # tight to interior-point accuracy
        assert rows.size <= 2 * p_ex.active_rows.size + 2, (rows.size, p_ex.active_rows.size)
        assert not _both_sides(p_ip, rows)
        certified = p_ex.active_rows
        np.testing.assert_allclose(
            p_ex.G[certified] @ U_ex[:, axes[0]], p_ex.h[certified], atol=1e-9
        )
    assert max(constraint_violation(U_ex, cons, DT).values()) < 1e-9
    np.testing.assert_allclose(U_ex, U_ip, atol=2e-3)  # interior point: ~1 mm off the vertex


def test_active_set_results_are_optimal_on_random_problems():
    # random bounds (some free axes), pinned ends on some axes, drifting data: every input the
    # active-set rounds return is certified optimal, so no worse in cost than a tight
    # interior-point solve, and meets every row to 1e-9
    N = 80
    model = nominal_model(N)
    Yd = figure_eight(N)
    tight = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=500)
    n_active = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        w = Weights(e=1.0, du=rng.uniform(0.05, 1.0))
        cons = InputConstraints(
            u_abs=rng.uniform(0.3, 2.0, 3),
            du_dt=rng.uniform(0.5, 5.0, 3),
            d2u_dt2=rng.choice([rng.uniform(0.5, 10.0), np.inf], 3),
            first=rng.choice([0.0, np.nan], 3),
            last=rng.choice([0.0, np.nan], 3),
        )
        qp = InputQP(model, w, cons)
        ref = InputQP(model, w, cons, solver_settings=tight, active_set_rounds=0)
        c = 2.0 * (-Yd + 0.1 * rng.normal(size=Yd.shape))
        for _ in range(3):
            c = c * rng.uniform(0.9, 1.1) + 0.02 * rng.normal(size=c.shape)
            U, U_ref = qp.solve(c, Yd, Yd), ref.solve(c, Yd, Yd)
            for axes, part in qp.parts:
                if part.last_path != "active_set":
                    continue
                n_active += 1
                i = axes[0]
                F = model.axis_F(i)
                cost = [
                    np.sum((F @ u + c[:, i]) ** 2) + w.du**2 * np.sum((u - Yd[:, i]) ** 2)
                    for u in (U[:, i], U_ref[:, i])
                ]
                assert cost[0] <= cost[1] * (1 + 1e-9) + 1e-12, cost
            assert max(constraint_violation(U, cons, DT).values()) < 1e-9
    assert n_active >= 10, n_active
