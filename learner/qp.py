"""Constrained input-update QP of norm-optimal ILC (eqs. 2.58-2.66, 2.72-2.82).

Cost (eq. 2.60 with p = a = 2), for the predicted next-trial error ``E_hat(U) = F U + c``::

    J(U) = |W_e E_hat(U)|^2 + |W_du (U - U_j)|^2 + |W_u U|^2 + |W_v (U - U_nom)|^2
           + |W_a D2 (U - U_j) / dt^2|^2

The last term is not in the reference: ``D2`` is the second difference along the trial, so it
weights the acceleration [m/s^2] of the change the update makes. ``W_du`` damps a change equally
at every frequency; ``W_a`` damps its fast part, where an identified model is least right (the
role of a Q-filter in frequency-domain ILC). With feed-forward the vehicle is sent that
acceleration, and an update that the model says helps but that asks for a kick of several
m/s^2 excites what no lifted model holds (PX4's tilt response and its one-sided horizontal
anti-windup): the learning then stalls near the kick (README, "Aggressive flight").

K-ILC uses ``c = D_hat - F U_nom`` (so ``E_hat = F V + D_hat``, eq. 2.61), Q-ILC
``c = E_j - F U_j`` (eq. 2.83). The ``W`` are the weighting matrices of eq. 2.60 - diagonal here:
scalars, per axis ``(n_axes,)`` or per sample ``(N, n_axes)`` - so the cost uses their squares
``W~ = W^T W`` (eqs. 2.63-2.65). Eq. 2.65 has the ``V`` term right (``-2 U_nom^T W~_v``); the
unnumbered expansion of ``J^(V)`` before it writes ``W~_u`` where ``W~_v`` is meant.

Constraints (each optional, each per axis; ``inf`` disables an axis): ``|u(k)| <= u_abs``;
``|u(k+1) - u(k)| <= du_dt dt`` (forward differences, k = 0..N-2); ``|u(k+2) - 2u(k+1) + u(k)| <=
d2u_dt2 dt^2`` (k = 0..N-3); equalities ``u(0) = first``, ``u(N-1) = last``. The reference's
backward differences at the last samples (2.77, 2.80, the ``Z_{N-2}``, ``Z_{N-1}`` rows of 2.81)
repeat forward-difference rows already present, so they are not added twice. These sets are
feasible exactly when ``first`` and ``last`` lie inside ``u_abs`` and ``|last - first| <= (N - 1)
du_dt dt`` (the straight line between them meets every bound); that is checked before solving.
With both ends fixed, step rows implied by the d2 rows are left out (``_implied_steps``).

Formulation (``_AxisQP.__init__``), over ``x = (U, w)``: ``min 1/2 x^T P x + q^T x`` subject to
``A x = b`` (model rows, equalities) and ``G x <= h`` (bounds). ``"sparse"`` (needs a state
space) keeps model variables ``w`` beside U with the model as equality rows - the output
samples and the difference equation for low-order SISO axes, the states ``x(1..N)`` otherwise -
so the KKT matrix is banded and the cost grows about linearly in N; ``"dense"`` uses the lifted
``F`` (Markov models). Decoupled per-axis models with diagonal weights separate into one QP per
axis.

Solution (``_AxisQP.solve``), one accuracy for both ways (the tests hold each to an exact dense
solve within 1e-5 m): the optimum with the equality rows only, from one sparse LU factorisation
of its KKT matrix (factorised once); when it meets every bound it is the optimum. Otherwise one
persistent Clarabel solver per part (set up once, ``q`` and ``b`` updated between trials)
solves the whole QP to tight tolerances (``SOLVER_SETTINGS``). Its answer is taken when
Clarabel reports ``Solved`` or when its KKT residuals (``kkt_residuals``) pass ``KKT_TOL``;
otherwise the update raises ``LearnerError`` naming the status and the residuals, and the
caller keeps the previous input.
"""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np
from scipy import signal, sparse
from scipy.sparse import linalg as splinalg

from learner.checks import as_finite, broadcast_weight, nonnegative
from learner.errors import LearnerError
from learner.lifted import LiftedModel

SOLVER_SETTINGS: dict[str, Any] = {
    "verbose": False,
    "max_iter": 100,
    "tol_gap_abs": 1e-13,
    "tol_gap_rel": 1e-13,
    "tol_feas": 1e-12,
    "tol_ktratio": 1e-10,
    "iterative_refinement_enable": False,  # at these tolerances: half the time, same answer
}
"""Clarabel settings of the input QP (tight: the answer is exact for practical purposes)."""

KKT_TOL = 1e-9
"""Largest accepted KKT residual of an answer Clarabel did not report ``Solved`` (relative, see
``kkt_residuals``)."""


@dataclass(frozen=True)
class Weights:
    """Diagonal ``W`` matrices of eq. 2.60 (scalar, ``(n_axes,)`` or ``(N, n_axes)``, >= 0).

    ``e``: next-trial error ``W_e``; ``du``: change from the current input ``W_du``; ``u``: input
    ``W_u``; ``v``: deviation from the nominal input ``W_v``; ``acc``: acceleration of the change
    ``W_a`` [s^2] (scalar or per axis ``(n_axes,)``; not in the reference, 0 there). Defaults
    are Table 3.1's.
    """

    e: Any = 1.0
    du: Any = 0.6
    u: Any = 0.0
    v: Any = 0.0
    acc: Any = 0.0


@dataclass(frozen=True)
class InputConstraints:
    """Hard input constraints (Table 2.3); every field optional (``None`` = off).

    ``u_abs``: bound on ``|u|`` in the input's units (m for position setpoints).
    ``du_dt``: bound on the first discrete derivative [units/s]. ``d2u_dt2``: on the second
    [units/s^2]. Each a scalar or per axis ``(nu,)``; ``inf`` leaves an axis free.
    ``dt``: sample time [s] for the derivatives (default: the model's ``dt``).
    ``first`` / ``last``: equality on ``u(0)`` / ``u(N-1)``: values (scalar or ``(nu,)``, NaN
    leaves an axis free), or ``"keep"`` (also ``True``) to hold the current input's sample.
    ``rest``: the input is at rest before and after the series (``u(-1) = u(0)``, ``u(N) =
    u(N-1)``), so ``d2u_dt2`` also bounds the end steps ``|u(1) - u(0)|`` and ``|u(N-1) -
    u(N-2)|`` (by ``d2u_dt2 dt^2``).
    Reference values (Table 3.1): ``u_abs=4, du_dt=25, d2u_dt2=20``.
    """

    u_abs: Any = None
    du_dt: Any = None
    d2u_dt2: Any = None
    dt: float | None = None
    first: Any = None
    last: Any = None
    rest: bool = False


@dataclass
class _Bounds:
    """Constraints resolved per axis: bounds (nu,) with inf = none, equalities (nu,) NaN = free."""

    u_abs: np.ndarray
    du: np.ndarray  # per-sample first difference bound = du_dt * dt
    d2: np.ndarray  # per-sample second difference bound = d2u_dt2 * dt^2
    first: np.ndarray | str
    last: np.ndarray | str
    rest: bool = False

    def axis(self, i: int) -> _Bounds:
        """The bounds of axis ``i`` alone."""
        f, la = (v if isinstance(v, str) else v[i : i + 1] for v in (self.first, self.last))
        return _Bounds(
            self.u_abs[i : i + 1], self.du[i : i + 1], self.d2[i : i + 1], f, la, self.rest
        )


def _per_axis(name: str, arr: np.ndarray, nu: int) -> np.ndarray:
    if arr.ndim == 0:
        return np.full(nu, float(arr))
    if arr.shape != (nu,):
        raise ValueError(f"constraints.{name}: expected a scalar or ({nu},), got shape {arr.shape}")
    return arr.copy()


def _per_axis_bound(name: str, value: Any, nu: int) -> np.ndarray:
    if value is None:
        return np.full(nu, np.inf)
    arr = np.asarray(value, dtype=float)
    if np.any(np.isnan(arr)):
        raise ValueError(f"constraints.{name}: NaN (use inf to leave an axis free)")
    if np.any(arr < 0):
        raise ValueError(f"constraints.{name}: must be >= 0, got {arr}")
    return _per_axis(name, arr, nu)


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
    return _per_axis(name, arr, nu)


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
        rest=bool(c.rest),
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


def _implied_steps(bounds: _Bounds, N: int, i: int) -> np.ndarray:
    """Steps k = 0..N-2 of axis ``i`` (``(N - 1,)`` bool) whose bound ``|u(k+1) - u(k)| <= du``
    the other rows imply: with ``u(0)``, ``u(N-1)`` fixed the steps average ``(u(N-1) - u(0)) /
    (N - 1)`` and step k lies within ``d2 |k - m|`` of step m, so ``|u(k+1) - u(k)| <= (|u(N-1)
    - u(0)| + d2 sum_m |k - m|) / (N - 1)`` (NaN: an end free, nothing implied)."""
    k = np.arange(max(N - 1, 0))
    if isinstance(bounds.first, str) or isinstance(bounds.last, str) or N < 3:
        return k < 0
    s_k = (k * (k + 1) + (N - 2 - k) * (N - 1 - k)) / 2  # sum_m |k - m|
    reach = np.abs(bounds.last[i] - bounds.first[i]) + bounds.d2[i] * s_k
    return reach <= (N - 1) * bounds.du[i]


def _inequality_rows(
    bounds: _Bounds, N: int, nu: int
) -> tuple[sparse.csc_matrix, np.ndarray, list]:
    """``G U <= h`` rows of the |u|, step and d2 bounds (lifted row-major U) but implied steps."""
    rows, cols, vals, h, labels = [], [], [], [], []
    r = 0

    def add(name: str, i: int, stencil: list[float], bound: float, implied: Any = False) -> None:
        nonlocal r
        k = np.flatnonzero(~np.broadcast_to(implied, max(N - len(stencil) + 1, 0)))  # 1st samples
        n_rows = k.size
        if n_rows == 0 or not np.isfinite(bound):
            return
        for sign in (1.0, -1.0):
            for off, coef in enumerate(stencil):
                rows.append(r + np.arange(n_rows))
                cols.append((k + off) * nu + i)
                vals.append(np.full(n_rows, sign * coef))
            h.append(np.full(n_rows, bound))
            labels.append((name, i, r, r + n_rows))
            r += n_rows

    for i in range(nu):
        add("u_abs", i, [1.0], bounds.u_abs[i])
        add("du_dt", i, [-1.0, 1.0], bounds.du[i], _implied_steps(bounds, N, i))
        add("d2u_dt2", i, [1.0, -2.0, 1.0], bounds.d2[i])
        if bounds.rest:  # u(-1) = u(0), u(N) = u(N-1): the end steps are second differences
            ends = ~np.isin(np.arange(max(N - 1, 0)), (0, N - 2))
            add("d2u_dt2", i, [-1.0, 1.0], bounds.d2[i], ends)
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
    d2 = np.diff(np.vstack([U[:1], U, U[-1:]]) if b.rest else U, n=2, axis=0)
    out = {
        "u_abs": float(np.max(np.abs(U) - b.u_abs, initial=0.0)),
        "du_dt": float(np.max(np.abs(d1) - b.du, initial=0.0)) if N > 1 else 0.0,
        "d2u_dt2": float(np.max(np.abs(d2) - b.d2, initial=0.0)) if d2.shape[0] else 0.0,
        "first": float(np.nanmax(np.abs(U[0] - first), initial=0.0)),
        "last": float(np.nanmax(np.abs(U[-1] - last), initial=0.0)),
    }
    return {k: max(v, 0.0) for k, v in out.items()}


def _settings(overrides: dict[str, Any] | None = None) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    for key, value in {**SOLVER_SETTINGS, **(overrides or {})}.items():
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

        def band(coefs: np.ndarray, offset0: int) -> sparse.csc_matrix:
            """Row t - 1 (equation at time t = 1..N) with coefs[i] at column t - 1 + offset0 - i."""
            d = [(c, offset0 - i) for i, c in enumerate(coefs) if c != 0.0 and abs(offset0 - i) < N]
            if not d:
                return sparse.csc_matrix((N, N))
            return sparse.diags([c for c, _ in d], [k for _, k in d], shape=(N, N), format="csc")

        # columns: y(1..N) (offset 0) and u(0..N-1) (offset 1)
        return sparse.identity(N, format="csc"), (band(-num, 1), band(den, 0))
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


def kkt_residuals(P, q, A, b, G, h, x, y, z) -> dict[str, float]:
    """Relative KKT residuals of ``x`` ``(n,)`` with multipliers ``y`` of ``A x = b`` and ``z``
    of ``G x <= h`` for ``min 1/2 x^T P x + q^T x`` (``P`` symmetric, sparse or dense):
    ``stationarity`` (``P x + q + A^T y + G^T z``), ``feasibility`` (of both row sets),
    ``sign`` (``z >= 0``) and ``complementarity`` (``z_i (h - G x)_i``), each dimensionless."""

    def inf(v: np.ndarray) -> float:
        return float(np.max(np.abs(v), initial=0.0))

    Px, slack = P @ x, h - G @ x
    return {
        "stationarity": inf(Px + q + A.T @ y + G.T @ z) / (1.0 + max(inf(Px), inf(q))),
        "feasibility": max(inf(A @ x - b), float(np.max(-slack, initial=0.0)))
        / (1.0 + max(inf(b), inf(h))),
        "sign": float(np.max(-z, initial=0.0)) / (1.0 + inf(z)),
        "complementarity": inf(z * slack) / ((1.0 + inf(z)) * (1.0 + inf(h))),
    }


def _acceleration_rows(N: int, wa: np.ndarray, dt: float) -> Any:
    """``W_a D2 / dt^2`` as a sparse ``((N - 2) nu, N nu)`` matrix on U stacked sample-major
    (``k * nu + i``) for the weights ``wa`` ``(nu,)`` [s^2], or ``None`` when every weight is 0
    or N < 3."""
    if N < 3 or not np.any(wa):
        return None
    d2 = sparse.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(N - 2, N)) / dt**2
    return sparse.csr_matrix(sparse.kron(d2, sparse.diags(wa)))


class _AxisQP:
    """One QP (all axes of a coupled model, or one axis of a decoupled one); see the module
    docstring. ``we2`` ``(N, ny)`` and ``wd2`` ``(N, nu)``: squared weights of the error and of
    U (``W~_du + W~_u + W~_v``); ``model`` ``None``: no error term (a least-squares projection);
    ``acc_rows``: ``W_a D2 / dt^2`` on U (`_acceleration_rows`), ``None``: no such term.
    """

    # ---------------------------------------------------------------- formulation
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
        acc_rows: Any = None,
    ) -> None:
        self.settings = _settings(solver_settings)
        self.N, self.nu, self.ny, self.we2, self.bounds, self.axis0 = N, nu, ny, we2, bounds, axis0
        nU = N * nu
        self.GyT = self.F = None  # error term: E_hat = Gy w + c (sparse) or F U + c (dense)
        P = sparse.diags(2.0 * wd2.reshape(nU))
        A_model = sparse.csc_matrix((0, nU))
        if model is not None and np.any(we2):
            if formulation == "sparse":
                Gy, (A_u, A_w) = _sparse_model_rows(model, N, nu, ny)
                self.GyT = Gy.T.tocsr()
                P_w = 2.0 * (self.GyT @ sparse.diags(we2.reshape(N * ny)) @ Gy)
                P = sparse.block_diag([P, P_w])
                A_model = sparse.hstack([A_u, A_w])
            else:
                self.F = model.F
                P = P + sparse.csc_matrix(2.0 * (self.F.T @ (we2.reshape(-1)[:, None] * self.F)))
        # the acceleration of the change as variables a = W_a D2 (U - U_j) / dt^2 with cost |a|^2:
        # equality rows keep P diagonal in them (W_a^2 D2^T D2 / dt^4 in P is ill-conditioned)
        self.Da = acc_rows
        n_a = 0 if self.Da is None else self.Da.shape[0]
        n_w = P.shape[0] - nU
        if n_a:
            P = sparse.block_diag([P, sparse.identity(n_a) * 2.0])
            A_acc = sparse.hstack([self.Da, sparse.csc_matrix((n_a, n_w)), -sparse.identity(n_a)])
            A_model = sparse.hstack([A_model, sparse.csc_matrix((A_model.shape[0], n_a))])
            A_model = sparse.vstack([A_model, A_acc])
        self.acc_rows = slice(A_model.shape[0] - n_a, A_model.shape[0])
        self.P = sparse.csc_matrix(P)
        self.nz = nz = self.P.shape[0]
        # equality rows on U: (name, axis, sample); on one sample 'last' repeats 'first'
        first, last = bounds.first, bounds.last
        free = np.zeros(nu, bool) if isinstance(first, str) else np.isnan(first)
        self.eq = [("first", i, 0) for i in range(nu) if isinstance(first, str) or ~free[i]]
        self.eq += [
            ("last", i, N - 1)
            for i in range(nu)
            if (isinstance(last, str) or np.isfinite(last[i])) and (N > 1 or free[i])
        ]
        cols = [k * nu + i for _, i, k in self.eq]
        E = sparse.csc_matrix((np.ones(len(cols)), (np.arange(len(cols)), cols)), (len(cols), nz))
        self.A = sparse.vstack([A_model, E], format="csc")  # A_model has nz columns
        self.G_U, self.h, self.labels = _inequality_rows(bounds, N, nu)  # rows on U alone
        self.G = sparse.hstack([self.G_U, sparse.csc_matrix((self.h.size, nz - nU))], format="csc")
        self.h_scale = np.maximum(1.0, np.abs(self.h))
        self._lu: Any = None  # LU factor of the equality-only KKT matrix (False: singular)
        self._solver: clarabel.DefaultSolver | None = None

    # ---------------------------------------------------------------- solving
    def solve(
        self, c: np.ndarray, U_ref: np.ndarray, lin_U: np.ndarray, axis_name: str
    ) -> np.ndarray:
        """Minimiser U ``(N, nu)`` for the error offset ``c`` ``(N, ny)`` and the linear term
        ``lin_U`` ``(N, nu)`` on U (``-2 W~_du U_j - 2 W~_v U_nom``); ``U_ref`` is ``U_j``."""
        N, nu, nU = self.N, self.nu, self.N * self.nu
        first, last = _equality_values(self.bounds, U_ref)
        _precheck(self.bounds, first, last, N, self.axis0)
        q = np.zeros(self.nz)
        q[:nU] = lin_U.reshape(nU)
        wc = 2.0 * (self.we2 * c).reshape(-1)
        if self.GyT is not None:
            q[nU : nU + self.GyT.shape[0]] = self.GyT @ wc
        elif self.F is not None:
            q[:nU] += self.F.T @ wc
        values = {"first": first, "last": last}
        b = np.zeros(self.A.shape[0])
        b[b.size - len(self.eq) :] = [values[name][i] for name, i, _ in self.eq]
        if self.Da is not None:  # a = W_a D2 (U - U_j) / dt^2
            b[self.acc_rows] = self.Da @ U_ref.reshape(nU)
        x = self._equality_optimum(q, b)
        if x is None or np.any(self.G_U @ x[:nU] - self.h > 1e-9 * self.h_scale):
            x = self._interior_point(q, b, axis_name)
        U = x[:nU].reshape(N, nu).copy()
        for name, i, k in self.eq:  # met to solver tolerance: snap them exactly
            U[k, i] = values[name][i]
        slack = self.h - self.G_U @ U.reshape(-1)
        bad = np.flatnonzero(slack < -1e-6 * self.h_scale)
        if bad.size:
            name = next(lab[0] for lab in self.labels if lab[2] <= bad[0] < lab[3])
            raise LearnerError(
                f"QP solution violates '{name}' on {axis_name} by {-slack[bad[0]]:.3g}",
                constraint=name,
            )
        return U

    def _equality_optimum(self, q: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The minimiser with the equality rows only (``x`` ``(nz,)``) from the sparse KKT system,
        or ``None`` when that is singular (e.g. no U weight and inputs the model ignores)."""
        if self._lu is None:
            K = sparse.bmat([[self.P, self.A.T], [self.A, None]], format="csc")
            try:  # COLAMD: a column order whose fill bound holds for any row pivoting
                with warnings.catch_warnings():
                    warnings.simplefilter("error")
                    self._lu = (splinalg.splu(K, permc_spec="COLAMD"), K)
            except (RuntimeError, splinalg.MatrixRankWarning, RuntimeWarning):
                self._lu = False
        if self._lu is False:
            return None
        lu, K = self._lu
        rhs = np.concatenate([-q, b])
        sol = lu.solve(rhs)
        tol = 1e-9 * max(1.0, np.max(np.abs(rhs)))
        if not np.all(np.isfinite(sol)) or np.max(np.abs(K @ sol - rhs)) > tol:
            return None  # a near-singular factor: let the interior-point solver answer
        return sol[: self.nz]

    def _interior_point(self, q: np.ndarray, b_eq: np.ndarray, axis_name: str) -> np.ndarray:
        """The whole QP by the persistent Clarabel solver; raises LearnerError when the answer
        is neither ``Solved`` nor passes the KKT check."""
        n_eq, m = self.A.shape[0], self.h.size
        b = np.concatenate([b_eq, self.h])
        try:
            if self._solver is None:
                cones = [clarabel.ZeroConeT(n_eq)] if n_eq else []
                cones += [clarabel.NonnegativeConeT(m)] if m else []
                P, A = sparse.triu(self.P, format="csc"), sparse.vstack([self.A, self.G])
                solver = clarabel.DefaultSolver(P, q, A.tocsc(), b, cones, self.settings)
                self._solver = solver if solver.is_data_update_allowed() else None
            else:
                solver = self._solver
                solver.update(q=q, b=b)
            sol = solver.solve()
        except Exception as exc:  # the binding raises on malformed data or internal errors
            self._solver = None
            raise LearnerError(f"QP solver failed on {axis_name}: {exc}") from exc
        status, S = sol.status, clarabel.SolverStatus
        if status in (S.PrimalInfeasible, S.AlmostPrimalInfeasible):
            names = sorted({lab[0] for lab in self.labels} | {name for name, _, _ in self.eq})
            raise LearnerError(
                f"constraints infeasible on {axis_name} (solver status {status}); active "
                f"constraints: {', '.join(names)}",
                constraint=",".join(names),
            )
        x, zs = np.asarray(sol.x, dtype=float), np.asarray(sol.z, dtype=float)
        if x.shape != (self.nz,) or not np.all(np.isfinite(x)) or not np.all(np.isfinite(zs)):
            raise LearnerError(f"QP solver returned a non-finite answer on {axis_name} ({status})")
        if status == S.Solved:
            return x
        res = kkt_residuals(self.P, q, self.A, b_eq, self.G, self.h, x, zs[:n_eq], zs[n_eq:])
        if max(res.values()) <= KKT_TOL:
            return x
        worst = ", ".join(f"{k} {v:.1e}" for k, v in res.items())
        raise LearnerError(
            f"QP solver failed on {axis_name}: status {status} after {sol.iterations} "
            f"iterations and the KKT check does not pass ({worst}; limit {KKT_TOL:g})",
            details={"status": str(status), "iterations": int(sol.iterations), **res},
        )


class InputQP:
    """The input-update QP for one model, weights and constraints; reusable across iterations.

    ``formulation``: ``"auto"`` (sparse when a state space exists, else dense), ``"sparse"`` or
    ``"dense"``. ``solver_settings``: Clarabel settings over ``SOLVER_SETTINGS`` (e.g.
    ``{"max_iter": 50}``). ``threads``: solve the per-axis QPs of a decoupled model on this many
    threads. ``solve(c, U_ref, U_nom)`` returns ``argmin J`` as ``(N, nu)``.
    """

    def __init__(
        self,
        model: LiftedModel,
        weights: Weights | None = None,
        constraints: InputConstraints | None = None,
        formulation: str = "auto",
        solver_settings: dict[str, Any] | None = None,
        threads: int = 1,
    ) -> None:
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads: must be a positive integer, got {threads!r}")
        weights = weights or Weights()
        if not isinstance(weights, Weights):
            raise ValueError(f"weights: expected Weights, got {type(weights).__name__}")
        N, nu, ny = model.n_samples, model.nu, model.ny
        self.model, self.N, self.nu, self.ny, self.threads = model, N, nu, ny, threads
        self.we2 = broadcast_weight("weights.e", weights.e, N, ny) ** 2
        self.wdu2 = broadcast_weight("weights.du", weights.du, N, nu) ** 2
        self.wu2 = broadcast_weight("weights.u", weights.u, N, nu) ** 2
        self.wv2 = broadcast_weight("weights.v", weights.v, N, nu) ** 2
        wa = nonnegative("weights.acc", weights.acc)
        if wa.ndim > 1 or (wa.ndim == 1 and wa.shape != (nu,)):
            raise ValueError(f"weights.acc: expected a scalar or ({nu},) per axis, got {wa.shape}")
        wa = np.broadcast_to(wa, (nu,))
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
                ([i], _AxisQP(b, N, 1, 1, self.we2[:, [i]], wd2[:, [i]], self.bounds.axis(i),
                              formulation, i, solver_settings,
                              _acceleration_rows(N, wa[[i]], model.dt)))
                for i, b in enumerate(model.blocks)
            ]  # fmt: skip
        else:
            part = _AxisQP(model, N, nu, ny, self.we2, wd2, self.bounds, formulation, 0,
                           solver_settings, _acceleration_rows(N, wa, model.dt))  # fmt: skip
            self.parts = [(list(range(nu)), part)]
        self._pool: ThreadPoolExecutor | None = None

    def solve(self, c: Any, U_ref: Any, U_nom: Any) -> np.ndarray:
        """``c`` ``(N, ny)``: the error offset in ``E_hat = F U + c``; ``U_ref`` ``(N, nu)``: the
        current input ``U_j`` (``W_du`` term, ``"keep"`` equalities); ``U_nom`` ``(N, nu)``."""
        N, nu, ny = self.N, self.nu, self.ny
        c = as_finite("c", c, (N, ny))
        U_ref = as_finite("U", U_ref, (N, nu))
        U_nom = as_finite("U_nom", U_nom, (N, nu))
        lin_U = -2.0 * (self.wdu2 * U_ref + self.wv2 * U_nom)
        split = len(self.parts) > 1

        def run(item: tuple[list[int], _AxisQP]) -> np.ndarray:
            axes, part = item
            name = f"axis {axes[0]}" if split else "all axes"
            return part.solve(c[:, axes] if split else c, U_ref[:, axes], lin_U[:, axes], name)

        if self.threads > 1 and split:  # Clarabel releases the GIL while solving
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=self.threads)
            results = list(self._pool.map(run, self.parts))
        else:
            results = [run(item) for item in self.parts]
        out = np.empty((N, nu))
        for (axes, _), U_part in zip(self.parts, results, strict=True):
            out[:, axes] = U_part
        return out


def project_onto_constraints(
    U: Any, constraints: InputConstraints | None, dt: float | None, U_ref: Any = None
) -> np.ndarray:
    """Closest input to ``U`` ``(N, nu)`` (least squares) that meets ``constraints``; ``"keep"``
    equalities hold the samples of ``U_ref`` (default ``U``)."""
    U = as_finite("U", U)
    if U.ndim != 2:
        raise ValueError(f"U: expected shape (N, nu), got {U.shape}")
    N, nu = U.shape
    U_ref = U if U_ref is None else as_finite("U_ref", U_ref, (N, nu))
    bounds = resolve_constraints(constraints, nu, dt)
    out = np.empty_like(U)
    for i in range(nu):
        qp = _AxisQP(None, N, 1, 1, np.zeros((N, 1)), np.ones((N, 1)), bounds.axis(i), "dense", i)
        out[:, [i]] = qp.solve(np.zeros((N, 1)), U_ref[:, [i]], -2.0 * U[:, [i]], f"axis {i}")
    return out


__all__ = [
    "InputConstraints",
    "InputQP",
    "Weights",
    "constraint_violation",
    "kkt_residuals",
    "project_onto_constraints",
    "resolve_constraints",
]
