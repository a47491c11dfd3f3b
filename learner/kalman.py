"""Iteration-domain Kalman filter of the repetitive disturbance (eqs. 2.36-2.52, 2.57).

Stochastic model (eq. 2.29): ``D_{j+1} = D_j + Omega_j``, ``E_j = F V_j + D_j + M_j`` with
``Omega_j ~ N(0, Sigma_j)`` and ``M_j ~ N(0, H_j)``. With ``z_j := E_j - F V_j`` the filter is
(eqs. 2.48-2.50)::

    K_j     = P_j (P_j + H_j)^-1
    D_{j+1} = D_j + K_j (z_j - D_j)
    P_{j+1} = (I - K_j) P_j + Sigma_j

``P_0 = p0 I`` (eq. 2.54), ``Sigma_j = S_E (sigma_j I) S_E^T``, ``H_j = S_H (eta_j I) S_H^T``
(eqs. 2.55-2.57). Disturbances are time-major ``(N, ny)``; covariances act on their row-major
lifting (length ``n = N * ny``).

Representation: when ``S_E`` and ``S_H`` are absent, scalars or diagonals (given as ``(n,)`` or
``(N, ny)`` arrays), every covariance stays diagonal - with scalars, P stays ``p I`` - and the
filter works elementwise on a diagonal (the fast path, O(n) per update). A full ``S_E`` / ``S_H``
matrix, or ``full=True``, selects the general matrix path (O(n^3)); both give the same numbers
where both apply (tested).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from learner.checks import as_finite, nonnegative

Schedule = float | Sequence[float] | Callable[[int], float]


@dataclass(frozen=True)
class KalmanParams:
    """Kalman design parameters (Table 2.1; reference values of Table 3.1 as defaults).

    ``p0``: initial variance of the disturbance estimate [m^2] (``P_0 = p0 I``).
    ``sigma``: variance of the disturbance change per iteration [m^2]; a constant, a sequence
    ``sigma_0, sigma_1, ...`` (the last value holds afterwards) or a callable ``j -> sigma_j``.
    ``eta``: measurement-noise variance [m^2]; constant, sequence or callable like ``sigma``.
    ``S_E``, ``S_H``: optional scalings of eq. 2.57 (scalar, diagonal ``(N*ny,)``/``(N, ny)`` or
    full ``(N*ny, N*ny)`` matrix). ``full``: force the general matrix path.
    """

    p0: float = 100.0
    sigma: Schedule = 0.1
    eta: Schedule = 0.01
    S_E: Any = None
    S_H: Any = None
    full: bool = False


def schedule_value(name: str, schedule: Schedule, j: int) -> float:
    """Value of a constant / sequence / callable schedule at iteration ``j`` (checked >= 0)."""
    if callable(schedule):
        value = schedule(j)
    elif np.ndim(schedule) == 0:
        value = schedule
    else:
        seq = list(schedule)
        if not seq:
            raise ValueError(f"{name}: empty schedule")
        value = seq[min(j, len(seq) - 1)]
    value = float(
        nonnegative(f"{name}[{j}]" if np.ndim(schedule) or callable(schedule) else name, value)
    )
    return value


def _check_schedule(name: str, schedule: Schedule) -> None:
    if callable(schedule):
        schedule_value(name, schedule, 0)
        return
    values = np.atleast_1d(as_finite(name, schedule))
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"{name}: expected a scalar, a sequence or a callable")
    nonnegative(name, values)


class IterationKalman:
    """Kalman filter of the disturbance ``D`` ``(N, ny)``; see the module docstring."""

    def __init__(self, n_samples: int, ny: int, params: KalmanParams, D0: Any = None) -> None:
        self.n_samples, self.ny = int(n_samples), int(ny)
        self.n = self.n_samples * self.ny
        p0 = float(nonnegative("p0", params.p0))
        _check_schedule("sigma", params.sigma)
        _check_schedule("eta", params.eta)
        self.params = params
        self._SE = self._scaling("S_E", params.S_E)
        self._SH = self._scaling("S_H", params.S_H)
        self.full = bool(params.full) or any(
            s is not None and s.ndim == 2 for s in (self._SE, self._SH)
        )
        self.D = (
            np.zeros((self.n_samples, self.ny))
            if D0 is None
            else as_finite("D0", D0, (self.n_samples, self.ny)).copy()
        )
        self.j = 0
        self.gain: float | np.ndarray | None = None  # K of the last update
        # P: float (p I), (n,) diagonal, or (n, n) full
        self.P: float | np.ndarray = np.eye(self.n) * p0 if self.full else p0

    def _scaling(self, name: str, value: Any) -> np.ndarray | None:
        if value is None:
            return None
        arr = as_finite(name, value)
        if arr.ndim == 0:
            return arr
        if arr.shape in ((self.n,), (self.n_samples, self.ny)):
            return arr.reshape(self.n)
        if arr.shape == (self.n, self.n):
            return arr
        raise ValueError(
            f"{name}: expected a scalar, ({self.n},), ({self.n_samples}, {self.ny}) or "
            f"({self.n}, {self.n}), got {arr.shape}"
        )

    def _cov(self, scale: float, S: np.ndarray | None) -> float | np.ndarray:
        """``S (scale I) S^T`` in the current representation."""
        if S is None:
            return np.eye(self.n) * scale if self.full else scale
        if S.ndim == 2:
            return scale * (S @ S.T)
        d = scale * S**2  # scalar or (n,) diagonal
        if self.full:
            return np.diag(np.broadcast_to(d, (self.n,)).astype(float))
        return d

    def noise(self, j: int | None = None) -> tuple[float | np.ndarray, float | np.ndarray]:
        """``(Sigma_j, H_j)`` in the current representation."""
        j = self.j if j is None else j
        sigma = schedule_value("sigma", self.params.sigma, j)
        eta = schedule_value("eta", self.params.eta, j)
        return self._cov(sigma, self._SE), self._cov(eta, self._SH)

    def update(self, z: Any) -> np.ndarray:
        """One iteration with observation ``z_j = E_j - F V_j`` ``(N, ny)``; returns the
        prediction ``D_{j+1}`` ``(N, ny)`` and advances ``j``."""
        z = as_finite("z", z, (self.n_samples, self.ny))
        Sigma, H = self.noise()
        P = self.P
        if self.full:
            S = P + H
            S = 0.5 * (S + S.T)
            # K = P S^-1  <=>  K^T = S^-1 P (P, S symmetric)
            K = linalg.solve(S, P, assume_a="pos").T
            self.D = self.D + self._apply(K, z - self.D)
            P_new = (np.eye(self.n) - K) @ P + Sigma
            self.P = 0.5 * (P_new + P_new.T)
        else:
            denom = P + H
            if np.any(np.asarray(denom) <= 0):
                raise ValueError("p0, eta: P + H must be > 0 (p0 and eta both zero)")
            K = P / denom  # scalar or (n,)
            self.D = self.D + self._apply(K, z - self.D)
            self.P = (1.0 - K) * P + Sigma
        self.gain = K
        self.j += 1
        return self.D.copy()

    def _apply(self, K: float | np.ndarray, v: np.ndarray) -> np.ndarray:
        """``K v`` (N, ny) for a gain K: scalar, (n,) diagonal or (n, n)."""
        flat = v.reshape(self.n)
        out = K @ flat if np.ndim(K) == 2 else K * flat
        return out.reshape(self.n_samples, self.ny)

    def apply_gain(self, v: Any) -> np.ndarray:
        """``K_j v`` (N, ny) with the gain of the last update (to filter another signal of the
        same trials alike, e.g. the start response of `learner.algorithms`)."""
        if self.gain is None:
            raise ValueError("v: no update yet, so no gain")
        return self._apply(self.gain, as_finite("v", v, (self.n_samples, self.ny)))

    @property
    def variance(self) -> np.ndarray:
        """Diagonal of P as ``(N, ny)``."""
        if self.full:
            d = np.diag(self.P)
        else:
            d = np.broadcast_to(np.asarray(self.P, dtype=float), (self.n,))
        return d.reshape(self.n_samples, self.ny).copy()

    @property
    def covariance_matrix(self) -> np.ndarray:
        """P as a dense ``(N*ny, N*ny)`` matrix (built on request)."""
        if self.full:
            return self.P.copy()
        return np.diag(np.broadcast_to(np.asarray(self.P, dtype=float), (self.n,)).copy())

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"D_hat": self.D.copy(), "P": np.array(self.P, dtype=float), "j": np.array(self.j)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        D = as_finite("state['D_hat']", state["D_hat"], (self.n_samples, self.ny))
        P = as_finite("state['P']", state["P"])
        # a full P is a covariance matrix: symmetric with a non-negative diagonal
        nonnegative("state['P'] (diagonal)", np.diagonal(P) if P.ndim == 2 else P)
        if P.ndim == 2 and not np.allclose(P, P.T, rtol=0.0, atol=1e-12 * np.max(np.abs(P))):
            raise ValueError("state['P']: a full covariance must be symmetric")
        valid = {(self.n, self.n)} if self.full else {(), (self.n,)}
        if P.shape not in valid:
            raise ValueError(
                f"state['P']: shape {P.shape} does not match this filter ({sorted(valid)})"
            )
        self.D = D.copy()
        self.P = float(P) if P.ndim == 0 else P.copy()
        self.j = int(state["j"])
