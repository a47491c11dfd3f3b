"""Vehicle parameter sets: the reference's 270 g micro-quadrotor and PX4's SIH quadrotor.

Both are kept as rotorpy `quad_params` dictionaries (world ENU, body FLU, rotorpy's names and
units) and converted once into a `VehicleModel` in NED/FRD, the frame the simulator integrates in.

The "micro270" derivation (reference Table 4.1: 270 g, 20 x 20 x 4 cm, 3S 950 mAh LiPo,
3-blade 3040 propellers, T-motor F20II KV3250):

- Geometry: the 20 cm outer size includes the 3 in (76.2 mm) propellers, so the motor axes sit
  on a square of side 200 - 76 = 124 mm: rotors at (+-62, +-62) mm, arm 87.7 mm, PX4 quad-X
  motor order.
- Inertia: lumped masses, see `_micro270_inertia` (motors + propellers 4 x 11 g at the rotor
  positions, battery 78 g as a 70 x 35 x 22 mm box, FC + companion + ESC 55 g as a
  45 x 45 x 20 mm box, frame the remaining 93 g as a 124 x 124 x 4 mm plate), giving
  Ixx = 3.1e-4, Iyy = 3.3e-4, Izz = 6.3e-4 kg m^2.
- Rotor: static thrust and power coefficients of a 3 x 4 in three-blade propeller
  C_T = 0.17, C_P = 0.11 (rev/s convention); k_eta = C_T rho D^4 / (2 pi)^2 = 1.78e-7 N/(rad/s)^2,
  k_m = C_P rho D^5 / (2 pi)^3 = 1.40e-9 N m/(rad/s)^2 (k_m/k_eta = 7.9 mm).
- Motor: KV3250 on 3S (11.1 V) is 36 000 rpm unloaded; about 78 % under this propeller load,
  28 100 rpm = 2947 rad/s at full throttle: 1.54 N (157 g) per rotor, thrust/weight 2.3, hover
  throttle 0.43 (rotor speed 1930 rad/s). Time constant 30 ms (small brushless motor + ESC).
- Drag: frame drag 0.5 rho C_d A with C_d = 1.0 on 200 x 40 mm side area (c_Dx = c_Dy = 4.9e-3)
  and C_d = 1.2 on 120 cm^2 top area (c_Dz = 8.8e-3) N/(m/s)^2; rotor drag (H force) and induced
  inflow scaled from the Crazyflie's identified values (rotorpy crazyflie_params) by D^3:
  k_d = 4.7e-6, k_z = 3.4e-6 kg/rad, i.e. a linear drag of about 0.13 1/s at hover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params as _SIH_PARAMS

from .frames import T_FRD_FLU

GRAVITY = 9.81  # m/s^2, rotorpy's value
RHO_AIR = 1.225  # kg/m^3


def _box_inertia(m: float, a: float, b: float, c: float) -> np.ndarray:
    """Diagonal inertia (3,) of a solid box of mass m and edges a (x), b (y), c (z)."""
    return m / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def _micro270_inertia() -> np.ndarray:
    """Lumped-mass inertia (3,) kg m^2 of the 270 g micro-quadrotor (see module docstring)."""
    r = 0.062
    motors = 4 * 0.011 * np.array([r * r, r * r, 2 * r * r])
    battery = _box_inertia(0.078, 0.070, 0.035, 0.022)
    avionics = _box_inertia(0.055, 0.045, 0.045, 0.020)
    frame = _box_inertia(0.270 - 4 * 0.011 - 0.078 - 0.055, 0.124, 0.124, 0.004)
    return motors + battery + avionics + frame


def micro270_quad_params() -> dict:
    """rotorpy `quad_params` (ENU/FLU) of the reference's 270 g micro-quadrotor."""
    d_prop = 3.0 * 0.0254
    c_t, c_p = 0.17, 0.11
    k_eta = c_t * RHO_AIR * d_prop**4 / (2 * math.pi) ** 2
    k_m = c_p * RHO_AIR * d_prop**5 / (2 * math.pi) ** 3
    scale_cf = (d_prop / 0.046) ** 3  # Crazyflie propeller diameter 46 mm
    inertia = _micro270_inertia()
    r = 0.062
    return {
        "mass": 0.270,
        "Ixx": float(inertia[0]),
        "Iyy": float(inertia[1]),
        "Izz": float(inertia[2]),
        "Ixy": 0.0,
        "Ixz": 0.0,
        "Iyz": 0.0,
        "num_rotors": 4,
        # PX4 quad-X order: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right (FLU)
        "rotor_pos": {
            "r1": np.array([r, -r, 0.0]),
            "r2": np.array([-r, r, 0.0]),
            "r3": np.array([r, r, 0.0]),
            "r4": np.array([-r, -r, 0.0]),
        },
        "rotor_directions": np.array([-1, -1, 1, 1]),  # 1, 2 CCW; 3, 4 CW (rotorpy sign)
        "rI": np.zeros(3),
        "c_Dx": 0.5 * RHO_AIR * 1.0 * 0.200 * 0.040,
        "c_Dy": 0.5 * RHO_AIR * 1.0 * 0.200 * 0.040,
        "c_Dz": 0.5 * RHO_AIR * 1.2 * 0.012,
        "k_eta": k_eta,
        "k_m": k_m,
        "k_d": 1.0250e-6 * scale_cf,
        "k_z": 7.553e-7 * scale_cf,
        "k_h": 0.0,
        "k_flap": 0.0,
        "tau_m": 0.030,
        "rotor_speed_min": 0.0,
        "rotor_speed_max": 3250.0 * 11.1 * 0.78 * 2 * math.pi / 60.0,
        "motor_noise_std": 0.0,
    }


def sih_quad_params() -> dict:
    """rotorpy's `px4_sihsim_quadx_params` (PX4 SIH quadrotor X), copied."""
    p = dict(_SIH_PARAMS)
    p["rotor_pos"] = {k: np.array(v, dtype=float) for k, v in _SIH_PARAMS["rotor_pos"].items()}
    return p


@dataclass(frozen=True)
class VehicleModel:
    """Rigid-body quadrotor parameters in NED/FRD (rotorpy's model and units).

    rotor_pos (n, 3) m FRD; yaw_dir (n,) sign of each rotor's drag torque about body +z (FRD);
    c_d (3,) N/(m/s)^2 frame drag per body axis; k_eta N/(rad/s)^2; k_m N m/(rad/s)^2;
    k_d, k_z kg/rad rotor drag and induced inflow; k_h kg/m translational lift; k_flap kg m/rad;
    tau_m s motor time constant; w_min, w_max rad/s rotor speed limits.
    `param_defaults` are PX4 parameter defaults of this airframe (like a PX4 airframe file).
    """

    name: str
    mass: float
    inertia: np.ndarray
    rotor_pos: np.ndarray
    yaw_dir: np.ndarray
    c_d: np.ndarray
    k_eta: float
    k_m: float
    k_d: float
    k_z: float
    k_h: float
    k_flap: float
    tau_m: float
    w_min: float
    w_max: float
    param_defaults: dict = field(default_factory=dict)

    @classmethod
    def from_rotorpy(cls, name: str, qp: dict) -> VehicleModel:
        """Convert a rotorpy `quad_params` dict (ENU/FLU) to NED/FRD."""
        inertia = np.array(
            [
                [qp["Ixx"], qp["Ixy"], qp["Ixz"]],
                [qp["Ixy"], qp["Iyy"], qp["Iyz"]],
                [qp["Ixz"], qp["Iyz"], qp["Izz"]],
            ],
            dtype=float,
        )
        pos_flu = np.array([qp["rotor_pos"][k] for k in qp["rotor_pos"]], dtype=float)
        model = cls(
            name=name,
            mass=float(qp["mass"]),
            inertia=T_FRD_FLU @ inertia @ T_FRD_FLU,
            rotor_pos=pos_flu @ T_FRD_FLU,
            yaw_dir=-np.asarray(qp["rotor_directions"], dtype=float),
            c_d=np.array([qp.get("c_Dx", 0.0), qp.get("c_Dy", 0.0), qp.get("c_Dz", 0.0)]),
            k_eta=float(qp["k_eta"]),
            k_m=float(qp["k_m"]),
            k_d=float(qp.get("k_d", 0.0)),
            k_z=float(qp.get("k_z", 0.0)),
            k_h=float(qp.get("k_h", 0.0)),
            k_flap=float(qp.get("k_flap", 0.0)),
            tau_m=float(qp["tau_m"]),
            w_min=float(qp["rotor_speed_min"]),
            w_max=float(qp["rotor_speed_max"]),
        )
        return replace(model, param_defaults={"MPC_THR_HOVER": round(model.hover_throttle, 2)})

    @property
    def n_rotors(self) -> int:
        return int(self.rotor_pos.shape[0])

    @property
    def thrust_max(self) -> float:
        """Thrust of one rotor at full speed, N."""
        return self.k_eta * self.w_max**2

    @property
    def hover_throttle(self) -> float:
        """Normalized collective thrust (linear thrust model) that balances gravity."""
        return self.mass * GRAVITY / (self.n_rotors * self.thrust_max)

    def to_rotorpy(self) -> dict:
        """Back to a rotorpy `quad_params` dict (ENU/FLU)."""
        inertia = T_FRD_FLU @ self.inertia @ T_FRD_FLU
        pos = self.rotor_pos @ T_FRD_FLU
        return {
            "mass": self.mass,
            "Ixx": inertia[0, 0],
            "Iyy": inertia[1, 1],
            "Izz": inertia[2, 2],
            "Ixy": inertia[0, 1],
            "Ixz": inertia[0, 2],
            "Iyz": inertia[1, 2],
            "num_rotors": self.n_rotors,
            "rotor_pos": {f"r{i + 1}": pos[i].copy() for i in range(self.n_rotors)},
            "rotor_directions": -self.yaw_dir,
            "rI": np.zeros(3),
            "c_Dx": self.c_d[0],
            "c_Dy": self.c_d[1],
            "c_Dz": self.c_d[2],
            "k_eta": self.k_eta,
            "k_m": self.k_m,
            "k_d": self.k_d,
            "k_z": self.k_z,
            "k_h": self.k_h,
            "k_flap": self.k_flap,
            "tau_m": self.tau_m,
            "rotor_speed_min": self.w_min,
            "rotor_speed_max": self.w_max,
            "motor_noise_std": 0.0,
        }


PRESETS = {"micro270": micro270_quad_params, "sih": sih_quad_params}

#: Physical parameters a config may override (rotorpy names), with their allowed range.
OVERRIDABLE = {
    "mass": (0.01, 50.0),
    "Ixx": (1e-7, 10.0),
    "Iyy": (1e-7, 10.0),
    "Izz": (1e-7, 10.0),
    "c_Dx": (0.0, 10.0),
    "c_Dy": (0.0, 10.0),
    "c_Dz": (0.0, 10.0),
    "k_eta": (1e-12, 1.0),
    "k_m": (0.0, 1.0),
    "k_d": (0.0, 1.0),
    "k_z": (0.0, 1.0),
    "k_h": (0.0, 1.0),
    "k_flap": (0.0, 1.0),
    "tau_m": (0.001, 1.0),
    "rotor_speed_max": (1.0, 1e5),
}


def build_vehicle(preset: str, overrides: dict | None = None, drag_scale: float = 1.0):
    """VehicleModel of a preset with rotorpy-named overrides and a drag multiplier; its
    `param_defaults` (MPC_THR_HOVER) are those of the nominal preset.

    Raises ValueError naming the preset or the overridden key.
    """
    if preset not in PRESETS:
        raise ValueError(f"vehicle.preset: unknown preset {preset!r} (one of {sorted(PRESETS)})")
    qp = PRESETS[preset]()
    nominal = VehicleModel.from_rotorpy(preset, qp)
    for key, value in (overrides or {}).items():
        if key not in OVERRIDABLE:
            raise ValueError(f"vehicle.{key}: unknown vehicle parameter")
        lo, hi = OVERRIDABLE[key]
        v = float(value)
        if not lo <= v <= hi:
            raise ValueError(f"vehicle.{key}: {v} outside [{lo}, {hi}]")
        qp[key] = v
    if not 0.0 <= drag_scale <= 100.0:
        raise ValueError(f"vehicle.drag_scale: {drag_scale} outside [0, 100]")
    for key in ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z"):
        qp[key] = qp.get(key, 0.0) * drag_scale
    # airframe defaults come from the nominal preset: overrides (a payload, another battery)
    # are what the autopilot must discover, e.g. with its hover thrust estimator
    model = replace(VehicleModel.from_rotorpy(preset, qp), param_defaults=nominal.param_defaults)
    if model.hover_throttle >= 0.95:
        raise ValueError(f"vehicle: hover throttle {model.hover_throttle:.2f} >= 0.95 (too heavy)")
    return model
