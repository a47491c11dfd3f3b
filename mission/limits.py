"""The vehicle's limits as bounds on the learned input U_j and its derivatives.

Near its limits a vehicle does not follow a setpoint it cannot fly: PX4's position controller
(mc_pos_control PositionControl.cpp) clamps the velocity setpoint and the tilt, and the lifted
model the learner relies on stops describing what happens. So the learner's QP bounds the
derivatives of U_j (`learner.InputConstraints.du_dt`, `d2u_dt2`, per axis) by what PX4 will do:

- N, E velocity: |du/dt| <= MPC_XY_VEL_MAX. PositionControl limits the norm of the horizontal
  velocity setpoint (feed-forward + P-term, ControlMath::constrainXY) to MPC_XY_VEL_MAX.
- D velocity: |du/dt| <= min(MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN): the vertical velocity setpoint
  is clamped to [-MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN] (one symmetric bound per axis in the QP).
- N, E acceleration: |d2u/dt2| <= g tan(MPC_TILTMAX_AIR): at constant altitude a horizontal
  acceleration a needs the tilt atan(a / g), and PositionControl limits the tilt to
  MPC_TILTMAX_AIR (ControlMath::limitTilt). MPC_ACC_HOR_MAX is the acceleration of PX4's own
  smoothed setpoints (position and auto modes); offboard setpoints are not smoothed, so it is
  reported against the trajectory (`describe`), and bounds the input only when set in
  `learner.acc_max_xy`.
- D acceleration: `learner.d2u_dt2` (the thrust range; no MPC parameter bounds it in offboard).

The bounds apply in the feed-forward modes, where U_j's derivatives are sent as the velocity and
acceleration the vehicle is asked to fly (`mission.learning.build_learner`); position-only, the
vehicle lags U_j and its own velocity and acceleration stay below U_j's.

Each bound is a box per axis (the QP constrains the axes separately), scaled by
`learner.limits_margin`; the horizontal vector may then reach sqrt(2) times a limit when both
axes are at their bound together (limits_margin 0.71 makes it a strict bound on the norm). The
tighter of these and the configured `learner.du_dt` / `d2u_dt2` is used.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

G = 9.80665
"""Standard gravity [m/s^2] (PX4 CONSTANTS_ONE_G)."""

PARAMS = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR_MAX",
          "MPC_TILTMAX_AIR")  # fmt: skip
"""The PX4 parameters the limits are read from (MAVSDK Param, REAL32)."""

_KEYS = {
    "MPC_XY_VEL_MAX": "vel_max_xy",
    "MPC_Z_VEL_MAX_UP": "vel_max_up",
    "MPC_Z_VEL_MAX_DN": "vel_max_dn",
    "MPC_ACC_HOR_MAX": "acc_max_xy",
    "MPC_TILTMAX_AIR": "tilt_max",
}


class LimitsError(ValueError):
    """The vehicle's limits are missing or the trajectory cannot be flown within them."""


@dataclass(frozen=True)
class VehicleLimits:
    """PX4's limits: vel_max_xy, vel_max_up, vel_max_dn [m/s], acc_max_xy [m/s^2] (the smoothed
    modes' MPC_ACC_HOR_MAX), tilt_max [deg]; `source` says where each came from, and
    `acc_bound` whether acc_max_xy bounds the input (set in the config) or is only reported."""

    vel_max_xy: float
    vel_max_up: float
    vel_max_dn: float
    acc_max_xy: float
    tilt_max: float
    source: str = ""
    acc_bound: bool = False

    def __post_init__(self) -> None:
        for name in _KEYS.values():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise LimitsError(f"{name}: expected a finite limit > 0, got {v!r}")
        if self.tilt_max >= 90.0:
            raise LimitsError(f"tilt_max: expected < 90 deg, got {self.tilt_max}")

    @property
    def acc_tilt(self) -> float:
        """The horizontal acceleration the tilt limit allows at constant altitude [m/s^2]."""
        return G * math.tan(math.radians(self.tilt_max))

    def bounds(self, axes: tuple[int, ...], margin: float) -> tuple[np.ndarray, np.ndarray]:
        """(du_dt (ny,) [m/s], d2u_dt2 (ny,) [m/s^2]) per learning axis (NED indices), each
        limit times `margin`; inf where no vehicle limit applies (D acceleration)."""
        if not (0 < margin <= 1):
            raise LimitsError(f"margin: expected in (0, 1], got {margin!r}")
        acc_xy = min(self.acc_tilt, self.acc_max_xy) if self.acc_bound else self.acc_tilt
        du = {0: self.vel_max_xy, 1: self.vel_max_xy, 2: min(self.vel_max_up, self.vel_max_dn)}
        d2 = {0: acc_xy, 1: acc_xy, 2: math.inf}
        return (
            np.array([du[a] * margin for a in axes]),
            np.array([d2[a] * margin for a in axes]),
        )

    def describe(self) -> str:
        """One line: each limit with its PX4 name and the bounds derived from it."""
        return (
            f"MPC_XY_VEL_MAX {self.vel_max_xy:g} m/s, MPC_Z_VEL_MAX_UP/DN {self.vel_max_up:g}/"
            f"{self.vel_max_dn:g} m/s, MPC_TILTMAX_AIR {self.tilt_max:g} deg (g tan = "
            f"{self.acc_tilt:.2f} m/s^2), MPC_ACC_HOR_MAX {self.acc_max_xy:g} m/s^2"
            f"{'' if self.acc_bound else ' (smoothed modes only)'} ({self.source})"
        )


def vehicle_limits(lcfg, params: Mapping[str, float] | None, source: str) -> VehicleLimits:
    """The limits of the `[learner]` table `lcfg`: each of vel_max_xy, vel_max_up, vel_max_dn,
    acc_max_xy, tilt_max set there (finite) wins, the others come from `params` (PX4 name ->
    value, as read from the vehicle; `source` names where from). LimitsError naming the
    parameter when one is neither set nor read."""
    values: dict[str, float] = {}
    from_params = []
    for param, key in _KEYS.items():
        v = float(getattr(lcfg, key))
        if math.isfinite(v):
            values[key] = v
            continue
        if params is None or param not in params:
            raise LimitsError(
                f"learner.{key}: not set and {param} was not read from the vehicle (set "
                f'learner.{key}, or learner.limits = "config")'
            )
        values[key] = float(params[param])
        from_params.append(param)
    where = f"{', '.join(from_params)} from {source}" if from_params else ""
    set_keys = [k for p, k in _KEYS.items() if p not in from_params]
    if set_keys:
        where = "; ".join(x for x in (where, "learner." + "/".join(set_keys) + " set") if x)
    acc_bound = math.isfinite(float(lcfg.acc_max_xy))
    return VehicleLimits(**values, source=where, acc_bound=acc_bound)


def input_bounds(
    lcfg,
    axes: tuple[int, ...],
    limits: VehicleLimits | None,
    caps: tuple[float, float] | None = None,
):
    """(du_dt, d2u_dt2) for `learner.InputConstraints`: the configured `lcfg.du_dt`,
    `lcfg.d2u_dt2` (scalars) with `limits = "config"` or no limits; per axis (ny,) the tighter
    of those and the vehicle's bounds (`VehicleLimits.bounds` times `lcfg.limits_margin`)
    with `limits = "vehicle"`.

    `caps` = (max_speed [m/s], max_accel [m/s^2]) of the setpoint checks (`safety.*`) when the
    stream sends U_j's derivatives: each axis is then also bounded by cap / sqrt(ny), so the
    norm of a feed-forward whose components stay within the bounds (the B-spline's do,
    `mission.setpoints`) never exceeds the check: a learned input is never refused."""
    if lcfg.limits == "config" or limits is None:
        du, d2 = lcfg.du_dt, lcfg.d2u_dt2
    else:
        du_v, d2_v = limits.bounds(axes, lcfg.limits_margin)
        du, d2 = np.minimum(du_v, lcfg.du_dt), np.minimum(d2_v, lcfg.d2u_dt2)
    if caps is not None:
        k = math.sqrt(len(axes))
        du = np.minimum(np.broadcast_to(du, (len(axes),)), caps[0] / k)
        d2 = np.minimum(np.broadcast_to(d2, (len(axes),)), caps[1] / k)
    return du, d2


def check_desired(
    y_desired: np.ndarray, dt: float, du, d2u, axes: tuple[int, ...] = (0, 1, 2)
) -> None:
    """LimitsError unless the desired path (N, ny) [m] at the ILC period `dt` [s] keeps its
    finite-difference velocity and acceleration within the per-axis bounds `du`, `d2u` (ny,) or
    scalars: a desired path beyond the vehicle's limits cannot be learned, and the QP would be
    infeasible from U_0 = Y_d."""
    y = np.asarray(y_desired, dtype=float)
    ny = y.shape[1]
    du = np.broadcast_to(np.asarray(du, dtype=float), (ny,))
    d2u = np.broadcast_to(np.asarray(d2u, dtype=float), (ny,))
    v = np.abs(np.diff(y, axis=0)).max(axis=0) / dt
    a = np.abs(np.diff(y, n=2, axis=0)).max(axis=0) / dt**2
    for i in range(ny):
        name = "NED"[axes[i]]
        if v[i] > du[i]:
            raise LimitsError(
                f"the desired path needs {v[i]:.2f} m/s on {name}, above the bound "
                f"{du[i]:.2f} m/s (vehicle velocity limit x learner.limits_margin)"
            )
        if a[i] > d2u[i]:
            raise LimitsError(
                f"the desired path needs {a[i]:.2f} m/s^2 on {name}, above the bound "
                f"{d2u[i]:.2f} m/s^2 (vehicle acceleration limit x learner.limits_margin)"
            )
