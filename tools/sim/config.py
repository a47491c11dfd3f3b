"""`SimConfig`: vehicle, wind, noise, latency, mocap and PX4 parameters of the simulated world.

Built from a TOML-like dict (`SimConfig.from_dict`), tables and keys:

```toml
[vehicle]
preset = "micro270"        # "micro270" (reference Table 4.1) | "sih" (PX4 SIH quadrotor)
drag_scale = 1.0           # multiplies frame drag, rotor drag and induced inflow
aero = true                # aerodynamic drag on/off
# any of: mass, Ixx, Iyy, Izz, c_Dx, c_Dy, c_Dz, k_eta, k_m, k_d, k_z, k_h, k_flap, tau_m,
# rotor_speed_max (rotorpy names and units) override the preset

[wind]                     # NED, m/s
steady = [0.0, 0.0, 0.0]
gradient = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]   # 1/s: += G @ (p - origin)
origin = [0.0, 0.0, 0.0]
column_speed = 0.0         # a cylinder of wind (rotorpy WindTunnel) ...
column_direction = [1.0, 0.0, 0.0]
column_radius = 0.5
column_center = [0.0, 0.0, 0.0]
dryden_sigma = [0.0, 0.0, 0.0]   # turbulence intensity per axis (non-repetitive)
dryden_altitude = 2.0
dryden_airspeed = 1.0

[noise]                    # estimator noise seen by the controller (non-repetitive)
pos_std = 0.0              # m
vel_std = 0.0              # m/s
gyro_std = 0.0             # rad/s
motor_std = 0.0            # rad/s added to each rotor speed every step (rotorpy motor noise)

[latency]
setpoint = 0.0             # s between set_target and the controller using it (repetitive)

[mocap]                    # the pose `Simulator.mocap_pose` returns
pos_std = 0.0005           # m
att_std_deg = 0.1          # deg, per axis
delay = 0.0                # s

[controller]
rate_hz = 250.0            # controller and physics step

[params]                   # PX4 parameter overrides, e.g. MPC_XY_P = 0.95
```
Every table and key is optional; unknown ones raise ValueError naming the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from .params import validate_param
from .vehicles import OVERRIDABLE, PRESETS


def _vec(key: str, value, n: int = 3) -> tuple:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{key}: expected {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def _num(key: str, value, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{key}: expected a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{key}: expected a number, got {value!r}") from None
    if not (lo <= v <= hi):
        raise ValueError(f"{key}: {v} outside [{lo}, {hi}]")
    return v


@dataclass(frozen=True)
class VehicleConfig:
    preset: str = "micro270"
    drag_scale: float = 1.0
    aero: bool = True
    overrides: dict = field(default_factory=dict)


@dataclass(frozen=True)
class WindConfig:
    steady: tuple = (0.0, 0.0, 0.0)
    gradient: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    origin: tuple = (0.0, 0.0, 0.0)
    column_speed: float = 0.0
    column_direction: tuple = (1.0, 0.0, 0.0)
    column_radius: float = 0.5
    column_center: tuple = (0.0, 0.0, 0.0)
    dryden_sigma: tuple = (0.0, 0.0, 0.0)
    dryden_altitude: float = 2.0
    dryden_airspeed: float = 1.0


@dataclass(frozen=True)
class NoiseConfig:
    pos_std: float = 0.0
    vel_std: float = 0.0
    gyro_std: float = 0.0
    motor_std: float = 0.0


@dataclass(frozen=True)
class LatencyConfig:
    setpoint: float = 0.0


@dataclass(frozen=True)
class MocapConfig:
    pos_std: float = 0.0005
    att_std_deg: float = 0.1
    delay: float = 0.0


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = 250.0


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulator needs besides the seed. Build with `from_dict`."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    params: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict | None) -> SimConfig:
        """Parse a TOML table (see the module docstring); ValueError names a bad key."""
        d = dict(d or {})
        tables = {"vehicle", "wind", "noise", "latency", "mocap", "controller", "params"}
        for key in d:
            if key not in tables:
                raise ValueError(f"{key}: unknown sim config table (one of {sorted(tables)})")
            if not isinstance(d[key], dict):
                raise ValueError(f"{key}: expected a table")
        return cls(
            vehicle=_vehicle(d.get("vehicle", {})),
            wind=_wind(d.get("wind", {})),
            noise=_simple(NoiseConfig, "noise", d.get("noise", {}), lo=0.0, hi=1000.0),
            latency=_simple(LatencyConfig, "latency", d.get("latency", {}), lo=0.0, hi=2.0),
            mocap=_simple(MocapConfig, "mocap", d.get("mocap", {}), lo=0.0, hi=10.0),
            controller=_controller(d.get("controller", {})),
            params={k: validate_param(k, v) for k, v in d.get("params", {}).items()},
        )


def _simple(kind, table: str, d: dict, lo: float, hi: float):
    names = {f.name for f in fields(kind)}
    out = {}
    for key, value in d.items():
        if key not in names:
            raise ValueError(f"{table}.{key}: unknown key (one of {sorted(names)})")
        out[key] = _num(f"{table}.{key}", value, lo, hi)
    return kind(**out)


def _vehicle(d: dict) -> VehicleConfig:
    out: dict = {"overrides": {}}
    for key, value in d.items():
        if key == "preset":
            if value not in PRESETS:
                raise ValueError(f"vehicle.preset: unknown preset {value!r} ({sorted(PRESETS)})")
            out["preset"] = value
        elif key == "drag_scale":
            out["drag_scale"] = _num("vehicle.drag_scale", value, 0.0, 100.0)
        elif key == "aero":
            if not isinstance(value, bool):
                raise ValueError(f"vehicle.aero: expected true/false, got {value!r}")
            out["aero"] = value
        elif key in OVERRIDABLE:
            lo, hi = OVERRIDABLE[key]
            out["overrides"][key] = _num(f"vehicle.{key}", value, lo, hi)
        else:
            raise ValueError(f"vehicle.{key}: unknown key")
    return VehicleConfig(**out)


def _wind(d: dict) -> WindConfig:
    out: dict = {}
    for key, value in d.items():
        k = f"wind.{key}"
        if key in ("steady", "origin", "column_direction", "column_center"):
            out[key] = _vec(k, value)
        elif key == "dryden_sigma":
            out[key] = _vec(k, value)
            if min(out[key]) < 0:
                raise ValueError(f"{k}: must be >= 0")
        elif key == "gradient":
            arr = np.asarray(value, dtype=float)
            if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{k}: expected a 3 x 3 matrix, got {value!r}")
            out[key] = tuple(tuple(float(v) for v in row) for row in arr)
        elif key in ("column_speed",):
            out[key] = _num(k, value, -50.0, 50.0)
        elif key == "column_radius":
            out[key] = _num(k, value, 0.0, 1e3)
        elif key == "dryden_altitude":
            out[key] = _num(k, value, 0.1, 1e3)
        elif key == "dryden_airspeed":
            out[key] = _num(k, value, 0.1, 100.0)
        else:
            raise ValueError(f"{k}: unknown key")
    return WindConfig(**out)


def _controller(d: dict) -> ControllerConfig:
    out = {}
    for key, value in d.items():
        if key != "rate_hz":
            raise ValueError(f"controller.{key}: unknown key (one of ['rate_hz'])")
        out[key] = _num("controller.rate_hz", value, 100.0, 2000.0)
    return ControllerConfig(**out)
