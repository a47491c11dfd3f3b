"""From a configuration to the learner: the lifted model of the learning axes and the configured
ILC algorithm (K-ILC, Q-ILC or P-type) on an ILC grid.

Coordinates: the learner works on absolute NED setpoints and positions of the learning axes
(metres), like the reference. The lifted model starts from rest at zero, but K-ILC and Q-ILC
only ever apply it to input changes (K-ILC to V = U - U_nom, Q-ILC to U - U_j), so the hover
offset never enters a prediction; P-type uses the model only for its default time shift.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from learner import (
    InputConstraints,
    KalmanILC,
    KalmanParams,
    LiftedModel,
    PTypeILC,
    QuadraticILC,
    Weights,
)
from mission.config import Config, LearnerConfig, ModelConfig
from mission.flight_path import build_grid, build_trajectory
from mission.grid import IlcGrid
from mission.limits import VehicleLimits, check_desired, input_bounds
from mission.model_file import ModelFile, check_mode, default_model, parse_model

__all__ = [
    "LearningStep",
    "build_grid",
    "build_learner",
    "build_model",
    "build_trajectory",
    "learning_step",
    "nominal_input",
    "start_state",
]

MAX_NOMINAL_SAMPLES = 4000
"""Largest grid (per axis) for which `nominal_input` solves its dense least squares."""


def build_model(
    cfg: ModelConfig | Config,
    grid: IlcGrid,
    model_text: str | None = None,
    feedforward: str | None = None,
) -> LiftedModel:
    """The lifted model (N = grid.n_samples, dt = grid.dt) of the learning axes `grid.axes`.

    `model_text` is the text of the model file `cfg.file` (the caller reads it); with no file
    configured the default model of `mission.model_file.default_model` is used. One decoupled
    SISO transfer function per axis, discretised with a zero-order hold by the learner.
    The model describes the feed-forward mode flown: `feedforward` (default: the Config's
    `trajectory.feedforward`; "none" for a bare ModelConfig); a model file of another mode is
    refused (`mission.model_file.check_mode`, ModelFileError).
    """
    mcfg = cfg.model if isinstance(cfg, Config) else cfg
    if not isinstance(mcfg, ModelConfig):
        raise ValueError(f"cfg: expected a ModelConfig or Config, got {type(cfg).__name__}")
    if feedforward is None:
        feedforward = cfg.trajectory.feedforward if isinstance(cfg, Config) else "none"
    if model_text is not None:
        model_file = parse_model(model_text)
        check_mode(model_file, feedforward)
    elif mcfg.file.strip():
        raise ValueError(f"model_text: model.file is set ({mcfg.file!r}); pass the file's text")
    else:
        model_file = default_model(feedforward)
    return model_from_file(model_file, grid)


def model_from_file(model_file: ModelFile, grid: IlcGrid) -> LiftedModel:
    """The lifted model of `model_file` on the learning axes of `grid`."""
    return LiftedModel.from_transfer_functions(
        model_file.transfer_functions(grid.axes), dt=grid.dt, n_samples=grid.n_samples
    )


def build_learner(
    cfg: LearnerConfig | Config,
    model: LiftedModel,
    grid: IlcGrid | np.ndarray,
    limits: VehicleLimits | None = None,
) -> KalmanILC | QuadraticILC | PTypeILC:
    """The configured algorithm for `model` and the desired output of `grid` (or a y_desired
    array (N, ny) directly; then the equality toggles need a grid and raise ValueError).

    Parameters map one to one: Weights(e=w_e, du=w_du, u=w_u, v=w_v, acc=w_acc),
    KalmanParams(p0, sigma, eta) (sigma may be a per-iteration schedule),
    InputConstraints(u_abs, du_dt, d2u_dt2, dt=grid.dt, first, last) where the equality toggles
    pin U(0) to the start point and U(N-1) to the hover point of the trajectory.
    `initial_input = "nominal"` starts from the model inverse `nominal_input` (which is then
    also U_nom); `"desired"` from U_0 = Y_d. P-type: gain, shift (-1: the model's delay),
    cutoff [Hz] (0: no Q-filter). With `learner.limits =
    "vehicle"` and the vehicle's `limits`, du_dt and d2u_dt2 are per axis the tighter of the
    configured values and the vehicle's bounds (`mission.limits.input_bounds`); a desired path
    beyond them raises `mission.limits.LimitsError`. Given a Config flying feed-forward, the
    setpoint checks' safety.max_speed and max_accel bound them too (a learned input is never
    refused); flying position-only the vehicle's limits do not apply (the vehicle lags U_j, whose
    derivatives are not sent: they are not what it is asked to fly). With feed-forward the
    input is also at rest past its ends (`InputConstraints.rest`): the stream's acceleration at
    the first and last samples is U's first and last step / dt^2, bounded like the others.
    """
    lcfg = cfg.learner if isinstance(cfg, Config) else cfg
    if not isinstance(lcfg, LearnerConfig):
        raise ValueError(f"cfg: expected a LearnerConfig or Config, got {type(cfg).__name__}")
    if isinstance(grid, IlcGrid):
        y_desired = grid.y_desired
        dt = grid.dt
    else:
        y_desired = np.asarray(grid, dtype=float)
        dt = model.dt
    first = last = None
    if lcfg.first_equality or lcfg.last_equality:
        if not isinstance(grid, IlcGrid):
            raise ValueError("grid: the equality toggles need an IlcGrid (start and hover point)")
        if lcfg.first_equality:
            first = np.asarray(grid.start)[list(grid.axes)]
        if lcfg.last_equality:
            last = np.asarray(grid.hold)[list(grid.axes)]
    du_dt, d2u_dt2 = lcfg.du_dt, lcfg.d2u_dt2
    caps = None
    rest = False  # with feed-forward the stream starts and ends at rest (mission.setpoints)
    if isinstance(cfg, Config) and cfg.trajectory.feedforward != "none":
        caps = (cfg.safety.max_speed, cfg.safety.max_accel)
        rest = True
    elif isinstance(cfg, Config):
        limits = None  # position-only: U_j's derivatives are not what the vehicle is asked to fly
    if isinstance(grid, IlcGrid):
        du_dt, d2u_dt2 = input_bounds(lcfg, grid.axes, limits, caps)
        if limits is not None and lcfg.limits == "vehicle":
            check_desired(grid.y_desired, dt, du_dt, d2u_dt2, grid.axes)
    constraints = InputConstraints(
        u_abs=lcfg.u_abs,
        du_dt=du_dt,
        d2u_dt2=d2u_dt2,
        dt=dt,
        first=first,
        last=last,
        rest=rest,
    )
    u_nom = None
    if lcfg.initial_input == "nominal":
        if not isinstance(grid, IlcGrid):
            raise ValueError('grid: initial_input = "nominal" needs an IlcGrid')
        u_nom = nominal_input(model, grid)
    common: dict[str, Any] = dict(constraints=constraints, u_nom=u_nom, initial=lcfg.initial_input)
    if lcfg.algorithm == "ptype":
        return PTypeILC(
            model,
            y_desired,
            gain=lcfg.ptype_gain,
            shift=None if lcfg.ptype_shift < 0 else lcfg.ptype_shift,
            cutoff_hz=lcfg.ptype_cutoff if lcfg.ptype_cutoff > 0 else None,
            **common,
        )
    weights = Weights(e=lcfg.w_e, du=lcfg.w_du, u=lcfg.w_u, v=lcfg.w_v, acc=lcfg.w_acc)
    if lcfg.algorithm == "qilc":
        return QuadraticILC(model, y_desired, weights=weights, **common)
    if lcfg.algorithm == "kilc":
        kalman = KalmanParams(p0=lcfg.p0, sigma=sigma_schedule(lcfg), eta=lcfg.eta)
        return KalmanILC(model, y_desired, weights=weights, kalman=kalman, **common)
    raise ValueError(f"cfg.algorithm: unknown algorithm {lcfg.algorithm!r}")


def nominal_input(model: LiftedModel, grid: IlcGrid, smoothing: float = 1e-2) -> np.ndarray:
    """U_nom (N, ny): the input whose model response, from rest at the start point, best
    follows Y_d: per axis argmin |F u + D0 - y_d|^2 + smoothing^2 |D2 u|^2 [m], D0 the free
    response of the model at rest at the start, D2 the second difference (a small smoothing
    keeps the inverse of the delayed, low-pass loop finite: the last delayed samples cannot be
    reached by any input). Dense; N <= MAX_NOMINAL_SAMPLES."""
    N = grid.n_samples
    if N > MAX_NOMINAL_SAMPLES:
        raise ValueError(f"grid: N = {N} > {MAX_NOMINAL_SAMPLES} for the dense nominal input")
    if model.n_samples != N or model.ny != grid.ny or model.nu != grid.ny:
        raise ValueError("model: does not match the grid (N, axes)")
    start = np.asarray(grid.start)[list(grid.axes)]
    x0 = model.equilibrium_state(start)
    free = model.free_response(x0)  # (N, ny)
    D2 = np.diff(np.eye(N), n=2, axis=0)
    R = smoothing**2 * (D2.T @ D2)
    out = np.empty((N, grid.ny))
    for i in range(grid.ny):
        F = model.axis_F(i)
        # normal equations of the regularised least squares (symmetric positive definite)
        rhs = F.T @ (grid.y_desired[:, i] - free[:, i])
        out[:, i] = linalg.solve(F.T @ F + R, rhs, assume_a="pos")
    return out


def sigma_schedule(lcfg: LearnerConfig) -> float | tuple[float, ...] | Callable[[int], float]:
    """Kalman sigma_j of `lcfg` (m^2): `lcfg.sigma` itself (a constant, or a per-trial sequence)
    for ``sigma_schedule = "constant"``; for ``"exponential"`` the function
    ``j -> sigma_final + (sigma - sigma_final) * sigma_decay**j`` (sigma_final capped at sigma).

    The reference suggests a larger sigma early, while U_j and hence D_j change much, and a
    smaller one late (section 2.4.2) but flew a constant one; `gcs study` measures both."""
    if np.ndim(lcfg.sigma) != 0:
        return tuple(float(v) for v in lcfg.sigma)
    sigma = float(lcfg.sigma)
    if lcfg.sigma_schedule == "constant":
        return sigma
    lo, decay = min(float(lcfg.sigma_final), sigma), float(lcfg.sigma_decay)
    return functools.partial(_exponential, lo, sigma - lo, decay)


def _exponential(lo: float, span: float, decay: float, j: int) -> float:
    return lo + span * decay**j


START_WINDOW_S = 0.25
"""Length of the end of the gate's dwell that `start_state` averages [s]. Averaging the whole
dwell (1 s) misplaced the start of a vehicle moving after a gust by up to 2 cm in the study's
simulated trials; the last 0.25 s by at most 1.4 mm (mocap at 100+ Hz: still tens of samples)."""


def start_state(
    model: LiftedModel,
    grid: IlcGrid,
    setpoint: Any,
    t: Any,
    pos: Any,
    vel: Any = None,
    t_start: float | None = None,
    window: float | None = START_WINDOW_S,
) -> np.ndarray:
    """Model state ``x0`` (nx,) at the start of a trial, from the recorded gate window, relative
    to the nominal start (at rest at the start point, input held there): the ``x0`` of a
    learner's ``update`` and ``input_for_start`` (free response ``D0(x0)``, eqs. 2.10-2.14; see
    `learner.algorithms`). `gcs.engine.trial` and `tools.sim_trial` both take it from the dwell's
    mocap positions (``vel`` None).

    Args:
        model: the decoupled transfer-function model of `build_model` (per axis a plant of
            order n and a register of the delayed inputs).
        grid: the ILC grid (learning axes, start point).
        setpoint: (3,) NED [m] the position setpoint held during the dwell (in a flight the
            start point; the study can move it).
        t: (M,) [s] sample times of the dwell window (any clock, increasing).
        pos: (M, 3) NED [m] measured positions at `t` (mocap).
        vel: (M, 3) NED [m/s] measured velocities at `t`, or None to take the slope of a
            least-squares line through `pos`.
        t_start: [s] time of u(0) on the clock of `t` (default ``t[-1]``).
        window: [s] average the samples of the last `window` s only (None: all of them).

    The window gives position and velocity averaged over the dwell's end; the position is
    referred to `t_start` with that velocity. The state is the model's at that point: its input
    register holds the setpoint (the delayed inputs the vehicle still responds to), and its
    plant state is the one whose output and output rate are the measured position and
    velocity, higher derivatives as at rest (``x = x_eq(s) + dx`` with ``[C; C Ac; ...] dx =
    [p - y_eq(s), v, 0, ...]``, ``Ac = logm(A_plant) / dt`` the continuous plant matrix of the
    ZOH model). Not the equilibrium at the measured offset: a vehicle pushed off a setpoint at
    the start point returns to it, one whose setpoint was moved stays."""
    if model.blocks is None or model.delays is None:
        raise ValueError("model: the start state needs a decoupled transfer-function model")
    t = np.asarray(t, dtype=float)
    pos = np.asarray(pos, dtype=float)
    if t.ndim != 1 or t.size == 0 or pos.shape != (t.size, 3):
        raise ValueError(f"t, pos: expected shapes (M,) and (M, 3), got {t.shape}, {pos.shape}")
    keep = t >= t[-1] - window if window is not None else np.ones(t.size, bool)
    t, pos = t[keep], pos[keep]
    setpoint = np.asarray(setpoint, dtype=float)
    if setpoint.shape != (3,):
        raise ValueError(f"setpoint: expected shape (3,), got {setpoint.shape}")
    if vel is None:
        moving = t.size > 1 and np.ptp(t) > 0
        slope = np.polyfit(t - t.mean(), pos, 1)[0] if moving else np.zeros(3)
    else:
        vel = np.asarray(vel, dtype=float)
        if vel.shape != (*keep.shape, 3):
            raise ValueError(f"vel: expected shape {(*keep.shape, 3)}, got {vel.shape}")
        slope = vel[keep].mean(axis=0)
    t_start = float(t[-1]) if t_start is None else float(t_start)
    for name, arr in (("t", t), ("pos", pos), ("vel", slope), ("setpoint", setpoint)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: contains NaN or inf")
    axes = list(grid.axes)
    start = np.asarray(grid.start, dtype=float)[axes]
    p = (pos.mean(axis=0) + slope * (t_start - t.mean()))[axes] - start
    v = slope[axes]
    s = setpoint[axes] - start
    out = []
    for i, (block, d) in enumerate(zip(model.blocks, model.delays, strict=True)):
        n = block.nx - d  # plant order; the register holds the last d inputs
        x = block.equilibrium_state(s[i : i + 1])
        A_c = np.real(linalg.logm(block.A[:n, :n])) / block.dt
        C = block.C[:, :n]
        obs = np.vstack([C @ np.linalg.matrix_power(A_c, k) for k in range(n)])
        rhs = np.zeros(n)
        rhs[0] = p[i] - (block.C @ x)[0]
        if n > 1:
            rhs[1] = v[i]
        x[:n] += np.linalg.solve(obs, rhs)
        out.append(x)
    return np.concatenate(out)


@dataclass(frozen=True)
class LearningStep:
    """The outcome of one learning step.

    `U_next` (N, ny) is the input of the next trial [m, NED, learning axes]: the update's, or
    U_j again when the update failed or its input was refused; `checked` is what `check`
    returned for U_next (its setpoint series) or None when refused or unchecked; `note` says
    for people why U_j is kept ("" when learned)."""

    U_next: np.ndarray
    checked: Any
    note: str

    @property
    def learned(self) -> bool:
        return not self.note


def learning_step(
    ilc: Any,
    U: np.ndarray,
    Y: np.ndarray,
    *,
    x0: np.ndarray | None = None,
    check: Callable[[np.ndarray], Any] | None = None,
    j: int | None = None,
) -> LearningStep:
    """One ILC iteration, the same for a flight and for `gcs study`: ``ilc.update(U, Y,
    x0=x0)`` on the trial's input U (N, ny) and measured output Y (N, ny) [m, NED] from the
    start state `x0` (nx,) (None: from rest at the start), then `check(U_next)` (the setpoint
    series check, raising SetpointError). If either fails, the learner's state is rolled back
    to before the update and U is kept: an input that failed a check is never flown.
    `j` only names the trial in the note."""
    before = ilc.state_dict()
    try:
        U_next = np.asarray(ilc.update(U, Y, x0=x0), dtype=float)
        checked = None if check is None else check(U_next)
    except Exception as exc:  # LearnerError, SetpointError, a solver failure: never fly it
        try:
            ilc.load_state_dict(before)
        except Exception as restore:
            exc = RuntimeError(f"{exc}; the learner's state could not be restored: {restore}")
        name = "U_j" if j is None else f"U_{j}"
        U_prev = np.asarray(U, dtype=float)
        return LearningStep(
            U_prev, None, f"learner failed, keeping {name} for the next trial: {exc}"
        )
    return LearningStep(U_next, checked, "")
