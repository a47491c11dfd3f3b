"""In-process quadrotor plant: rotorpy rigid-body dynamics + a PX4-like cascaded controller.

```python
from tools.sim import Simulator, SimConfig, PX4_PARAMS
sim = Simulator(SimConfig.from_dict({"vehicle": {"preset": "micro270"}}), seed=0)
sim.reset(pos_ned=(0, 0, 0), yaw=0.0)
sim.arm()
sim.set_target(pos=(0, 0, -1.5))
state = sim.step(5.0)
```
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
