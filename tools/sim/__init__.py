"""In-process quadrotor plant: rotorpy rigid-body dynamics + a PX4-like cascaded controller.

World NED (ground plane z = 0, z < 0 in the air), body FRD, SI units, quaternions w x y z
NED->FRD. A plain class: no threads, no clocks; `step` runs whole 250 Hz controller ticks.

```python
from tools.sim import Simulator, SimConfig, PX4_PARAMS
sim = Simulator(SimConfig.from_dict(toml_table), seed=0)   # see tools.sim.config for the keys
sim.reset(pos_ned=(0, 0, 0), yaw=0.0)      # at rest, disarmed, t = 0, random streams re-seeded
sim.arm(); sim.disarm(); sim.kill()
sim.set_target(pos=(3,) | None, vel=(3,) | None, acc=(3,) | None, yaw=rad | None)  # NaN ignored
state = sim.step(dt)                       # VehicleState(t, pos, vel, q, omega, acc, on_ground,
                                           #   armed, landed, motors (4,), rotor_speeds (4,))
sim.estimate                               # Estimate(t, pos, vel, q): the controller's input
sim.mocap_pose(rng=None)                   # MocapPose(t, pos, q): delayed truth + noise (NED)
sim.set_position_estimate(pos | None)      # external position source (e.g. delayed vision)
sim.set_wind_gust((3,)); sim.set_thrust_scale(k); sim.wind_at(pos=None)
sim.params["MPC_XY_P"]; sim.set_param("MPC_XY_P", 1.0)    # ValueError out of range, old kept
PX4_PARAMS["MPC_XY_P"]                     # ParamSpec(default, min, max, type, unit, ...)
ned_to_enu(v), q_ned_frd_to_enu_flu(q)     # and back: enu_to_ned, q_enu_flu_to_ned_frd
```
Vehicles: "micro270" (the reference's 270 g micro-quadrotor, derivation in tools.sim.vehicles)
and "sih" (PX4's SIH quadrotor, rotorpy's px4_sihsim_quadx_params). Closed-loop step fit:
`python -m tools.sim.identify`. Speed: `python tools/bench_sim.py`.
"""

from .config import SimConfig
from .frames import (
    enu_to_ned,
    ned_to_enu,
    q_enu_flu_to_ned_frd,
    q_ned_frd_to_enu_flu,
    quat_to_dcm,
    yaw_of,
)
from .params import PX4_PARAMS, ParamSpec, default_params, validate_param
from .simulator import Estimate, MocapPose, Simulator, Target, VehicleState
from .vehicles import PRESETS, VehicleModel, build_vehicle

__all__ = [
    "PRESETS",
    "PX4_PARAMS",
    "Estimate",
    "MocapPose",
    "ParamSpec",
    "SimConfig",
    "Simulator",
    "Target",
    "VehicleModel",
    "VehicleState",
    "build_vehicle",
    "default_params",
    "enu_to_ned",
    "ned_to_enu",
    "q_enu_flu_to_ned_frd",
    "q_ned_frd_to_enu_flu",
    "quat_to_dcm",
    "validate_param",
    "yaw_of",
]
