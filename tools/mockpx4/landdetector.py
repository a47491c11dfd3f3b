"""The multicopter land detector and the commander's automatic disarm.

Follows ``src/modules/land_detector/MulticopterLandDetector.cpp`` and ``LandDetector.cpp``:
"landed" is the last of three hysteresis stages (ground contact, maybe landed, landed), each
LNDMC_TRIG_TIME / 3 long; ground contact needs low thrust, a commanded descent (in modes with
climb-rate control) and no vertical movement faster than LNDMC_Z_VEL_MAX; leaving "landed" is
immediate (lift-off). ``Commander.cpp`` auto-disarm: COM_DISARM_LAND after a landing once the
vehicle has flown, COM_DISARM_PRFLT after arming when it never took off (both disabled when
<= 0), with PX4's "Disarmed by landing" / "Disarmed by auto preflight disarming".

Without a vertical velocity estimate PX4 declares "maybe landed" after 8 s at minimum thrust.
Simplification: "low thrust and touching the ground" is the simulator's ground contact with
a setpoint that does not ask to climb (``sim.landed``), not a thrust threshold.
"""

from __future__ import annotations

import math

NO_VZ_TRIGGER_S = 8.0  # _minimum_thrust_8s_hysteresis: landed without a vertical estimate


class LandDetector:
    """``update`` once per tick; ``landed`` as PX4's vehicle_land_detected.landed."""

    def __init__(self) -> None:
        self.landed = True
        self.contact_since: float | None = None

    def update(
        self, t: float, armed: bool, touching: bool, descending: bool, vz: float | None, params
    ) -> bool:
        """``touching``: on the ground with low thrust; ``descending``: a descent is commanded;
        ``vz`` [m/s] the estimated vertical speed, None without a vertical estimate (then PX4
        needs 8 s of minimum thrust instead). Returns ``landed``."""
        if not armed:
            self.landed, self.contact_since = True, None
            return True
        vmax = float(params.get("LNDMC_Z_VEL_MAX", 0.25)) * (2.5 if self.landed else 1.0)
        still = vz is None or abs(vz) < vmax
        contact = touching and (descending or self.landed) and still
        if not contact:
            self.landed, self.contact_since = False, None
            return False
        if self.contact_since is None:
            self.contact_since = t
        trig = float(params.get("LNDMC_TRIG_TIME", 1.0)) if vz is not None else NO_VZ_TRIGGER_S
        if t - self.contact_since >= trig - 1e-9:
            self.landed = True
        return self.landed


class AutoDisarm:
    """Commander's auto-disarm timers; ``update`` returns the disarm reason or None."""

    def __init__(self) -> None:
        self.taken_off = False
        self._armed_at = 0.0
        self._landed_since: float | None = None

    def on_arm(self, t: float) -> None:
        self.taken_off = False
        self._armed_at = t
        self._landed_since = None

    def update(self, t: float, landed: bool, params) -> str | None:
        if not landed:
            self.taken_off = True
            self._landed_since = None
            return None
        if self._landed_since is None:
            self._landed_since = t
        if self.taken_off:
            limit = float(params.get("COM_DISARM_LAND", 2.0))
            if limit > 0 and t - self._landed_since >= limit:
                return "landing"
        else:
            limit = float(params.get("COM_DISARM_PRFLT", 10.0))
            if limit > 0 and t - self._armed_at >= limit and math.isfinite(limit):
                return "auto preflight disarming"
        return None
