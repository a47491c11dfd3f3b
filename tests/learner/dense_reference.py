"""An independent reference for the input QP: built densely from the lifted ``F`` and
``np.diff`` rows (nothing from ``learner.qp``), solved by a dual active-set method (quadprog),
and a KKT certificate of any answer with multipliers recovered by a bounded least squares
(``scipy.optimize.lsq_linear``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import quadprog
from scipy import optimize


@dataclass
class DenseQP:
    """``J(u) = 1/2 u^T H u + f^T u + const`` (lifted row-major ``u``) with ``A u = b`` and
    ``G u <= h``: the cost of eq. 2.60 with diagonal weights (squared, ``(N, n)`` arrays)."""

    H: np.ndarray
    f: np.ndarray
    const: float
    A: np.ndarray
    b: np.ndarray
    G: np.ndarray
    h: np.ndarray

    def cost(self, U: np.ndarray) -> float:
        u = np.asarray(U, float).reshape(-1)
        return float(0.5 * u @ self.H @ u + self.f @ u + self.const)


def dense_qp(
    F, c, U_ref, U_nom, we2, wdu2, wu2, wv2, u_abs, du, d2, first, last, wa2=None, dt=1.0
) -> DenseQP:
    """The QP of ``|W_e (F u + c)|^2 + |W_du (u - U_ref)|^2 + |W_u u|^2 + |W_v (u - U_nom)|^2
    + sum_i wa2_i |np.diff(u_i - U_ref_i, 2) / dt^2|^2`` (``wa2`` ``(nu,)``, None: no such term).

    ``F`` ``(N ny, N nu)``; ``c`` ``(N, ny)``; weights squared ``(N, ny)`` / ``(N, nu)``;
    per-axis bounds ``u_abs`` [m], ``du`` [m per sample], ``d2`` [m per sample^2] ``(nu,)``
    (inf: none); ``first`` / ``last`` ``(nu,)`` values of u(0) / u(N-1) (NaN: free)."""
    N, nu = U_ref.shape
    we, wd = we2.reshape(-1), (wdu2 + wu2 + wv2).reshape(-1)
    H = 2.0 * (F.T @ (we[:, None] * F) + np.diag(wd))
    f = 2.0 * F.T @ (we * c.reshape(-1)) - 2.0 * (wdu2 * U_ref + wv2 * U_nom).reshape(-1)
    const = float(we @ c.reshape(-1) ** 2 + (wdu2 * U_ref**2 + wv2 * U_nom**2).sum())
    for i in range(nu if wa2 is not None else 0):
        S = np.zeros((N, N * nu))
        S[np.arange(N), np.arange(N) * nu + i] = 1.0
        M = np.sqrt(wa2[i]) * np.diff(S, 2, 0) / dt**2  # weighted acceleration of u_i
        r = M @ U_ref.reshape(-1)
        H += 2.0 * M.T @ M
        f -= 2.0 * M.T @ r
        const += float(r @ r)
    rows, h, A, b = [], [], [], []
    for i in range(nu):
        S = np.zeros((N, N * nu))
        S[np.arange(N), np.arange(N) * nu + i] = 1.0  # picks u_i(0..N-1)
        for M, bound in ((S, u_abs[i]), (np.diff(S, axis=0), du[i]), (np.diff(S, 2, 0), d2[i])):
            if np.isfinite(bound) and M.shape[0]:
                rows += [M, -M]
                h.append(np.full(2 * M.shape[0], bound))
        for k, val in ((0, first[i]), (N - 1, last[i])):
            if np.isfinite(val) and not (N == 1 and k == N - 1 and np.isfinite(first[i])):
                A.append(S[k])
                b.append(val)
    n = N * nu
    return DenseQP(
        H,
        f,
        const,
        np.array(A).reshape(-1, n),
        np.array(b, float),
        np.vstack(rows) if rows else np.zeros((0, n)),
        np.concatenate(h) if h else np.zeros(0),
    )


def solve_reference(qp: DenseQP) -> np.ndarray:
    """The exact minimiser ``u`` ``(N nu,)`` by the dual active-set method of Goldfarb and
    Idnani (``quadprog``, dense Cholesky): a solver of another kind than the interior point
    under test, exact at its final active set."""
    C = np.vstack([qp.A, -qp.G]).T  # quadprog: C^T u >= b, the first meq rows equalities
    return quadprog.solve_qp(qp.H, -qp.f, C, np.concatenate([qp.b, -qp.h]), qp.b.size)[0]


def kkt_certificate(qp: DenseQP, U: np.ndarray, active_tol: float = 1e-6) -> dict[str, float]:
    """KKT residuals of the answer ``U``: multipliers ``y`` (free) for the equalities and
    ``z >= 0`` for the rows within ``active_tol`` [m] of their bound (0 elsewhere, so
    complementarity is ``max z_i slack_i``) minimise the stationarity residual
    ``|H u + f + A^T y + G^T z|``; returned relative to ``1 + |H u| + |f|``, with the largest
    violation of the rows, the smallest multiplier and the complementarity."""
    u = np.asarray(U, float).reshape(-1)
    g = qp.H @ u + qp.f
    slack = qp.h - qp.G @ u
    act = np.flatnonzero(slack <= active_tol)
    M = np.hstack([qp.A.T, qp.G[act].T])
    p = qp.b.size
    lo = np.concatenate([np.full(p, -np.inf), np.zeros(act.size)])
    if M.shape[1]:
        lam = optimize.lsq_linear(M, -g, bounds=(lo, np.inf), method="bvls", tol=1e-15).x
    else:
        lam = np.zeros(0)
    z = np.zeros(qp.h.size)
    z[act] = lam[p:]
    scale = 1.0 + max(np.max(np.abs(qp.H @ u)), np.max(np.abs(qp.f)))
    return {
        "stationarity": float(np.max(np.abs(g + M @ lam))) / scale,
        "feasibility": max(
            float(np.max(np.abs(qp.A @ u - qp.b), initial=0.0)),
            float(np.max(-slack, initial=0.0)),
        ),
        "min_multiplier": float(np.min(z, initial=0.0)),
        "complementarity": float(np.max(z * np.abs(slack), initial=0.0)),
        "binding": int(np.count_nonzero(slack <= 1e-7)),
    }
