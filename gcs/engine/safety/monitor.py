"""Detection: the monitors look at the latest mocap sample and the vehicle's status and name
what is wrong as an `Abort` (its `Cause` typed, its detail for people); what is done about it
is `gcs.engine.safety.policy`'s.

Frames: mocap and PX4 positions NED [m]; quaternions w x y z, NED -> FRD.
"""

from __future__ import annotations

import math

from gcs.engine.safety.policy import Abort, Cause
from gcs.mocap import checks as mocap_checks
from gcs.px4.gaps import estimate_gaps

__all__ = ["FlightMonitor", "mocap_abort"]

TELEMETRY_TIMEOUT_S = 1.0
"""No LOCAL_POSITION_NED for this long while heartbeats come: the position is lost [s]."""
HEARTBEAT_GAP_S = 1.0
"""Neither position nor attitude for this long: the link is lost [s]."""
ATTITUDE_ALIVE_S = 0.3
"""Attitude newer than this while the position is stale: the autopilot still talks, so the
position alone is lost; older, both streams are stalling and the link monitor decides [s]."""
GAP_PERSIST_S = 0.3
"""A gap must persist this long in flight before it aborts (one stale sample is not) [s]."""


def mocap_abort(mocap, cfg, in_air: bool) -> Abort | None:
    """What the mocap stream says against flying on (`gcs.mocap.checks`): its latched alarm
    (MOCAP_IMPLAUSIBLE), or the measured position outside the geofence in the air (GEOFENCE)."""
    if why := mocap_checks.stream_alarm(mocap):
        return Abort(Cause.MOCAP_IMPLAUSIBLE, why)
    if in_air and (why := mocap_checks.outside_fence(mocap, cfg)):
        return Abort(Cause.GEOFENCE, why)
    return None


class FlightMonitor:
    """What stops a flight now: link, PX4's position, mocap age, estimate and attitude gaps.

    Args:
        cfg: the configuration (mocap.max_age_s, safety.max_estimate_gap, max_attitude_gap).
    """

    def __init__(self, cfg):
        self.cfg = cfg
        self._gap_since: float | None = None

    def reset(self) -> None:
        self._gap_since = None

    def problem(self, vehicle, mocap, now: float) -> Abort | None:
        """What stops the flight at `now` [s, monotonic], or None when all is well."""
        st = vehicle.status
        if not st.connected:
            return Abort(Cause.LINK, "link lost")
        t_any = max(
            st.t_position if math.isfinite(st.t_position) else -math.inf,
            st.t_attitude if math.isfinite(st.t_attitude) else -math.inf,
        )
        if now - t_any > HEARTBEAT_GAP_S:
            return Abort(Cause.LINK, f"link lost (no telemetry for {now - t_any:.1f} s)")
        if (
            math.isfinite(st.t_position)
            and now - st.t_position > TELEMETRY_TIMEOUT_S
            and now - st.t_attitude <= ATTITUDE_ALIVE_S
        ):
            return Abort(
                Cause.POSITION,
                f"position lost: no LOCAL_POSITION_NED for {now - st.t_position:.1f} s while "
                "the autopilot still reports attitude",
            )
        latest = mocap.latest
        age = mocap.age_s(now) if latest is not None else math.inf
        max_age = self.cfg.mocap.max_age_s
        if age > max_age:
            return Abort(Cause.MOCAP, f"mocap lost (age {age:.2f} s > mocap.max_age_s {max_age} s)")
        if abort := mocap_abort(mocap, self.cfg, st.in_air):  # plausibility, fence
            return abort
        sf = self.cfg.safety
        gap, att = estimate_gaps(latest, st, now)
        why = None
        if math.isfinite(gap) and gap > sf.max_estimate_gap:
            why = Abort(
                Cause.ESTIMATE,
                f"estimate gap: PX4's position is {gap:.2f} m from mocap "
                f"(safety.max_estimate_gap {sf.max_estimate_gap} m)",
            )
        elif math.isfinite(att) and att > sf.max_attitude_gap:
            why = Abort(
                Cause.ESTIMATE,
                f"attitude gap: PX4's attitude is {att:.0f} deg from mocap "
                f"(safety.max_attitude_gap {sf.max_attitude_gap:g} deg)",
            )
        if why is None:
            self._gap_since = None
            return None
        if self._gap_since is None:
            self._gap_since = now
        return why if now - self._gap_since >= GAP_PERSIST_S else None
