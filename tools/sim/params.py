"""PX4 parameters used by the simulated vehicle: one table for the mock autopilot and the core.

Names, defaults and ranges follow the PX4 v1.14+ parameter reference (modules mc_pos_control,
mc_att_control, mc_rate_control, commander, navigator, ekf2). `None` as a bound means PX4 gives
none. Integer parameters (`type == "INT32"`) are stored as floats in `Simulator.params` and
checked to be whole numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ParamSpec:
    """One PX4 parameter: default, inclusive range (None = unbounded), MAVLink type, unit."""

    default: float
    min: float | None
    max: float | None
    type: str = "FLOAT"  # "FLOAT" (MAV_PARAM_TYPE_REAL32) or "INT32" (MAV_PARAM_TYPE_INT32)
    unit: str = ""
    description: str = ""


def _f(default, lo, hi, unit="", desc=""):
    return ParamSpec(float(default), lo, hi, "FLOAT", unit, desc)


def _i(default, lo, hi, unit="", desc=""):
    return ParamSpec(float(default), lo, hi, "INT32", unit, desc)


PX4_PARAMS: dict[str, ParamSpec] = {
    # --- mc_pos_control: gains
    "MPC_XY_P": _f(0.95, 0.0, 2.0, "1/s", "Horizontal position P gain"),
    "MPC_Z_P": _f(1.0, 0.0, 1.5, "1/s", "Vertical position P gain"),
    "MPC_XY_VEL_P_ACC": _f(1.8, 1.2, 5.0, "1/s", "Horizontal velocity P gain"),
    "MPC_XY_VEL_I_ACC": _f(0.4, 0.0, 60.0, "1/s^2", "Horizontal velocity I gain"),
    "MPC_XY_VEL_D_ACC": _f(0.2, 0.1, 2.0, "", "Horizontal velocity D gain"),
    "MPC_Z_VEL_P_ACC": _f(4.0, 2.0, 15.0, "1/s", "Vertical velocity P gain"),
    "MPC_Z_VEL_I_ACC": _f(2.0, 0.2, 3.0, "1/s^2", "Vertical velocity I gain"),
    "MPC_Z_VEL_D_ACC": _f(0.0, 0.0, 2.0, "", "Vertical velocity D gain"),
    # --- mc_pos_control: limits
    "MPC_XY_VEL_MAX": _f(12.0, 0.0, 20.0, "m/s", "Maximum horizontal velocity"),
    "MPC_Z_VEL_MAX_UP": _f(3.0, 0.5, 8.0, "m/s", "Maximum ascent velocity"),
    "MPC_Z_VEL_MAX_DN": _f(1.5, 0.5, 4.0, "m/s", "Maximum descent velocity"),
    "MPC_TILTMAX_AIR": _f(45.0, 20.0, 89.0, "deg", "Maximum tilt angle in air"),
    "MPC_TILTMAX_LND": _f(12.0, 5.0, 89.0, "deg", "Maximum tilt during takeoff ramp"),
    "MPC_THR_MIN": _f(0.12, 0.05, 0.5, "norm", "Minimum collective thrust"),
    "MPC_THR_MAX": _f(1.0, 0.0, 1.0, "norm", "Maximum collective thrust"),
    "MPC_THR_HOVER": _f(0.5, 0.1, 0.8, "norm", "Hover thrust"),
    "MPC_USE_HTE": _i(1, 0, 1, "", "Use hover thrust estimate"),
    "MPC_THR_XY_MARG": _f(0.3, 0.0, 0.5, "norm", "Horizontal thrust margin"),
    "MPC_ACC_DECOUPLE": _i(1, 0, 1, "", "Decouple tilt from vertical acceleration"),
    "MPC_VELD_LP": _f(5.0, 0.0, 50.0, "Hz", "Velocity derivative low pass cutoff"),
    # --- mc_pos_control: autonomous / takeoff / land (used by the mock's commander)
    "MPC_ACC_HOR": _f(3.0, 2.0, 15.0, "m/s^2", "Acceleration for autonomous modes"),
    "MPC_ACC_HOR_MAX": _f(5.0, 2.0, 15.0, "m/s^2", "Maximum horizontal acceleration"),
    "MPC_ACC_UP_MAX": _f(4.0, 2.0, 15.0, "m/s^2", "Maximum upwards acceleration"),
    "MPC_ACC_DOWN_MAX": _f(3.0, 2.0, 15.0, "m/s^2", "Maximum downwards acceleration"),
    "MPC_JERK_AUTO": _f(4.0, 1.0, 80.0, "m/s^3", "Jerk limit in autonomous modes"),
    "MPC_XY_CRUISE": _f(5.0, 3.0, 20.0, "m/s", "Default horizontal velocity in auto modes"),
    "MPC_Z_V_AUTO_UP": _f(3.0, 0.5, 8.0, "m/s", "Ascent velocity in autonomous modes"),
    "MPC_Z_V_AUTO_DN": _f(1.5, 0.5, 4.0, "m/s", "Descent velocity in autonomous modes"),
    "MPC_TKO_SPEED": _f(1.5, 1.0, 5.0, "m/s", "Takeoff climb rate"),
    "MPC_TKO_RAMP_T": _f(3.0, 0.0, 5.0, "s", "Smooth takeoff ramp time constant"),
    "MPC_LAND_SPEED": _f(0.7, 0.6, None, "m/s", "Landing descend rate"),
    "MPC_LAND_ALT1": _f(10.0, 0.0, 122.0, "m", "Altitude for first step of slow landing"),
    "MPC_LAND_ALT2": _f(5.0, 0.0, 122.0, "m", "Altitude for second step of slow landing"),
    "MPC_YAWRAUTO_MAX": _f(45.0, 0.0, 360.0, "deg/s", "Max yaw rate in autonomous modes"),
    # --- mc_hover_thrust_estimator
    "HTE_HT_NOISE": _f(0.0036, 0.0001, 1.0, "norm", "Hover thrust process noise"),
    "HTE_ACC_GATE": _f(3.0, 1.0, 10.0, "SD", "Gate size for acceleration fusion"),
    "HTE_HT_ERR_INIT": _f(0.1, 0.0, 1.0, "norm", "1-sigma initial hover thrust uncertainty"),
    "HTE_VXY_THR": _f(10.0, 1.0, 20.0, "m/s", "Max horizontal velocity for hover estimation"),
    "HTE_VZ_THR": _f(2.0, 1.0, 10.0, "m/s", "Max vertical velocity for hover estimation"),
    "HTE_THR_RANGE": _f(0.2, 0.01, 0.4, "norm", "Max deviation from MPC_THR_HOVER"),
    # --- mc_att_control
    "MC_ROLL_P": _f(6.5, 0.0, 12.0, "1/s", "Roll P gain"),
    "MC_PITCH_P": _f(6.5, 0.0, 12.0, "1/s", "Pitch P gain"),
    "MC_YAW_P": _f(2.8, 0.0, 5.0, "1/s", "Yaw P gain"),
    "MC_YAW_WEIGHT": _f(0.4, 0.0, 1.0, "", "Yaw weight"),
    "MC_ROLLRATE_MAX": _f(220.0, 0.0, 1800.0, "deg/s", "Max roll rate"),
    "MC_PITCHRATE_MAX": _f(220.0, 0.0, 1800.0, "deg/s", "Max pitch rate"),
    "MC_YAWRATE_MAX": _f(200.0, 0.0, 1800.0, "deg/s", "Max yaw rate"),
    # --- mc_rate_control
    "MC_ROLLRATE_P": _f(0.15, 0.01, 0.5, "", "Roll rate P gain"),
    "MC_ROLLRATE_I": _f(0.2, 0.0, None, "", "Roll rate I gain"),
    "MC_ROLLRATE_D": _f(0.003, 0.0, 0.01, "", "Roll rate D gain"),
    "MC_ROLLRATE_FF": _f(0.0, 0.0, None, "", "Roll rate feedforward"),
    "MC_ROLLRATE_K": _f(1.0, 0.01, 5.0, "", "Roll rate controller gain"),
    "MC_RR_INT_LIM": _f(0.3, 0.0, None, "", "Roll rate integrator limit"),
    "MC_PITCHRATE_P": _f(0.15, 0.01, 0.6, "", "Pitch rate P gain"),
    "MC_PITCHRATE_I": _f(0.2, 0.0, None, "", "Pitch rate I gain"),
    "MC_PITCHRATE_D": _f(0.003, 0.0, None, "", "Pitch rate D gain"),
    "MC_PITCHRATE_FF": _f(0.0, 0.0, None, "", "Pitch rate feedforward"),
    "MC_PITCHRATE_K": _f(1.0, 0.01, 5.0, "", "Pitch rate controller gain"),
    "MC_PR_INT_LIM": _f(0.3, 0.0, None, "", "Pitch rate integrator limit"),
    "MC_YAWRATE_P": _f(0.2, 0.0, 0.6, "", "Yaw rate P gain"),
    "MC_YAWRATE_I": _f(0.1, 0.0, None, "", "Yaw rate I gain"),
    "MC_YAWRATE_D": _f(0.0, 0.0, None, "", "Yaw rate D gain"),
    "MC_YAWRATE_FF": _f(0.0, 0.0, None, "", "Yaw rate feedforward"),
    "MC_YAWRATE_K": _f(1.0, 0.01, 5.0, "", "Yaw rate controller gain"),
    "MC_YR_INT_LIM": _f(0.3, 0.0, None, "", "Yaw rate integrator limit"),
    "MC_YAW_TQ_CUTOFF": _f(2.0, 0.0, 10.0, "Hz", "Yaw torque low pass cutoff"),
    "IMU_DGYRO_CUTOFF": _f(30.0, 0.0, 1000.0, "Hz", "Angular acceleration low pass cutoff"),
    # --- commander / navigator / ekf2 (used by the mock autopilot)
    "MIS_TAKEOFF_ALT": _f(2.5, 0.0, 80.0, "m", "Takeoff altitude"),
    "COM_OF_LOSS_T": _f(1.0, 0.0, 60.0, "s", "Time-out for offboard control loss"),
    "EKF2_EV_CTRL": _i(15, 0, 15, "", "External vision aiding bitmask (hpos, vpos, vel, yaw)"),
    "EKF2_EV_DELAY": _f(0.0, 0.0, 300.0, "ms", "Vision position estimator delay"),
}


def validate_param(name: str, value: float) -> float:
    """Return `value` as float if `name` is known and `value` is in range, else ValueError."""
    spec = PX4_PARAMS.get(name)
    if spec is None:
        raise ValueError(f"unknown parameter {name!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name}: value {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"parameter {name}: value {v} is not finite")
    if spec.type == "INT32" and v != round(v):
        raise ValueError(f"parameter {name}: value {v} is not an integer")
    if spec.min is not None and v < spec.min:
        raise ValueError(f"parameter {name}: value {v} below minimum {spec.min}")
    if spec.max is not None and v > spec.max:
        raise ValueError(f"parameter {name}: value {v} above maximum {spec.max}")
    return v


def default_params() -> dict[str, float]:
    """A fresh dict of every parameter at its PX4 default."""
    return {name: spec.default for name, spec in PX4_PARAMS.items()}
