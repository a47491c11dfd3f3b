"""PX4's own limits on the learner's input, read from the autopilot (MPC_* through MAVSDK
Param, `mission.limits.PARAMS`) as `mission.limits.VehicleLimits` (README "Aggressive flight":
they bound du_dt and d2u_dt2 per axis; `learner.limits = "config"` skips them)."""

from __future__ import annotations

from collections.abc import Callable

from gcs.link.vehicle import VehicleError

__all__ = ["read_limits"]


async def read_limits(vehicle, lcfg, warn: Callable[[str, str], None]):
    """The vehicle's limits for `lcfg` (`mission.config.LearnerConfig`), None when
    `lcfg.limits` is not "vehicle". A parameter that cannot be read is said through
    `warn(kind, message)` and left out; LimitsError if the desired path exceeds them."""
    from mission.limits import PARAMS, vehicle_limits

    if lcfg.limits != "vehicle":
        return None
    params = {}
    for name in PARAMS:
        try:
            params[name] = float(await vehicle.get_param(name, float))
        except VehicleError as exc:
            warn("limits", f"{name} not read from the autopilot: {exc}")
    return vehicle_limits(lcfg, params, "the autopilot")
