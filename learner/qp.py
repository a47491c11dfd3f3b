"""Constrained input-update QP of norm-optimal ILC (eqs. 2.58-2.66, 2.72-2.82), solved by Clarabel.

Cost (eq. 2.60 with p = a = 2), for the predicted next-trial error ``E_hat(U) = F U + c``::

    J(U) = |W_e E_hat(U)|^2 + |W_du (U - U_j)|^2 + |W_u U|^2 + |W_v (U - U_nom)|^2

K-ILC uses ``c = D_hat - F U_nom`` (so ``E_hat = F V + D_hat``, eq. 2.61), Q-ILC
``c = E_j - F U_j`` (eq. 2.83). The ``W`` are the weighting matrices of eq. 2.60 - diagonal here:
scalars, per axis ``(n_axes,)`` or per sample ``(N, n_axes)`` - so the cost uses their squares
``W~ = W^T W`` (eqs. 2.63-2.65). Note: the reference writes ``W~_u`` in the expansion of
``J^(V)`` and in eq. 2.65 where ``W~_v`` is meant; here the ``V`` term uses ``W~_v``.

Constraints (each optional, each per axis; ``inf`` disables an axis): ``|u(k)| <= u_abs``;
``|u(k+1) - u(k)| <= du_dt dt`` (forward differences, k = 0..N-2); ``|u(k+2) - 2u(k+1) + u(k)| <=
d2u_dt2 dt^2`` (k = 0..N-3); equalities ``u(0) = first``, ``u(N-1) = last``. The reference's
backward differences at the last samples (2.77, 2.80, the ``Z_{N-2}``, ``Z_{N-1}`` rows of 2.81)
repeat forward-difference rows already present, so they are not added twice.

Formulations: ``"sparse"`` (needs a state space) keeps model variables beside U with the model
as equality rows - the output samples and the difference equation for low-order SISO axes, the
states ``x(1..N)`` with ``x(k+1) = A(k) x(k) + B(k) u(k)`` otherwise - so the KKT system is banded
and the cost grows about linearly in N; ``"dense"`` uses the dense lifted ``F`` (Markov models).
Decoupled per-axis models with diagonal weights separate into one QP per axis.

Solution, per part (``_AxisQP.solve``):

1. The equality-constrained optimum from a sparse LU factorisation of its KKT matrix ``K0``
   (COLAMD order, cached while the equality rows stay the same); when it meets every bound it
   is the constrained optimum too.
2. Otherwise dual active-set rounds on a growing set ``S`` of candidate rows, first the rows
   active at the last optimum plus the rows step 1 violates: the QP restricted to ``S`` is
   solved exactly through its dual - a nonnegative least-squares problem of size ``|S|`` on
   the Schur complement of the cached ``K0`` factor (one LU solve per row ever in ``S``,
   cached across iterations; no new factorisation) - and the rows its solution violates join
   ``S``. A result is accepted only with a KKT certificate (every row met, rows with positive
   multipliers held, every multiplier >= 0), so it is the exact optimum. The rounds stop (see
   ``_dual_active_set``) after ``active_set_rounds``, when ``S`` stops growing, or when it
   grows past what pays against step 3.
3. Failing that, Clarabel solves the whole QP (its setup reused while the structure is
   unchanged); its active rows - multiplier above slack, one side per bound - seed step 2 of
   the next iteration.

Steps 1-2 cost a few sparse triangular solves and small dense ones: far less than one
interior-point solve when tens of rows bind, as in a campaign whose bounds bind near the pinned
ends. (Formerly primal-dual rounds factorised a KKT matrix with the held rows, and the rows
were marked from Clarabel's multipliers by a threshold relative to their maximum: with barely
binding bounds nearly every row, both sides of each bound, was held, SuperLU's pivoting filled
the factor ~350x, and one sequential update took a minute at N = 3136 x 3. Primal-dual rounds -
drop negative multipliers, add violated rows - also oscillate on these rows once tens bind; the
dual rounds only add rows, and each solves its restricted problem exactly.) The result is
checked against every constraint and is never non-finite. ``_AxisQP.last_path`` tells which
way each part went, ``_AxisQP.last_stats`` counts the work (rounds, factorisations, LU solves,
fill of the factor).

Feasibility: these constraint sets are feasible exactly when ``first`` and ``last`` lie inside
``u_abs`` and ``|last - first| <= (N - 1) du_dt dt`` (the straight line between them then meets
every bound), so those checks run before solving and name the constraint that fails.
"""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np
from scipy import linalg, optimize, signal, sparse
from scipy.sparse import linalg as splinalg

from learner.checks import as_finite, broadcast_weight
from learner.errors import LearnerError
from learner.lifted import LiftedModel

MAX_ACTIVE_SET_ROUNDS = 30
"""Default cap on the dual active-set rounds of one solve before the interior-point solver
takes over (a round costs a small dense solve and a few sparse triangular solves)."""


@dataclass(frozen=True)
class Weights:
    """Diagonal ``W`` matrices of eq. 2.60 (scalar, ``(n_axes,)`` or ``(N, n_axes)``, >= 0).

    ``e``: next-trial error ``W_e``; ``du``: change from the current input ``W_du``; ``u``: input
    ``W_u``; ``v``: deviation from the nominal input ``W_v``. Defaults are Table 3.1's.
    """

    e: Any = 1.0
    du: Any = 0.6
    u: Any = 0.0
    v: Any = 0.0


@dataclass(frozen=True)
class InputConstraints:
    """Hard input constraints (Table 2.3); every field optional (``None`` = off).

    ``u_abs``: bound on ``|u|`` in the input's units (m for position setpoints).
    ``du_dt``: bound on the first discrete derivative [units/s]. ``d2u_dt2``: on the second
    [units/s^2]. Each a scalar or per axis ``(nu,)``; ``inf`` leaves an axis free.
    ``dt``: sample time [s] for the derivatives (default: the model's ``dt``).
    ``first`` / ``last``: equality on ``u(0)`` / ``u(N-1)``: values (scalar or ``(nu,)``, NaN
    leaves an axis free), or ``"keep"`` (also ``True``) to hold the current input's sample.
    Reference values (Table 3.1): ``u_abs=4, du_dt=25, d2u_dt2=20``.
    """

    u_abs: Any = None
    du_dt: Any = None
    d2u_dt2: Any = None
    dt: float | None = None
    first: Any = None
    last: Any = None


@dataclass
class _Bounds:
    """Constraints resolved per axis: bounds (nu,) with inf = none, equalities (nu,) NaN = free."""

    u_abs: np.ndarray
    du: np.ndarray  # per-sample first difference bound = du_dt * dt
    d2: np.ndarray  # per-sample second difference bound = d2u_dt2 * dt^2
    first: np.ndarray | str
    last: np.ndarray | str

    def axis(self, i: int) -> _Bounds:
        def pick(v):
            return v if isinstance(v, str) else v[i : i + 1]

        return _Bounds(
            self.u_abs[i : i + 1],
            self.du[i : i + 1],
            self.d2[i : i + 1],
            pick(self.first),
            pick(self.last),
        )


def _per_axis_bound(name: str, value: Any, nu: int) -> np.ndarray:
    if value is None:
        return np.full(nu, np.inf)
    arr = np.asarray(value, dtype=float)
    if np.any(np.isnan(arr)):
        raise ValueError(f"constraints.{name}: NaN (use inf to leave an axis free)")
    if np.any(arr < 0):
        raise ValueError(f"constraints.{name}: must be >= 0, got {arr}")
    if arr.ndim == 0:
        return np.full(nu, float(arr))
    if arr.shape != (nu,):
        raise ValueError(f"constraints.{name}: expected a scalar or ({nu},), got shape {arr.shape}")
    return arr.copy()


def _per_axis_equality(name: str, value: Any, nu: int) -> np.ndarray | str:
    if value is None or value is False:
        return np.full(nu, np.nan)
    if value is True or (isinstance(value, str) and value == "keep"):
        return "keep"
    if isinstance(value, str):
        raise ValueError(f"constraints.{name}: expected values, None or 'keep', got {value!r}")
    arr = np.asarray(value, dtype=float)
    if np.any(np.isinf(arr)):
        raise ValueError(f"constraints.{name}: inf is not a valid value (use NaN for a free axis)")
    if arr.ndim == 0:
        return np.full(nu, float(arr))
    if arr.shape != (nu,):
        raise ValueError(f"constraints.{name}: expected a scalar or ({nu},), got shape {arr.shape}")
    return arr.copy()


def resolve_constraints(
    constraints: InputConstraints | None, nu: int, model_dt: float | None
) -> _Bounds:
    """Check ``constraints`` and resolve them per axis (raises ValueError naming the field)."""
    c = constraints or InputConstraints()
    if not isinstance(c, InputConstraints):
        raise ValueError(f"constraints: expected InputConstraints, got {type(c).__name__}")
    u_abs = _per_axis_bound("u_abs", c.u_abs, nu)
    du_dt = _per_axis_bound("du_dt", c.du_dt, nu)
    d2 = _per_axis_bound("d2u_dt2", c.d2u_dt2, nu)
    dt = c.dt if c.dt is not None else model_dt
    if dt is not None:
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"constraints.dt: must be > 0, got {c.dt}")
        if c.dt is not None and model_dt is not None and abs(dt - model_dt) > 1e-9 * model_dt:
            raise ValueError(f"constraints.dt: {dt} differs from the model's dt {model_dt}")
    needs_dt = np.any(np.isfinite(du_dt)) or np.any(np.isfinite(d2))
    if needs_dt and dt is None:
        raise ValueError("constraints.dt: needed for du_dt / d2u_dt2 (the model has no dt)")
    return _Bounds(
        u_abs=u_abs,
        du=du_dt * (dt if needs_dt else 1.0),
        d2=d2 * (dt**2 if needs_dt else 1.0),
        first=_per_axis_equality("first", c.first, nu),
        last=_per_axis_equality("last", c.last, nu),
    )


def _equality_values(bounds: _Bounds, U_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    first = U_ref[0].copy() if isinstance(bounds.first, str) else bounds.first
    last = U_ref[-1].copy() if isinstance(bounds.last, str) else bounds.last
    return first, last


def _precheck(bounds: _Bounds, first: np.ndarray, last: np.ndarray, N: int, axis0: int) -> None:
    """Raise LearnerError for constraint sets that are infeasible on their face."""
    for name, val in (("first", first), ("last", last)):
        for i in np.flatnonzero(np.isfinite(val) & (np.abs(val) > bounds.u_abs)):
            raise LearnerError(
                f"constraint '{name}' infeasible: axis {axis0 + i} value {val[i]:g} lies outside "
                f"'u_abs' (+-{bounds.u_abs[i]:g})",
                constraint=name,
            )
    both = np.isfinite(first) & np.isfinite(last)
    for i in np.flatnonzero(both):
        if N == 1 and first[i] != last[i]:
            raise LearnerError(
                f"constraints 'first' and 'last' infeasible: N = 1 and axis {axis0 + i} has "
                f"first {first[i]:g} != last {last[i]:g}",
                constraint="last",
            )
        reach = (N - 1) * bounds.du[i]
        if abs(last[i] - first[i]) > reach * (1 + 1e-9):
            raise LearnerError(
                f"constraint 'du_dt' infeasible with 'first'/'last': axis {axis0 + i} must move "
                f"{abs(last[i] - first[i]):g} in {N - 1} steps of at most {bounds.du[i]:g}",
                constraint="du_dt",
            )


def _inequality_rows(
    bounds: _Bounds, N: int, nu: int
) -> tuple[sparse.csc_matrix, np.ndarray, list]:
    """``G U <= h`` rows for the |u|, first- and second-difference bounds (lifted row-major U)."""
    rows, cols, vals, h, labels = [], [], [], [], []
    r = 0

    def add(name: str, i: int, stencil: list[float], bound: float) -> None:
        nonlocal r
        n_rows = N - len(stencil) + 1
        if n_rows <= 0 or not np.isfinite(bound):
            return
        k = np.arange(n_rows)
        for sign in (1.0, -1.0):
            for off, coef in enumerate(stencil):
                rows.append(r + k)
                cols.append((k + off) * nu + i)
                vals.append(np.full(n_rows, sign * coef))
            h.append(np.full(n_rows, bound))
            labels.append((name, i, r, r + n_rows))
            r += n_rows

    for i in range(nu):
        add("u_abs", i, [1.0], bounds.u_abs[i])
        add("du_dt", i, [-1.0, 1.0], bounds.du[i])
        add("d2u_dt2", i, [1.0, -2.0, 1.0], bounds.d2[i])
    if r == 0:
        return sparse.csc_matrix((0, N * nu)), np.zeros(0), labels
    G = sparse.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r, N * nu)
    )
    return G, np.concatenate(h), labels


def constraint_violation(
    U: np.ndarray,
    constraints: InputConstraints | None,
    dt: float | None = None,
    U_ref: np.ndarray | None = None,
) -> dict[str, float]:
    """Largest violation of each constraint by ``U`` ``(N, nu)`` (0 when satisfied)."""
    U = np.asarray(U, dtype=float)
    N, nu = U.shape
    b = resolve_constraints(constraints, nu, dt)
    first, last = _equality_values(b, U if U_ref is None else U_ref)
    d1 = np.diff(U, axis=0)
    d2 = np.diff(U, n=2, axis=0)
    out = {
        "u_abs": float(np.max(np.abs(U) - b.u_abs, initial=0.0)),
        "du_dt": float(np.max(np.abs(d1) - b.du, initial=0.0)) if N > 1 else 0.0,
        "d2u_dt2": float(np.max(np.abs(d2) - b.d2, initial=0.0)) if N > 2 else 0.0,
        "first": float(np.nanmax(np.abs(U[0] - first), initial=0.0)),
        "last": float(np.nanmax(np.abs(U[-1] - last), initial=0.0)),
    }
    return {k: max(v, 0.0) for k, v in out.items()}


def _settings(overrides: dict[str, Any] | None = None) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_iter = 200
    for key, value in (overrides or {}).items():
        if not hasattr(s, key):
            raise ValueError(f"solver_settings: Clarabel has no setting {key!r}")
        setattr(s, key, value)
    return s


def _sparse_model_rows(
    model: LiftedModel, N: int, nu: int, ny: int
) -> tuple[sparse.csc_matrix, tuple[sparse.csc_matrix, sparse.csc_matrix]]:
    """Auxiliary variables ``w`` for the sparse QP: output map ``Y = Gy w`` and equality rows
    ``A_u U + A_w w = 0`` encoding the model with zero initial state.

    SISO LTI models of low order use the output samples ``w = Y`` and the model's difference
    equation ``sum_i a_i y(t-i) = sum_i b_i u(t-i)`` (``scipy.signal.ss2tf``; 2N variables, N
    rows); other models keep the states ``w = x(1..N)`` with ``x(k+1) = A(k) x(k) + B(k) u(k)``.
    """
    nx = model.nx
    if nu == 1 and ny == 1 and not model.time_varying and nx <= 8:
        num, den = signal.ss2tf(model.A, model.B, model.C, np.zeros((1, 1)))
        num = np.atleast_2d(num)[0]
        scale = max(np.max(np.abs(den)), np.max(np.abs(num)))
        num = np.where(np.abs(num) < 1e-13 * scale, 0.0, num)
        den = np.where(np.abs(den) < 1e-13 * scale, 0.0, den)
        num, den = num / den[0], den / den[0]
        rows, cols_y, vals_y, rows_u, cols_u, vals_u = [], [], [], [], [], []
        t = np.arange(1, N + 1)  # equation at time t, row t - 1
        for i, a in enumerate(den):
            if a == 0.0:
                continue
            m = t - i >= 1
            rows.append(t[m] - 1)
            cols_y.append(t[m] - i - 1)
            vals_y.append(np.full(m.sum(), a))
        for i, b in enumerate(num):
            if b == 0.0:
                continue
            m = (t - i >= 0) & (t - i <= N - 1)
            rows_u.append(t[m] - 1)
            cols_u.append(t[m] - i)
            vals_u.append(np.full(m.sum(), -b))
        A_w = sparse.csc_matrix(
            (np.concatenate(vals_y), (np.concatenate(rows), np.concatenate(cols_y))), shape=(N, N)
        )
        A_u = sparse.csc_matrix(
            (np.concatenate(vals_u), (np.concatenate(rows_u), np.concatenate(cols_u))), shape=(N, N)
        )
        return sparse.identity(N, format="csc"), (A_u, A_w)
    Cs = np.broadcast_to(model.C if model.C.ndim == 3 else model.C[None], (N, ny, nx))
    As = np.broadcast_to(model.A if model.A.ndim == 3 else model.A[None], (N, nx, nx))
    Bs = np.broadcast_to(model.B if model.B.ndim == 3 else model.B[None], (N, nx, nu))
    k = np.arange(N)[:, None, None]
    r_y = np.arange(ny)[None, :, None]
    c_x = np.arange(nx)[None, None, :]
    Gy = sparse.csc_matrix(
        (Cs.ravel(), ((k * ny + r_y + 0 * c_x).ravel(), (k * nx + c_x + 0 * r_y).ravel())),
        shape=(N * ny, N * nx),
    )
    r_x = np.arange(nx)[None, :, None]
    c_u = np.arange(nu)[None, None, :]
    kk = np.arange(1, N)[:, None, None]
    rows_w = np.concatenate([np.arange(N * nx), (kk * nx + r_x + 0 * c_x).ravel()])
    cols_w = np.concatenate([np.arange(N * nx), ((kk - 1) * nx + c_x + 0 * r_x).ravel()])
    vals_w = np.concatenate([np.ones(N * nx), -As[1:].ravel()])
    A_w = sparse.csc_matrix((vals_w, (rows_w, cols_w)), shape=(N * nx, N * nx))
    A_u = sparse.csc_matrix(
        (-Bs.ravel(), ((k * nx + r_x + 0 * c_u).ravel(), (k * nu + c_u + 0 * r_x).ravel())),
        shape=(N * nx, N * nu),
    )
    return Gy, (A_u, A_w)


class _AxisQP:
    """One QP (all axes of a coupled model, or one axis of a decoupled one); matrices cached."""

    def __init__(
        self,
        model: LiftedModel | None,
        N: int,
        nu: int,
        ny: int,
        we2: np.ndarray,
        wd2: np.ndarray,
        bounds: _Bounds,
        formulation: str,
        axis0: int,
        solver_settings: dict[str, Any] | None = None,
        active_set_rounds: int = MAX_ACTIVE_SET_ROUNDS,
    ) -> None:
        self.settings = _settings(solver_settings)
        self.active_set_rounds = active_set_rounds
        self.model, self.N, self.nu, self.ny = model, N, nu, ny
        self.we2, self.bounds, self.axis0 = we2, bounds, axis0
        self.formulation = formulation
        nU = N * nu
        self.G, self.h, self.labels = _inequality_rows(bounds, N, nu)
        P_U = sparse.diags(2.0 * wd2.reshape(nU))
        if model is None or not np.any(we2):
            self.nz, self.nx = nU, 0
            P = P_U
            A_dyn = sparse.csc_matrix((0, nU))
        elif formulation == "sparse":
            Gy, A_aux = _sparse_model_rows(model, N, nu, ny)
            self.nx = Gy.shape[1] // N
            self.nz = nU + Gy.shape[1]
            self.Gy = Gy
            P_X = 2.0 * (Gy.T @ sparse.diags(we2.reshape(N * ny)) @ Gy)
            P = sparse.block_diag([P_U, P_X], format="csc")
            A_dyn = sparse.hstack([A_aux[0], A_aux[1]], format="csc")
        else:
            self.nz, self.nx = nU, 0
            F = model.F
            self.F = F
            P = P_U + sparse.csc_matrix(2.0 * (F.T @ (we2.reshape(N * ny)[:, None] * F)))
            A_dyn = sparse.csc_matrix((0, nU))
        self.P = sparse.triu(P, format="csc")
        self.P_sym = sparse.csc_matrix(P)
        self.A_dyn = A_dyn
        self.n_dyn = A_dyn.shape[0]
        G = self.G
        if self.nz > nU:
            G = sparse.hstack([G, sparse.csc_matrix((G.shape[0], self.nz - nU))], format="csc")
        self.G_full = G
        self._solver: clarabel.DefaultSolver | None = None
        self._key: tuple = ()
        # factor of the equality-only KKT matrix K0, its equality rows, and the cached
        # Schur-complement columns K0^-1 g_r (U part) of inequality rows r
        self._kkt: tuple = (None, None)
        self._kkt_key: tuple | None = None
        self._col_store = np.empty((0, N * nu))  # row k: a cached column of Z (transposed)
        self._col_slot = np.full(self.h.size, -1)  # inequality row -> its row in the store
        self._col_used = 0
        self._max_rows_cap = max(256, (N * nu) // 8)  # largest active set tried by step 2
        self._eq_exact = False
        self._active: np.ndarray | None = None  # bound rows active at the last optimum
        self._n_factor, self._max_fill, self._n_columns = 0, 0.0, 0  # of one solve
        self._all_rows = np.arange(self.h.size)
        # each two-sided bound is a "+" block of rows followed by its "-" block (same stencil)
        self._opposite = np.arange(self.h.size)
        for (_, _, r0, r1), (_, _, s0, s1) in zip(self.labels[::2], self.labels[1::2], strict=True):
            self._opposite[r0:r1], self._opposite[s0:s1] = np.arange(s0, s1), np.arange(r0, r1)
        self.last_path = ""  # how the last solve ended: equality / active_set / interior_point
        self.last_stats: dict[str, Any] = {}  # counts of the last solve (see ``solve``)

    @property
    def active_rows(self) -> np.ndarray:
        """Indices of the rows of ``G`` active at the last optimum (sorted; empty before)."""
        return np.zeros(0, dtype=int) if self._active is None else self._active.copy()

    def solve(
        self, c: np.ndarray, U_ref: np.ndarray, lin_U: np.ndarray, axis_name: str
    ) -> np.ndarray:
        """Minimise with linear term ``lin_U`` on U (the -2 W~ U_ref - 2 W~_v U_nom part) and the
        error term from ``c``; returns U ``(N, nu)``."""
        N, nu, nU = self.N, self.nu, self.N * self.nu
        first, last = _equality_values(self.bounds, U_ref)
        _precheck(self.bounds, first, last, N, self.axis0)
        q = np.zeros(self.nz)
        q[:nU] = lin_U.reshape(nU)
        if self.model is not None and np.any(self.we2):
            wc = (self.we2 * c).reshape(N * self.ny)
            if self.formulation == "sparse":
                q[nU:] = 2.0 * (self.Gy.T @ wc)
            else:
                q[:nU] += 2.0 * (self.F.T @ wc)
        eq_rows, eq_b, eq_labels = [], [], []
        for name, val, k in (("first", first, 0), ("last", last, N - 1)):
            for i in np.flatnonzero(np.isfinite(val)):
                if name == "last" and N == 1 and np.isfinite(first[i]):
                    continue
                eq_rows.append(k * nu + i)
                eq_b.append(val[i])
                eq_labels.append(name)
        b_eq = np.concatenate([np.zeros(self.n_dyn), np.array(eq_b, dtype=float)])
        eq_key = tuple(eq_rows)
        m = self.h.size
        # 1. the equality-constrained optimum (one cached sparse LU solve): when it meets every
        #    inequality row it is the optimum of the full problem;
        # 2. else dual active-set rounds from the rows active at the last optimum plus the rows
        #    step 1 violates, accepted only with a KKT certificate;
        # 3. else Clarabel on the whole QP; its active rows seed step 2 next time.
        # (Growing a working set of violated rows for Clarabel was tried: each extra Clarabel
        # call costs about as much as the full one.)
        tol = 1e-9 * np.maximum(1.0, np.abs(self.h))
        self._n_factor, self._max_fill, self._n_columns, rounds = 0, 0.0, 0, 0
        x = self._solve_rows(q, b_eq, eq_rows, eq_key, np.zeros(0, dtype=int), eq_labels, axis_name)
        path = "equality"
        violated = np.flatnonzero(self.G @ x[:nU] - self.h > tol) if m else np.zeros(0, int)
        if violated.size:
            path = "active_set"
            x_U = None
            if self._eq_exact and self.active_set_rounds > 0:
                max_rows = min(nU - len(eq_rows), self._max_rows_cap)
                guess = violated if self._active is None else np.union1d(self._active, violated)
                if guess.size > max_rows and self._active is not None and self._active.size:
                    guess = self._active  # too many violated rows: start from the last optimum
                x_U, rounds = self._dual_active_set(x, guess, violated, tol, max_rows)
            if x_U is None:
                path = "interior_point"
                x = self._solve_rows(q, b_eq, eq_rows, eq_key, self._all_rows, eq_labels, axis_name)
                self._active = self._identify_active(x, self._last_z)
            else:
                x = x_U
        else:
            self._active = np.zeros(0, dtype=int)
        self.last_path = path
        self.last_stats = {
            "path": path,
            "active_set_rounds": rounds,  # rounds of step 2
            "factorizations": self._n_factor,  # sparse LU factorisations (cache misses)
            "border_solves": self._n_columns,  # LU solves for Schur-complement columns
            "max_fill": self._max_fill,  # nnz(L + U) / nnz(K0) of that factorisation
            "active_rows": int(self._active.size),  # bound rows active at the optimum
        }
        U = x[:nU].reshape(N, nu).copy()
        # equalities are met to solver tolerance; snap them exactly
        for val, k in ((first, 0), (last, N - 1)):
            fixed = np.isfinite(val)
            U[k, fixed] = val[fixed]
        self._check(U, first, last, axis_name)
        return U

    def _solve_rows(
        self,
        q: np.ndarray,
        b_eq: np.ndarray,
        eq_rows: list[int],
        eq_key: tuple,
        W: np.ndarray,
        eq_labels: list[str],
        axis_name: str,
    ) -> np.ndarray:
        """Minimiser with the equalities and the inequality rows ``W``; ``x`` ``(nz,)``."""
        n_eq = self.n_dyn + len(eq_rows)
        m = self.h.size
        if W.size == 0:
            x = self._solve_equality(q, b_eq, eq_rows, eq_key)
            self._eq_exact = x is not None  # the LU solution (step 2 builds on it)
            if x is not None:
                return x
        key = (eq_key, W.size)
        b = np.concatenate([b_eq, self.h[W]])
        try:
            if self._solver is not None and self._key == key:
                # same structure as last time: only q and b change, reuse the solver's setup
                self._solver.update(q=q, b=b)
                solver = self._solver
            else:
                self._solver = None
                A = sparse.vstack(
                    [
                        self.A_dyn,
                        self._eq_matrix(eq_rows),
                        self.G_full if W.size == m else self.G_full[W],
                    ],
                    format="csc",
                )
                cones = []
                if n_eq:
                    cones.append(clarabel.ZeroConeT(n_eq))
                if W.size:
                    cones.append(clarabel.NonnegativeConeT(W.size))
                solver = clarabel.DefaultSolver(self.P, q, A, b, cones, self.settings)
                if solver.is_data_update_allowed():
                    self._solver, self._key = solver, key
            sol = solver.solve()
        except Exception as exc:  # the binding raises on malformed data or internal errors
            self._solver = None
            raise LearnerError(f"QP solver failed on {axis_name}: {exc}") from exc
        status = sol.status
        if status != clarabel.SolverStatus.Solved:
            self._solver = None  # start afresh next time
        if status in (
            clarabel.SolverStatus.PrimalInfeasible,
            clarabel.SolverStatus.AlmostPrimalInfeasible,
        ):
            active = sorted({lab[0] for lab in self.labels} | set(eq_labels))
            raise LearnerError(
                f"constraints infeasible on {axis_name} (solver status {status}); active "
                f"constraints: {', '.join(active)}",
                constraint=",".join(active),
            )
        if status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            raise LearnerError(f"QP solver failed on {axis_name}: status {status}")
        x = np.asarray(sol.x, dtype=float)
        if x.shape != (self.nz,) or not np.all(np.isfinite(x)):
            raise LearnerError(f"QP solver returned a non-finite input on {axis_name}")
        self._last_z = np.asarray(sol.z, dtype=float)[n_eq:]  # multipliers of the W rows
        return x

    def _eq_matrix(self, eq_rows: list[int]) -> sparse.csc_matrix:
        n = len(eq_rows)
        return sparse.csc_matrix(
            (np.ones(n), (np.arange(n), np.array(eq_rows, dtype=int))), shape=(n, self.nz)
        )

    def _solve_equality(
        self, q: np.ndarray, b_eq: np.ndarray, eq_rows: list[int], eq_key: tuple
    ) -> np.ndarray | None:
        """Minimiser with the equalities only, from the sparse KKT system ``K0`` (LU factor
        cached per set of equality rows). Returns ``x`` ``(nz,)``, or ``None`` when ``K0`` is
        singular (e.g. no W_du and inputs the model ignores)."""
        if self._kkt_key != eq_key:
            A = sparse.vstack([self.A_dyn, self._eq_matrix(eq_rows)], format="csc")
            K = sparse.bmat([[self.P_sym, A.T], [A, None]], format="csc")
            # COLAMD: a column order whose fill bound holds for any row pivoting. K is a saddle
            # point (zero diagonal on the multiplier block), so SuperLU must pivot off the
            # diagonal, which can wreck an order made for symmetric pivoting (MMD_AT_PLUS_A)
            self._n_factor += 1
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("error")
                    lu = splinalg.splu(K, permc_spec="COLAMD")
                self._max_fill = max(self._max_fill, (lu.L.nnz + lu.U.nnz) / K.nnz)
            except (RuntimeError, splinalg.MatrixRankWarning, RuntimeWarning):
                lu = None
            self._kkt, self._kkt_key = (lu, K), eq_key
            self._col_slot[:], self._col_used = -1, 0  # columns of the old factor
        lu, K = self._kkt
        if lu is None:
            return None
        rhs = np.concatenate([-q, b_eq])
        sol = lu.solve(rhs)
        # a near-singular factor gives a poor solution: then let the interior-point solver work
        if not np.all(np.isfinite(sol)) or np.max(np.abs(K @ sol - rhs)) > 1e-8 * max(
            1.0, np.max(np.abs(rhs))
        ):
            return None
        return sol[: self.nz]

    def _border_columns(self, rows: np.ndarray) -> np.ndarray | None:
        """``Z^T`` ``(len(rows), nU)``: the U part of ``K0^-1 g_r`` for the inequality rows
        ``g_r`` (each solved for once per factor of ``K0``, then cached), or ``None`` if
        inaccurate."""
        nU = self.N * self.nu
        lu, K = self._kkt
        new = rows[self._col_slot[rows] < 0]
        if new.size:
            if self._col_used + new.size > 2 * self._max_rows_cap:
                # keep memory bounded: keep only the columns of the rows asked for now
                old = rows[self._col_slot[rows] >= 0]
                kept = self._col_store[self._col_slot[old]]
                self._col_slot[:] = -1
                self._col_store[: old.size] = kept
                self._col_slot[old] = np.arange(old.size)
                self._col_used = old.size
            need = self._col_used + new.size
            if need > self._col_store.shape[0]:
                grown = np.empty((min(max(2 * need, 32), 2 * self._max_rows_cap), nU))
                grown[: self._col_used] = self._col_store[: self._col_used]
                self._col_store = grown
            E = np.zeros((K.shape[0], new.size))
            E[: self.nz] = self.G_full[new].T.toarray()
            sol = lu.solve(E)
            res = np.max(np.abs(K @ sol - E), initial=0.0)
            if not (np.all(np.isfinite(sol)) and res <= 1e-8):
                return None
            self._n_columns += new.size
            self._col_store[self._col_used : need] = sol[:nU].T
            self._col_slot[new] = np.arange(self._col_used, need)
            self._col_used = need
        return self._col_store[self._col_slot[rows]]

    def _dual_active_set(
        self,
        x_eq: np.ndarray,
        rows: np.ndarray,
        violated: np.ndarray,
        tol: np.ndarray,
        max_rows: int,
    ) -> tuple[np.ndarray | None, int]:
        """Dual active-set rounds from the equality-only optimum ``x_eq`` on a growing set ``S``
        of candidate rows (first ``rows``). A round solves the QP restricted to ``S`` exactly
        through its dual on the cached factor of ``K0``: with ``Z = K0^-1 G_S^T`` (U part),
        ``U = U_eq - Z mu`` and ``M = G_S Z`` (PSD), ``mu = argmin 1/2 mu' M mu - r' mu`` over
        ``mu >= 0``, ``r = G_S U_eq - h_S`` - a nonnegative least-squares problem of size
        ``|S|`` (``M = L L'``: ``min |L' mu - L^-1 r|``, Lawson-Hanson ``scipy.optimize.nnls``).
        Rows outside ``S`` that ``U`` violates join ``S``; when none does, ``U`` is optimal for
        the whole QP. Returns ``(U, rounds)``, ``U`` ``(nU,)`` only with a KKT certificate -
        every row met, rows with ``mu > 0`` held, ``mu >= 0`` - else ``None`` (then the
        interior-point solver runs): after ``active_set_rounds`` rounds, when ``S`` stops
        growing, when ``S`` or the rows solved for exceed ``max_rows``, or when the work of
        the rounds (about ``|S| nU + |S|^3 / 8`` flops each) passes ``3000 nU``, roughly
        that of an interior-point solve."""
        nU = self.N * self.nu
        U_eq = x_eq[:nU]
        S = self._one_side(rows, violated)
        work = 0.0  # ~flops of the rounds so far: copies/products O(|S| nU), dense O(|S|^3)
        for rounds in range(1, self.active_set_rounds + 1):
            n_new = int(np.count_nonzero(self._col_slot[S] < 0))
            work += S.size * nU + S.size**3 / 8
            if (
                S.size > max_rows
                or self._n_columns + n_new > max_rows
                or work > 3000 * nU  # past this an interior-point solve is cheaper
            ):
                return None, rounds - 1  # too large for these rounds to pay
            Zt = self._border_columns(S)
            if Zt is None:
                return None, rounds
            G_S = self.G[S]
            M = G_S @ Zt.T
            r = G_S @ U_eq - self.h[S]
            # a tiny proximal term keeps M regular when rows of S are dependent (degenerate)
            M[np.diag_indices_from(M)] += 1e-12 * max(1.0, float(np.max(np.diag(M), initial=0)))
            try:
                L = linalg.cholesky(M, lower=True, check_finite=False)
                b = linalg.solve_triangular(L, r, lower=True, check_finite=False)
                mu, _ = optimize.nnls(L.T, b, maxiter=10 * S.size + 50)
            except (linalg.LinAlgError, ValueError, RuntimeError):
                return None, rounds
            U = U_eq - Zt.T @ mu
            if not np.all(np.isfinite(U)):
                return None, rounds
            g = self.G @ U - self.h  # <= 0 where met
            add = np.flatnonzero(g > tol)
            if add.size == 0:
                active = S[mu > 0]
                if np.all(np.abs(g[active]) <= tol[active]):
                    self._active = active
                    return U, rounds
                return None, rounds  # the regularised dual does not hold the rows
            grown = self._one_side(np.union1d(S, add), add)
            if np.array_equal(grown, S):
                return None, rounds
            S = grown
        return None, self.active_set_rounds

    def _one_side(self, rows: np.ndarray, prefer: np.ndarray) -> np.ndarray:
        """``rows`` (sorted) with at most one side of each two-sided bound ``|g u| <= h``,
        ``h > 0`` (both sides cannot be active): the side in ``prefer`` stays, else the first."""
        inset = np.zeros(self.h.size, dtype=bool)
        inset[rows] = True
        opp = self._opposite[rows]
        clash = inset[opp] & (self.h[rows] > 0)
        if not np.any(clash):
            return rows
        pref = np.zeros(self.h.size, dtype=bool)
        pref[prefer] = True
        # of a clashing pair drop the side not preferred (or the later one if neither/both are)
        drop = clash & (~pref[rows] & pref[opp] | ((pref[rows] == pref[opp]) & (rows > opp)))
        return rows[~drop]

    def _identify_active(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Rows active at an interior-point optimum ``x`` with multipliers ``z`` (sorted): those
        whose multiplier exceeds their slack, one side per bound (the larger multiplier). A
        threshold relative to ``max(z)`` instead marks nearly every row once the bounds barely
        bind (small ``z``) - both sides of each bound included - and its KKT system fills in."""
        slack = self.h - self.G @ x[: self.N * self.nu]
        rows = np.flatnonzero(z > np.maximum(slack, 0.0))
        opp = self._opposite[rows]
        inset = np.zeros(self.h.size, dtype=bool)
        inset[rows] = True
        drop = (
            inset[opp]
            & (self.h[rows] > 0)
            & ((z[rows] < z[opp]) | ((z[rows] == z[opp]) & (rows > opp)))
        )
        return rows[~drop]

    def _check(self, U: np.ndarray, first: np.ndarray, last: np.ndarray, axis_name: str) -> None:
        """Reject a solution that violates a constraint by more than solver tolerance."""
        if self.h.size == 0:
            return
        slack = self.h - self.G @ U.reshape(-1)
        tol = 1e-6 * np.maximum(1.0, np.abs(self.h))
        bad = slack < -tol
        if np.any(bad):
            r = int(np.flatnonzero(bad)[0])
            name = next(lab[0] for lab in self.labels if lab[2] <= r < lab[3])
            raise LearnerError(
                f"QP solution violates '{name}' on {axis_name} by {-slack[r]:.3g}", constraint=name
            )


class InputQP:
    """The input-update QP for one model, weights and constraints; reusable across iterations.

    ``formulation``: ``"auto"`` (sparse when a state space exists, else dense), ``"sparse"`` or
    ``"dense"``. ``solver_settings``: Clarabel settings to override (e.g. ``{"max_iter": 50}``).
    ``threads``: solve the per-axis QPs of a decoupled model on this many threads.
    ``active_set_rounds``: cap on the active-set rounds before Clarabel (0: Clarabel whenever a
    bound binds). ``parts[k][1].last_stats`` counts the work of the last solve per part.
    ``solve(c, U_ref, U_nom)`` returns ``argmin J`` as ``(N, nu)``.
    """

    def __init__(
        self,
        model: LiftedModel,
        weights: Weights | None = None,
        constraints: InputConstraints | None = None,
        formulation: str = "auto",
        solver_settings: dict[str, Any] | None = None,
        threads: int = 1,
        active_set_rounds: int = MAX_ACTIVE_SET_ROUNDS,
    ) -> None:
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads: must be a positive integer, got {threads!r}")
        if not (isinstance(active_set_rounds, int) and active_set_rounds >= 0):
            raise ValueError(
                f"active_set_rounds: must be a non-negative integer, got {active_set_rounds!r}"
            )
        self.threads = threads
        self._pool: ThreadPoolExecutor | None = None
        weights = weights or Weights()
        if not isinstance(weights, Weights):
            raise ValueError(f"weights: expected Weights, got {type(weights).__name__}")
        N, nu, ny = model.n_samples, model.nu, model.ny
        self.model = model
        self.N, self.nu, self.ny = N, nu, ny
        self.we2 = broadcast_weight("weights.e", weights.e, N, ny) ** 2
        self.wdu2 = broadcast_weight("weights.du", weights.du, N, nu) ** 2
        self.wu2 = broadcast_weight("weights.u", weights.u, N, nu) ** 2
        self.wv2 = broadcast_weight("weights.v", weights.v, N, nu) ** 2
        self.constraints = constraints
        self.bounds = resolve_constraints(constraints, nu, model.dt)
        if formulation not in ("auto", "sparse", "dense"):
            raise ValueError(
                f"formulation: expected 'auto', 'sparse' or 'dense', got {formulation!r}"
            )
        if formulation == "sparse" and not model.has_state_space:
            raise ValueError("formulation: 'sparse' needs a state-space model")
        if formulation == "auto":
            formulation = "sparse" if model.has_state_space else "dense"
        self.formulation = formulation
        wd2 = self.wdu2 + self.wu2 + self.wv2
        if model.blocks is not None:
            self.parts = [
                (
                    [i],
                    _AxisQP(
                        b,
                        N,
                        1,
                        1,
                        self.we2[:, i : i + 1],
                        wd2[:, i : i + 1],
                        self.bounds.axis(i),
                        formulation,
                        i,
                        solver_settings,
                        active_set_rounds,
                    ),
                )
                for i, b in enumerate(model.blocks)
            ]
        else:
            self.parts = [
                (
                    list(range(nu)),
                    _AxisQP(
                        model,
                        N,
                        nu,
                        ny,
                        self.we2,
                        wd2,
                        self.bounds,
                        formulation,
                        0,
                        solver_settings,
                        active_set_rounds,
                    ),
                )
            ]

    def solve(self, c: Any, U_ref: Any, U_nom: Any) -> np.ndarray:
        """``c`` ``(N, ny)``: the error offset in ``E_hat = F U + c``; ``U_ref`` ``(N, nu)``: the
        current input ``U_j`` (``W_du`` term, ``"keep"`` equalities); ``U_nom`` ``(N, nu)``."""
        N, nu, ny = self.N, self.nu, self.ny
        c = as_finite("c", c, (N, ny))
        U_ref = as_finite("U", U_ref, (N, nu))
        U_nom = as_finite("U_nom", U_nom, (N, nu))
        lin_U = -2.0 * (self.wdu2 * U_ref + self.wv2 * U_nom)
        out = np.empty((N, nu))

        def run(item: tuple[list[int], _AxisQP]) -> np.ndarray:
            axes, part = item
            name = f"axis {axes[0]}" if len(self.parts) > 1 else "all axes"
            return part.solve(
                c[:, axes] if len(self.parts) > 1 else c, U_ref[:, axes], lin_U[:, axes], name
            )

        if self.threads > 1 and len(self.parts) > 1:
            # Clarabel releases the GIL while solving, so per-axis QPs run in parallel
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=self.threads)
            results = list(self._pool.map(run, self.parts))
        else:
            results = [run(item) for item in self.parts]
        for (axes, _), U_part in zip(self.parts, results, strict=True):
            out[:, axes] = U_part
        return out


def project_onto_constraints(
    U: Any, constraints: InputConstraints | None, dt: float | None, U_ref: Any = None
) -> np.ndarray:
    """Closest input to ``U`` ``(N, nu)`` (least squares) that meets ``constraints``."""
    U = as_finite("U", U)
    if U.ndim != 2:
        raise ValueError(f"U: expected shape (N, nu), got {U.shape}")
    N, nu = U.shape
    U_ref = U if U_ref is None else as_finite("U_ref", U_ref, (N, nu))
    bounds = resolve_constraints(constraints, nu, dt)
    out = np.empty_like(U)
    for i in range(nu):
        qp = _AxisQP(None, N, 1, 1, np.zeros((N, 1)), np.ones((N, 1)), bounds.axis(i), "dense", i)
        # "keep" equalities refer to U_ref; the least-squares target is U
        first, last = _equality_values(bounds.axis(i), U_ref[:, i : i + 1])
        qp.bounds = _Bounds(qp.bounds.u_abs, qp.bounds.du, qp.bounds.d2, first, last)
        out[:, i : i + 1] = qp.solve(
            np.zeros((N, 1)), U_ref[:, i : i + 1], -2.0 * U[:, i : i + 1], f"axis {i}"
        )
    return out


__all__ = [
    "InputConstraints",
    "InputQP",
    "Weights",
    "constraint_violation",
    "project_onto_constraints",
    "resolve_constraints",
]
