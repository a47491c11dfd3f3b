"""ILC algorithms with one interface: K-ILC (eqs. 2.48-2.66), Q-ILC (1.43-1.48 / 2.83), P-type
(1.13-1.14).

Every learner takes a :class:`~learner.lifted.LiftedModel` and the desired output ``y_desired``
``(N, ny)`` (``y(1..N)``, time-major) and offers::

    U0 = ilc.initial_input()              # (N, nu)
    U1 = ilc.update(U0, Y0, x0=None)      # measured Y0 (N, ny) for input U0 -> next input (N, nu)
    ilc.iteration, ilc.disturbance (N, ny), ilc.covariance (N, ny)
    ilc.predicted_output(U) -> (N, ny)    # model prediction of the next trial for input U
    ilc.state_dict() / ilc.load_state_dict(state)   # plain numpy arrays only

The error is ``E = Y - Y_d`` (eq. 2.23; chapter 1 uses the opposite sign). An update either
returns a finite input that meets every constraint or raises (``LearnerError`` for infeasible
constraints / solver failure, ``ValueError`` for bad arguments) and leaves the learner unchanged.

``x0`` (optional, off when ``None``): the initial model state of the trial just flown relative
to the nominal start, estimated from its gate window (``mission.learning.start_state``). It does
not change the update: as in the reference, the disturbance estimate keeps the start's effect
(Delta^0 of eq. 2.18: repeated non-zero initial conditions are part of the repetitive
disturbance). The learner tracks what that effect is, ``R`` (N, ny): the free responses
``D0(x0_j)`` (eqs. 2.10-2.14) of the starts behind its estimate, weighted as the estimate
weights their trials (K-ILC: the same Kalman gains, the prior counting as the first start's;
Q-ILC and P-type: the last trial's). Once the coming trial's start ``x0`` is known (its gate
passed), ``input_for_start(x0)`` solves the update's QP again with ``D0(x0) - R`` added to the
predicted error: only the part of that start that differs from the starts the estimate was made
with is corrected, so a constant bias (the same start every trial) is corrected by nothing.
``predicted_output(U, x0)`` adds the same term.

The reference leaves varying starts to the bound of postulate P3* and corrects nothing. Removing
each trial's whole ``D0(x0_j)`` from its measurement and predicting the next trial from the
nominal start, the literal reading of eqs. 2.10-2.14, is wrong twice for an offset ``b`` that
repeats: the estimate loses ``D0(b)`` although the next trial starts at ``b`` again, and
``D0(b)`` is the model's return to the setpoint, which a persisting bias (a steady wind) does
not make. Before the coming start is known, no correction is possible: with the starts weighted
as the estimate weights them, removing deviations from their mean changes nothing.

A ``LearnerError`` from the QP says why no input was accepted (infeasible constraints, or a
solver answer that is neither ``Solved`` nor passes the KKT check, with its status and
residuals); the caller keeps the previous input and logs the message.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import signal

from learner.checks import as_finite, as_signal, nonnegative
from learner.errors import LearnerError
from learner.kalman import IterationKalman, KalmanParams
from learner.lifted import LiftedModel
from learner.qp import (
    InputConstraints,
    InputQP,
    Weights,
    constraint_violation,
    project_onto_constraints,
)

_OPTIONAL_KEYS = ("start_response", "start_count")
"""State keys a learner saved before the start response existed may lack (then: none known)."""


class _Learner:
    """Shared parts: arguments, nominal/initial input, checks of measurements, state."""

    algorithm = ""

    def __init__(
        self,
        model: LiftedModel,
        y_desired: Any,
        *,
        constraints: InputConstraints | None = None,
        u_nom: Any = None,
        initial: str = "desired",
    ) -> None:
        if not isinstance(model, LiftedModel):
            raise ValueError(f"model: expected a LiftedModel, got {type(model).__name__}")
        self.model = model
        N, nu, ny = model.n_samples, model.nu, model.ny
        self.y_desired = as_signal("y_desired", y_desired, N, ny).copy()
        if u_nom is None:
            if nu != ny:
                raise ValueError("u_nom: required when the model has nu != ny")
            self.u_nom = self.y_desired.copy()
        else:
            self.u_nom = as_signal("u_nom", u_nom, N, nu).copy()
        if initial not in ("desired", "nominal"):
            raise ValueError(f"initial: expected 'desired' or 'nominal', got {initial!r}")
        if initial == "desired" and nu != ny:
            raise ValueError("initial: 'desired' needs nu == ny; use 'nominal'")
        self.initial = initial
        if constraints is not None and not isinstance(constraints, InputConstraints):
            raise ValueError(
                f"constraints: expected InputConstraints, got {type(constraints).__name__}"
            )
        self.constraints = constraints
        self.iteration = 0
        self.last_input: np.ndarray | None = None  # the input returned by the last update
        self._Y_last: np.ndarray | None = None  # last measured output
        self._U_last: np.ndarray | None = None  # the input that produced it
        self.start_response = np.zeros((N, ny))  # R: D0 of the starts behind the data
        self.n_starts = 0  # trials whose start state x0 went into R

    # -- inputs
    def initial_input(self) -> np.ndarray:
        """``U_0`` ``(N, nu)``: ``y_desired`` (default) or ``u_nom`` (``initial="nominal"``),
        projected onto the constraints if it violates them."""
        U0 = (self.y_desired if self.initial == "desired" else self.u_nom).copy()
        if self.constraints is not None:
            viol = constraint_violation(U0, self.constraints, self.model.dt)
            if max(viol.values()) > 1e-9:
                U0 = project_onto_constraints(U0, self.constraints, self.model.dt)
        return U0

    def _measurements(
        self, U: Any, Y: Any, x0: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Checked ``U``, ``Y``, ``E = Y - Y_d`` and ``D0(x0)`` (N, ny) (None without x0)."""
        N = self.model.n_samples
        U = as_signal("U", U, N, self.model.nu)
        Y = as_signal("Y", Y, N, self.model.ny)
        return U, Y, Y - self.y_desired, None if x0 is None else self._free_response(x0)

    def _free_response(self, x0: Any) -> np.ndarray:
        if not self.model.has_state_space:
            raise ValueError("x0: the start-state correction needs a state-space model")
        return self.model.free_response(as_finite("x0", x0, (self.model.nx,)))

    def _commit(
        self, U: np.ndarray, Y: np.ndarray, U_next: np.ndarray, R: np.ndarray | None = None
    ) -> np.ndarray:
        """Keep the trial, the next input and ``R`` (N, ny) (None: unchanged)."""
        if U_next.shape != (self.model.n_samples, self.model.nu) or not np.all(np.isfinite(U_next)):
            raise LearnerError(f"{self.algorithm}: the update produced a non-finite input")
        self._U_last, self._Y_last = U.copy(), Y.copy()
        self.last_input = U_next.copy()
        self.iteration += 1
        if R is not None:
            self.start_response, self.n_starts = R.copy(), self.n_starts + 1
        return U_next

    def start_correction(self, x0: Any) -> np.ndarray | float:
        """``D0(x0) - R`` (N, ny): what a trial starting at ``x0`` (nx,) adds to the predicted
        output (0 for ``None``)."""
        return 0.0 if x0 is None else self._free_response(x0) - self.start_response

    # -- model-based quantities shared by Q-ILC and P-type
    @property
    def disturbance(self) -> np.ndarray:
        """``D = E_j - F V_j`` of the last trial (``(N, ny)``, zeros before the first update)."""
        if self._Y_last is None:
            return np.zeros((self.model.n_samples, self.model.ny))
        return self._Y_last - self.y_desired - self.model.predict(self._U_last - self.u_nom)

    @property
    def covariance(self) -> np.ndarray:
        """Variance of the disturbance estimate ``(N, ny)``: zero (the measurement is trusted)."""
        return np.zeros((self.model.n_samples, self.model.ny))

    def predicted_output(self, U: Any, x0: Any = None) -> np.ndarray:
        """``Y_j + F (U - U_j)`` (eq. 2.83) ``(N, ny)``; ``Y_d + F (U - U_nom)`` before any data;
        for a trial starting at ``x0`` (nx,) plus ``start_correction(x0)``."""
        U = as_signal("U", U, self.model.n_samples, self.model.nu)
        if self._Y_last is None:
            return self.y_desired + self.model.predict(U - self.u_nom) + self.start_correction(x0)
        return self._Y_last + self.model.predict(U - self._U_last) + self.start_correction(x0)

    # -- state
    def _base_state(self) -> dict[str, np.ndarray]:
        N, nu, ny = self.model.n_samples, self.model.nu, self.model.ny
        has = self._Y_last is not None
        return {
            "algorithm": np.array(self.algorithm),
            "iteration": np.array(self.iteration),
            "has_data": np.array(has),
            "last_input": self.last_input.copy()
            if self.last_input is not None
            else np.zeros((N, nu)),
            "measured_input": self._U_last.copy() if has else np.zeros((N, nu)),
            "measured_output": self._Y_last.copy() if has else np.zeros((N, ny)),
            "start_response": self.start_response.copy(),
            "start_count": np.array(self.n_starts),
        }

    def _check_algorithm(self, state: dict[str, Any]) -> None:
        if "algorithm" not in state:
            raise ValueError("state: missing key 'algorithm'")
        algo = str(np.asarray(state["algorithm"]))
        if algo != self.algorithm:
            raise ValueError(f"state['algorithm']: is {algo!r}, this learner is {self.algorithm!r}")

    def state_dict(self) -> dict[str, np.ndarray]:
        """The learner's state as plain arrays (``np.savez``-able, no pickling needed)."""
        return self._base_state()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (also from ``np.load``); raises ValueError on mismatch."""
        self._check_algorithm(state)
        for key in self._base_state():
            if key not in state and key not in _OPTIONAL_KEYS:
                raise ValueError(f"state: missing key {key!r}")
        N, nu, ny = self.model.n_samples, self.model.nu, self.model.ny
        iteration = int(np.asarray(state["iteration"]))
        if iteration < 0:
            raise ValueError(f"state['iteration']: must be >= 0, got {iteration}")
        has = bool(np.asarray(state["has_data"]))
        last = as_finite("state['last_input']", state["last_input"], (N, nu))
        U_m = as_finite("state['measured_input']", state["measured_input"], (N, nu))
        Y_m = as_finite("state['measured_output']", state["measured_output"], (N, ny))
        R, n_starts = np.zeros((N, ny)), 0  # saved before the start response existed
        if "start_response" in state:
            R = as_finite("state['start_response']", state["start_response"], (N, ny))
            n_starts = int(np.asarray(state["start_count"]))
        self.iteration = iteration
        self.last_input = last.copy() if iteration > 0 else None
        self._U_last, self._Y_last = (U_m.copy(), Y_m.copy()) if has else (None, None)
        self.start_response, self.n_starts = R.copy(), n_starts


class _NormOptimal(_Learner):
    def __init__(
        self,
        model: LiftedModel,
        y_desired: Any,
        *,
        weights: Weights | None = None,
        constraints: InputConstraints | None = None,
        u_nom: Any = None,
        initial: str = "desired",
        formulation: str = "auto",
        threads: int = 1,
    ) -> None:
        super().__init__(model, y_desired, constraints=constraints, u_nom=u_nom, initial=initial)
        self.weights = weights or Weights()
        self.qp = InputQP(
            model,
            self.weights,
            constraints,
            formulation=formulation,
            threads=threads,
        )
        self._F_unom = model.predict(self.u_nom)

    def _error_offset(self) -> np.ndarray:
        """``c`` (N, ny) of the last update's QP (``E_hat = F U + c``)."""
        raise NotImplementedError

    def input_for_start(self, x0: Any) -> np.ndarray | None:
        """The next input (N, nu) for a trial that starts at ``x0`` (nx,): the last update's QP
        solved again with ``start_correction(x0)`` added to the predicted error (the module
        docstring); ``None`` before the first update or the first known start (nothing to
        correct). Raises LearnerError as ``update`` does; the learner is not changed."""
        if self._U_last is None or self.n_starts == 0:
            return None
        c = self._error_offset() + self.start_correction(x0)
        U_next = self.qp.solve(c, self._U_last, self.u_nom)
        if not np.all(np.isfinite(U_next)):
            raise LearnerError(f"{self.algorithm}: the update produced a non-finite input")
        return U_next


class KalmanILC(_NormOptimal):
    """Kalman-filter-enhanced norm-optimal ILC (K-ILC).

    Per update: ``z_j = E_j - F V_j``; Kalman filter -> ``D_hat_{j+1}`` (eqs. 2.48-2.50); then the
    QP (2.58-2.66) with ``E_hat = F V + D_hat_{j+1}``. ``weights``: :class:`Weights`;
    ``kalman``: :class:`KalmanParams` (Table 3.1 defaults); ``constraints``:
    :class:`InputConstraints`; ``u_nom``: nominal input ``(N, nu)`` (default ``y_desired``, the
    natural choice for unit-gain position loops; the disturbance absorbs ``F U_nom - Y_d``);
    ``initial``: ``"desired"`` or ``"nominal"``; ``d0``: initial disturbance estimate (zeros);
    ``formulation``: QP formulation (``"auto"``, ``"sparse"``, ``"dense"``); ``threads``: solve
    the per-axis QPs of a decoupled model in parallel on this many threads.
    """

    algorithm = "kilc"

    def __init__(
        self,
        model: LiftedModel,
        y_desired: Any,
        *,
        weights: Weights | None = None,
        kalman: KalmanParams | None = None,
        constraints: InputConstraints | None = None,
        u_nom: Any = None,
        initial: str = "desired",
        d0: Any = None,
        formulation: str = "auto",
        threads: int = 1,
    ) -> None:
        super().__init__(
            model,
            y_desired,
            weights=weights,
            constraints=constraints,
            u_nom=u_nom,
            initial=initial,
            formulation=formulation,
            threads=threads,
        )
        kalman = kalman or KalmanParams()
        if not isinstance(kalman, KalmanParams):
            raise ValueError(f"kalman: expected KalmanParams, got {type(kalman).__name__}")
        self.kalman_params = kalman
        self.filter = IterationKalman(model.n_samples, model.ny, kalman, D0=d0)

    def update(self, U: Any, Y: Any, x0: Any = None) -> np.ndarray:
        U, Y, E, D0x = self._measurements(U, Y, x0)
        z = E - self.model.predict(U - self.u_nom)
        saved = self.filter.state_dict()
        try:
            D_hat = self.filter.update(z)
            U_next = self.qp.solve(D_hat - self._F_unom, U, self.u_nom)
            R = None
            if D0x is not None:  # R follows the starts as D_hat follows their trials
                R = D0x if self.n_starts == 0 else self.start_response
                R = R + self.filter.apply_gain(D0x - R)
            return self._commit(U, Y, U_next, R)
        except Exception:
            self.filter.load_state_dict(saved)
            raise

    def _error_offset(self) -> np.ndarray:
        return self.filter.D - self._F_unom

    @property
    def disturbance(self) -> np.ndarray:
        """Current estimate ``D_hat_{j+1}`` ``(N, ny)`` (eq. 2.49)."""
        return self.filter.D.copy()

    @property
    def covariance(self) -> np.ndarray:
        """Diagonal of ``P_{j+1}`` as ``(N, ny)`` (see ``covariance_matrix`` for all of P)."""
        return self.filter.variance

    @property
    def covariance_matrix(self) -> np.ndarray:
        return self.filter.covariance_matrix

    def predicted_output(self, U: Any, x0: Any = None) -> np.ndarray:
        """``Y_d + F (U - U_nom) + D_hat`` ``(N, ny)``: the next trial's expected output; for a
        start at ``x0`` (nx,) plus ``start_correction(x0)``."""
        U = as_signal("U", U, self.model.n_samples, self.model.nu)
        D = self.filter.D + self.start_correction(x0)
        return self.y_desired + self.model.predict(U - self.u_nom) + D

    def state_dict(self) -> dict[str, np.ndarray]:
        state = self._base_state()
        state.update(self.filter.state_dict())
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._check_algorithm(state)
        for key in ("D_hat", "P", "j"):
            if key not in state:
                raise ValueError(f"state: missing key {key!r}")
        saved = self.filter.state_dict()
        try:
            self.filter.load_state_dict(state)
            super().load_state_dict(state)
        except Exception:
            self.filter.load_state_dict(saved)
            raise


class QuadraticILC(_NormOptimal):
    """Norm-optimal Q-ILC: the same QP with ``E_hat = E_j + F (U - U_j)`` (eq. 2.83).

    Arguments as :class:`KalmanILC` without ``kalman``; K-ILC tends to it as ``eta -> 0``.
    """

    algorithm = "qilc"

    def update(self, U: Any, Y: Any, x0: Any = None) -> np.ndarray:
        U, Y, E, D0x = self._measurements(U, Y, x0)
        c = E - self.model.predict(U)
        return self._commit(U, Y, self.qp.solve(c, U, self.u_nom), D0x)

    def _error_offset(self) -> np.ndarray:
        return self._Y_last - self.y_desired - self.model.predict(self._U_last)


class PTypeILC(_Learner):
    """P-type ILC with an optional zero-phase Q-filter (eqs. 1.13-1.14, Table 1.1)::

        u_{j+1}(k) = Q( u_j(k) - gain * E_j(k + shift) )      (E = Y - Y_d; E_j(k) is e(k+1))

    ``gain``: learning gain gamma (scalar or per axis, >= 0). ``shift``: extra time shift delta in
    samples (scalar or per axis, >= 0) to compensate the loop's lag; ``None`` uses the peak of each
    axis's impulse response (Markov parameters), a heuristic for step 2 of Table 1.1 that makes the
    update converge on slow position loops where a shift of just the dead time does not. Errors
    past the end are taken as zero. ``cutoff_hz``: cut-off of the zero-phase Butterworth low-pass
    Q (order ``order``, ``scipy.signal.filtfilt``); ``None`` = no filter. ``constraints``: the
    result is projected onto them (least squares). Needs ``nu == ny`` (one input per output axis).
    """

    algorithm = "ptype"

    def __init__(
        self,
        model: LiftedModel,
        y_desired: Any,
        *,
        gain: Any = 0.5,
        shift: Any = None,
        cutoff_hz: float | None = None,
        order: int = 2,
        constraints: InputConstraints | None = None,
        u_nom: Any = None,
        initial: str = "desired",
    ) -> None:
        super().__init__(model, y_desired, constraints=constraints, u_nom=u_nom, initial=initial)
        nu = model.nu
        if model.ny != nu:
            raise ValueError("model: P-type ILC needs one input per output (nu == ny)")
        gain = nonnegative("gain", gain)
        self.gain = np.broadcast_to(gain, (nu,)).astype(float) if gain.ndim in (0, 1) else None
        if self.gain is None or self.gain.shape != (nu,):
            raise ValueError(f"gain: expected a scalar or ({nu},), got shape {np.shape(gain)}")
        if shift is None:
            # the peak of each axis's impulse response: the loop's effective lag in samples
            h = np.abs(model.markov)
            shift = [int(np.argmax(h[:, i, i])) for i in range(nu)]
        sh = np.asarray(shift)
        if sh.ndim > 1 or np.any(sh < 0) or np.any(sh != np.round(sh)):
            raise ValueError(
                f"shift: expected non-negative whole samples (scalar or ({nu},)), got {shift}"
            )
        self.shift = np.broadcast_to(sh, (nu,)).astype(int).copy()
        self.filter_ba = None
        if cutoff_hz is not None:
            if model.dt is None:
                raise ValueError("cutoff_hz: the model has no dt")
            nyq = 0.5 / model.dt
            if not (0 < cutoff_hz < nyq):
                raise ValueError(f"cutoff_hz: must be in (0, {nyq:g}) Hz, got {cutoff_hz}")
            if not (isinstance(order, int) and order >= 1):
                raise ValueError(f"order: must be a positive integer, got {order!r}")
            self.filter_ba = signal.butter(order, cutoff_hz, fs=1.0 / model.dt)
        self.cutoff_hz, self.order = cutoff_hz, order

    def update(self, U: Any, Y: Any, x0: Any = None) -> np.ndarray:
        U, Y, E, D0x = self._measurements(U, Y, x0)
        N = self.model.n_samples
        Es = np.zeros_like(E)
        for i, s in enumerate(self.shift):
            if s < N:
                Es[: N - s, i] = E[s:, i]
        U_next = U - self.gain * Es
        if self.filter_ba is not None:
            b, a = self.filter_ba
            padlen = min(3 * max(len(a), len(b)), N - 1)
            U_next = signal.filtfilt(b, a, U_next, axis=0, padlen=padlen)
        if self.constraints is not None:
            U_next = project_onto_constraints(U_next, self.constraints, self.model.dt, U_ref=U)
        return self._commit(U, Y, U_next, D0x)


__all__ = ["KalmanILC", "PTypeILC", "QuadraticILC"]
