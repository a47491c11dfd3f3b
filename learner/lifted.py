"""Lifted (trial-domain) models: inputs u(0..N-1) -> outputs y(1..N) (eqs. 2.2-2.15).

Conventions: signals are time-major arrays ``(N, n_axes)``; a lifted vector is their row-major
flattening, ``U[k * nu + i] = u_i(k)``, so the dense lifted matrix ``F`` has shape
``(N * ny, N * nu)`` with block ``(k, m)`` (``ny x nu``) mapping ``u(m)`` to ``y(k + 1)``.

A model is one of
- a discrete state space ``x(k+1) = A(k) x(k) + B(k) u(k)``, ``y(k+1) = C(k+1) x(k+1)``
  (strictly proper; LTI or LTV), kept as matrices because the sparse QP uses them;
- Markov parameters ``G_k = C A^k B`` (LTI, no state);
- a decoupled set of SISO models, one per axis (``u_i`` drives only ``y_i``), kept as blocks so no
  dense ``(N * ny)^2`` matrix is built unless :attr:`LiftedModel.F` is asked for.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import linalg, signal

from learner.checks import as_finite, as_signal


def _matrices(name: str, value: Any, n_samples: int, ndim_rows: int | None = None) -> np.ndarray:
    """A constant matrix (2-D) or a sequence of ``n_samples`` matrices (3-D)."""
    if isinstance(value, list | tuple) and len(value) > 0 and np.ndim(value[0]) == 2:
        arr = as_finite(name, np.stack([np.asarray(v, dtype=float) for v in value]))
    else:
        arr = as_finite(name, value)
    if arr.ndim == 2:
        return arr
    if arr.ndim == 3:
        if arr.shape[0] != n_samples:
            raise ValueError(
                f"{name}: a time-varying model needs {n_samples} matrices, got {arr.shape[0]}"
            )
        return arr
    raise ValueError(f"{name}: expected a matrix or a sequence of matrices, got shape {arr.shape}")


class LiftedModel:
    """Nominal lifted model ``Y = F U + D0(x0)`` over one trial of ``n_samples`` samples.

    Build with :meth:`from_state_space`, :meth:`from_transfer_functions` or :meth:`from_markov`.
    Attributes: ``nu``, ``ny``, ``nx`` (0 without a state space), ``n_samples`` (N), ``dt`` [s]
    (``None`` if unknown), ``blocks`` (per-axis SISO models of a decoupled model, else ``None``),
    ``delays`` (input delay in whole samples per axis for transfer-function models, else ``None``).
    """

    def __init__(
        self,
        *,
        n_samples: int,
        nu: int,
        ny: int,
        dt: float | None = None,
        A: np.ndarray | None = None,
        B: np.ndarray | None = None,
        C: np.ndarray | None = None,
        markov: np.ndarray | None = None,
        blocks: list[LiftedModel] | None = None,
        delays: list[int] | None = None,
    ) -> None:
        self.n_samples = int(n_samples)
        self.nu = int(nu)
        self.ny = int(ny)
        self.dt = None if dt is None else float(dt)
        self.A, self.B, self.C = A, B, C
        self._markov = markov
        self.blocks = blocks
        self.delays = delays
        self._F: np.ndarray | None = None
        if blocks is not None:
            self.nx = sum(b.nx for b in blocks)
        else:
            self.nx = 0 if A is None else int(A.shape[-1])

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_state_space(
        cls, A: Any, B: Any, C: Any, n_samples: int, dt: float | None = None
    ) -> LiftedModel:
        """Discrete, strictly proper state space (eq. 2.1 / 2.5).

        ``A`` (nx, nx), ``B`` (nx, nu), ``C`` (ny, nx), each either constant or a sequence of N
        matrices: ``A(0..N-1)``, ``B(0..N-1)`` and ``C(1..N)`` (``C[k]`` is the output matrix of
        ``y(k+1)``). ``dt`` [s] is the sample time (optional, used by constraints).
        """
        N = _check_n(n_samples)
        A = _matrices("A", A, N)
        B = _matrices("B", B, N)
        C = _matrices("C", C, N)
        nx = A.shape[-1]
        if A.shape[-2] != nx:
            raise ValueError(f"A: must be square, got {A.shape[-2:]}")
        if B.shape[-2] != nx:
            raise ValueError(f"B: expected {nx} rows (nx), got {B.shape[-2]}")
        if C.shape[-1] != nx:
            raise ValueError(f"C: expected {nx} columns (nx), got {C.shape[-1]}")
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be > 0, got {dt}")
        return cls(n_samples=N, nu=B.shape[-1], ny=C.shape[-2], dt=dt, A=A, B=B, C=C)

    @classmethod
    def from_transfer_functions(
        cls,
        tfs: Sequence[tuple[Any, Any, float]],
        dt: float,
        n_samples: int,
        fractional_delay: str = "round",
    ) -> LiftedModel:
        """Decoupled MIMO model from one continuous SISO transfer function per axis.

        ``tfs[i] = (num, den, delay_s)``: polynomial coefficients in s (highest power first) of
        the strictly proper closed loop ``u_i -> y_i`` and its input delay [s]. Each is discretised
        with a zero-order hold (``scipy.signal.cont2discrete``) at ``dt`` [s]; the delay becomes
        whole samples of input held in extra states (a shift register).

        ``fractional_delay``: ``"round"`` (default) applies ``round(delay_s / dt)`` samples, so a
        fractional remainder is rounded to the nearest sample (timing error <= dt / 2; no Pade or
        Thiran filter); ``"exact"`` keeps it exactly: the ZOH of a delayed input splits over two
        consecutive input samples (modified z-transform, ``x(k+1) = Phi x + G0 u(k-d+1) +
        G1 u(k-d)``). :attr:`delays` holds the whole-sample delays (``ceil`` for ``"exact"``).
        """
        if fractional_delay not in ("round", "exact"):
            raise ValueError(
                f"fractional_delay: expected 'round' or 'exact', got {fractional_delay!r}"
            )
        N = _check_n(n_samples)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be > 0, got {dt}")
        if len(tfs) == 0:
            raise ValueError("tfs: need at least one (num, den, delay_s) entry")
        blocks: list[LiftedModel] = []
        delays: list[int] = []
        for i, entry in enumerate(tfs):
            try:
                num, den, delay_s = entry
            except (TypeError, ValueError):
                raise ValueError(f"tfs[{i}]: expected (num, den, delay_s)") from None
            num = np.atleast_1d(as_finite(f"tfs[{i}].num", num))
            den = np.atleast_1d(as_finite(f"tfs[{i}].den", den))
            delay_s = float(as_finite(f"tfs[{i}].delay_s", delay_s))
            if delay_s < 0:
                raise ValueError(f"tfs[{i}].delay_s: must be >= 0, got {delay_s}")
            num = np.trim_zeros(num, "f")
            den = np.trim_zeros(den, "f")
            if den.size == 0 or num.size == 0:
                raise ValueError(f"tfs[{i}]: numerator and denominator must be non-zero")
            if num.size >= den.size:
                raise ValueError(f"tfs[{i}]: transfer function must be strictly proper")
            Ac, Bc, Cc, Dc = signal.tf2ss(num, den)
            steps = delay_s / dt
            if fractional_delay == "exact" and abs(steps - round(steps)) > 1e-9:
                d = int(np.ceil(steps))
                Ad, Bd, Cd = _exact_delay_zoh(Ac, Bc, Cc, dt, delay_s, d)
            else:
                d = round(steps)
                Ad, Bd, Cd, _, _ = signal.cont2discrete((Ac, Bc, Cc, Dc), dt, method="zoh")
                Ad, Bd, Cd = _add_input_delay(Ad, Bd, Cd, d)
            blocks.append(cls(n_samples=N, nu=1, ny=1, dt=dt, A=Ad, B=Bd, C=Cd))
            delays.append(d)
        return cls(n_samples=N, nu=len(blocks), ny=len(blocks), dt=dt, blocks=blocks, delays=delays)

    @classmethod
    def from_markov(
        cls, markov: Any, n_samples: int | None = None, dt: float | None = None
    ) -> LiftedModel:
        """LTI model from Markov parameters ``markov[k] = C A^k B`` (impulse response), shape
        ``(N, ny, nu)`` (``(N,)`` for SISO). ``markov[0]`` maps ``u(k)`` to ``y(k+1)``. If
        ``ny == nu`` and every off-diagonal entry is zero the model is kept as decoupled blocks.
        """
        h = as_finite("markov", markov)
        if h.ndim == 1:
            h = h[:, None, None]
        if h.ndim != 3:
            raise ValueError(f"markov: expected shape (N, ny, nu), got {h.shape}")
        N = h.shape[0] if n_samples is None else _check_n(n_samples)
        if h.shape[0] < N:
            raise ValueError(f"markov: need at least n_samples={N} parameters, got {h.shape[0]}")
        h = h[:N]
        ny, nu = h.shape[1:]
        if ny == nu and ny > 1 and not np.any(h[:, ~np.eye(ny, dtype=bool)]):
            blocks = [
                cls(n_samples=N, nu=1, ny=1, dt=dt, markov=h[:, i : i + 1, i : i + 1].copy())
                for i in range(ny)
            ]
            return cls(n_samples=N, nu=nu, ny=ny, dt=dt, blocks=blocks)
        return cls(n_samples=N, nu=nu, ny=ny, dt=dt, markov=h.copy())

    # ------------------------------------------------------------------ properties
    @property
    def has_state_space(self) -> bool:
        """True when every part has (A, B, C) matrices (the sparse QP can be used)."""
        if self.blocks is not None:
            return all(b.has_state_space for b in self.blocks)
        return self.A is not None

    @property
    def time_varying(self) -> bool:
        if self.blocks is not None:
            return any(b.time_varying for b in self.blocks)
        return self.A is not None and (self.A.ndim == 3 or self.B.ndim == 3 or self.C.ndim == 3)

    def A_at(self, k: int) -> np.ndarray:
        return self.A[k] if self.A.ndim == 3 else self.A

    def B_at(self, k: int) -> np.ndarray:
        return self.B[k] if self.B.ndim == 3 else self.B

    def C_at(self, k: int) -> np.ndarray:
        """Output matrix of ``y(k+1)`` (k = 0..N-1)."""
        return self.C[k] if self.C.ndim == 3 else self.C

    @property
    def markov(self) -> np.ndarray:
        """Markov parameters ``(N, ny, nu)`` of an LTI model (``markov[k] = C A^k B``)."""
        if self._markov is not None:
            return self._markov
        if self.blocks is not None:
            h = np.zeros((self.n_samples, self.ny, self.nu))
            for i, b in enumerate(self.blocks):
                h[:, i, i] = b.markov[:, 0, 0]
            return h
        if self.time_varying:
            raise ValueError("markov: a time-varying model has no Markov parameters")
        h = np.empty((self.n_samples, self.ny, self.nu))
        AkB = self.B.copy()
        for k in range(self.n_samples):
            h[k] = self.C @ AkB
            AkB = self.A @ AkB
        self._markov = h
        return h

    @property
    def F(self) -> np.ndarray:
        """Dense lifted matrix ``(N * ny, N * nu)`` (row-major lifting), built on first use."""
        if self._F is None:
            self._F = self._dense_blocks().reshape(
                self.n_samples * self.ny, self.n_samples * self.nu
            )
        return self._F

    def _dense_blocks(self) -> np.ndarray:
        N, ny, nu = self.n_samples, self.ny, self.nu
        F4 = np.zeros((N, ny, N, nu))
        if self.blocks is not None:
            for i, b in enumerate(self.blocks):
                F4[:, i, :, i] = b.F
            return F4
        if self.A is None or not self.time_varying:
            h = self.markov
            for m in range(N):
                F4[m:, :, m, :] = h[: N - m]
            return F4
        for m in range(N):  # LTV: propagate B(m) forward from x(m+1)
            x = self.B_at(m)
            for k in range(m, N):
                if k > m:
                    x = self.A_at(k) @ x
                F4[k, :, m, :] = self.C_at(k) @ x
        return F4

    def axis_F(self, i: int) -> np.ndarray:
        """Dense ``(N, N)`` lifted matrix of axis ``i`` of a decoupled model."""
        if self.blocks is None:
            raise ValueError("axis_F: the model is not decoupled")
        return self.blocks[i].F

    # ------------------------------------------------------------------ responses
    def predict(self, U: Any, x0: Any = None) -> np.ndarray:
        """Output ``y(1..N)`` ``(N, ny)`` for input ``u(0..N-1)`` ``(N, nu)`` and initial state
        ``x0`` ``(nx,)`` (zero when ``None``)."""
        U = as_signal("U", U, self.n_samples, self.nu)
        if self.blocks is not None:
            x0s = self._split_state(x0)
            return np.column_stack(
                [b.predict(U[:, i : i + 1], x0s[i])[:, 0] for i, b in enumerate(self.blocks)]
            )
        if self.A is None:
            if x0 is not None:
                raise ValueError("x0: a Markov-parameter model has no state")
            return self._convolve(U)
        if not self.time_varying:
            # LTI: convolution with the cached Markov parameters, O(N log N)
            Y = self._convolve(U)
            return Y if x0 is None else Y + self.free_response(x0)
        x = np.zeros(self.nx) if x0 is None else as_finite("x0", x0, (self.nx,))
        Y = np.empty((self.n_samples, self.ny))
        for k in range(self.n_samples):
            x = self.A_at(k) @ x + self.B_at(k) @ U[k]
            Y[k] = self.C_at(k) @ x
        return Y

    def _convolve(self, U: np.ndarray) -> np.ndarray:
        h = self.markov
        N = self.n_samples
        Y = np.zeros((N, self.ny))
        for i in range(self.ny):
            for c in range(self.nu):
                if np.any(h[:, i, c]):
                    Y[:, i] += signal.oaconvolve(h[:, i, c], U[:, c])[:N]
        return Y

    def free_response(self, x0: Any) -> np.ndarray:
        """Free response ``D0`` ``(N, ny)`` of initial state ``x0`` ``(nx,)`` (eqs. 2.10, 2.14):
        ``y(k) = C(k) A(k-1)...A(0) x0`` for k = 1..N."""
        if not self.has_state_space:
            raise ValueError("x0: the free response needs a state-space model")
        if self.blocks is not None:
            x0s = self._split_state(x0)
            return np.column_stack(
                [b.free_response(x0s[i])[:, 0] for i, b in enumerate(self.blocks)]
            )
        x = as_finite("x0", x0, (self.nx,))
        Y = np.empty((self.n_samples, self.ny))
        for k in range(self.n_samples):
            x = self.A_at(k) @ x
            Y[k] = self.C_at(k) @ x
        return Y

    def equilibrium_state(self, u: Any) -> np.ndarray:
        """State ``(nx,)`` of an LTI model held at constant input ``u`` ``(nu,)``:
        ``x = A x + B u``. Use the difference to the nominal start as ``x0`` of an update."""
        if not self.has_state_space or self.time_varying:
            raise ValueError("u: an equilibrium needs an LTI state-space model")
        u = np.atleast_1d(as_finite("u", u))
        if u.shape != (self.nu,):
            raise ValueError(f"u: expected shape ({self.nu},), got {u.shape}")
        if self.blocks is not None:
            return np.concatenate(
                [b.equilibrium_state(u[i : i + 1]) for i, b in enumerate(self.blocks)]
            )
        return np.linalg.solve(np.eye(self.nx) - self.A, self.B @ u)

    def _split_state(self, x0: Any) -> list[np.ndarray | None]:
        if x0 is None:
            return [None] * len(self.blocks)
        x0 = as_finite("x0", x0, (self.nx,))
        out, start = [], 0
        for b in self.blocks:
            out.append(x0[start : start + b.nx])
            start += b.nx
        return out

    def __repr__(self) -> str:
        kind = (
            "decoupled"
            if self.blocks is not None
            else ("state-space" if self.A is not None else "markov")
        )
        return (
            f"LiftedModel({kind}, N={self.n_samples}, nu={self.nu}, ny={self.ny}, nx={self.nx}, "
            f"dt={self.dt})"
        )


def _check_n(n_samples: Any) -> int:
    if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer) or n_samples < 1:
        raise ValueError(f"n_samples: must be a positive integer, got {n_samples!r}")
    return int(n_samples)


def _add_input_delay(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, d: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Augment ``x(k+1) = A x + B u(k - d)`` with ``d`` states holding ``u(k-1) .. u(k-d)``."""
    if d == 0:
        return A, B, C
    n = A.shape[0]
    Aa = np.zeros((n + d, n + d))
    Aa[:n, :n] = A
    Aa[:n, n + d - 1] = B[:, 0]  # plant driven by the oldest stored input u(k-d)
    for i in range(1, d):
        Aa[n + i, n + i - 1] = 1.0  # shift register
    Ba = np.zeros((n + d, 1))
    Ba[n, 0] = 1.0  # newest stored input u(k)
    Ca = np.hstack([C, np.zeros((C.shape[0], d))])
    return Aa, Ba, Ca


def _exact_delay_zoh(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, h: float, tau: float, d: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH of ``x' = A x + B u(t - tau)`` with ``(d-1) h < tau < d h`` (Astrom & Wittenmark):
    ``x(k+1) = Phi x(k) + G0 u(k-d+1) + G1 u(k-d)`` with ``t' = tau - (d-1) h``,
    ``G0 = int_0^{h-t'} e^{As} ds B``, ``G1 = e^{A(h-t')} int_0^{t'} e^{As} ds B``; the past
    inputs ``u(k-1) .. u(k-d)`` are extra states."""
    n = A.shape[0]

    def phi_gamma(t: float) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n:] = A * t, B * t
        E = linalg.expm(M)
        return E[:n, :n], E[:n, n:]

    t_frac = tau - (d - 1) * h
    Phi, _ = phi_gamma(h)
    Phi_a, G0 = phi_gamma(h - t_frac)
    _, Gt = phi_gamma(t_frac)
    G1 = Phi_a @ Gt
    Aa = np.zeros((n + d, n + d))
    Aa[:n, :n] = Phi
    Aa[:n, n + d - 1] = G1[:, 0]  # u(k-d), the oldest stored input
    Ba = np.zeros((n + d, 1))
    Ba[n, 0] = 1.0  # store u(k)
    if d >= 2:
        Aa[:n, n + d - 2] += G0[:, 0]  # u(k-d+1) is stored too
    else:
        Ba[:n, 0] = G0[:, 0]  # d = 1: u(k-d+1) = u(k) acts directly
    for i in range(1, d):
        Aa[n + i, n + i - 1] = 1.0
    Ca = np.hstack([C, np.zeros((C.shape[0], d))])
    return Aa, Ba, Ca
