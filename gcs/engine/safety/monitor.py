"""Monitors: each looks at the latest mocap sample and the vehicle's status and names what is
wrong, as an abort reason whose first words are its cause (`gcs.engine.safety.policy.cause_of`).

Frames: mocap and PX4 positions NED [m]; quaternions w x y z, NED -> FRD.
"""

from __future__ import annotations

import math
import time

import numpy as np

from gcs.mocap import checks as mocap_checks

__all__ = ["FlightMonitor", "attitude_gap_deg", "estimate_gaps", "yaw_deg"]

TELEMETRY_TIMEOUT_S = 1.0
"""No LOCAL_POSITION_NED for this long while heartbeats come: the position is lost [s]."""
HEARTBEAT_GAP_S = 1.0
"""Neither position nor attitude for this long: the link is lost [s]."""
TELEMETRY_FRESH_S = 0.2
"""PX4's estimate older than this is not compared with mocap [s] (50 Hz telemetry: 10 periods)."""
ATTITUDE_ALIVE_S = 0.3
"""Attitude newer than this while the position is stale: the autopilot still talks, so the
position alone is lost; older, both streams are stalling and the link monitor decides [s]."""
GAP_PERSIST_S = 0.3
"""A gap must persist this long in flight before it aborts (one stale sample is not) [s]."""


def attitude_gap_deg(q_a, q_b) -> float:
    """The rotation angle between two attitudes (w x y z) [deg]; NaN if either is unknown."""
    a, b = np.asarray(q_a, float), np.asarray(q_b, float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return math.nan
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na == 0 or nb == 0:
        return math.nan
    d = abs(float(np.dot(a / na, b / nb)))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def yaw_deg(q) -> float:
    """Heading of an attitude (w x y z, NED -> FRD) [deg, 0 = north, +east]."""
    w, x, y, z = (float(v) for v in q)
    return math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def estimate_gaps(mocap_sample, status, now: float | None = None) -> tuple[float, float]:
    """(position gap [m], attitude gap [deg]) between the newest mocap sample and PX4's own
    estimate (LOCAL_POSITION_NED moved on with its velocity to the sample's time,
    ATTITUDE_QUATERNION); NaN where either is unknown or, with `now` [s, monotonic], older
    than TELEMETRY_FRESH_S (a stalled link is the link monitor's business, not a gap)."""
    if mocap_sample is None:
        return math.nan, math.nan
    pos = np.asarray(status.position, float)
    gap = att = math.nan
    fresh_pos = now is None or now - status.t_position <= TELEMETRY_FRESH_S
    if np.all(np.isfinite(pos)) and fresh_pos:
        vel = np.asarray(status.velocity, float)
        dt = mocap_sample.t - status.t_position
        if np.all(np.isfinite(vel)) and math.isfinite(dt) and abs(dt) <= TELEMETRY_FRESH_S:
            pos = pos + vel * dt
        gap = float(np.linalg.norm(np.asarray(mocap_sample.pos, float) - pos))
    if now is None or now - status.t_attitude <= TELEMETRY_FRESH_S:
        att = attitude_gap_deg(mocap_sample.q, status.attitude)
    return gap, att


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

    def problem(self, vehicle, mocap, now: float | None = None) -> str | None:
        """The abort reason, or None when all is well."""
        now = time.monotonic() if now is None else now
        st = vehicle.status
        if not st.connected:
            return "link lost"
        t_any = max(
            st.t_position if math.isfinite(st.t_position) else -math.inf,
            st.t_attitude if math.isfinite(st.t_attitude) else -math.inf,
        )
        if now - t_any > HEARTBEAT_GAP_S:
            return f"link lost (no telemetry for {now - t_any:.1f} s)"
        if (
            math.isfinite(st.t_position)
            and now - st.t_position > TELEMETRY_TIMEOUT_S
            and now - st.t_attitude <= ATTITUDE_ALIVE_S
        ):
            return (
                f"position lost: no LOCAL_POSITION_NED for {now - st.t_position:.1f} s while "
                "the autopilot still reports attitude"
            )
        latest = mocap.latest
        age = mocap.age_s(now) if latest is not None else math.inf
        max_age = self.cfg.mocap.max_age_s
        if age > max_age:
            return f"mocap lost (age {age:.2f} s > mocap.max_age_s {max_age} s)"
        if why := mocap_checks.flight_problem(mocap, self.cfg, st.in_air):  # plausibility, fence
            return why
        sf = self.cfg.safety
        gap, att = estimate_gaps(latest, st, now)
        why = None
        if math.isfinite(gap) and gap > sf.max_estimate_gap:
            why = (
                f"estimate gap: PX4's position is {gap:.2f} m from mocap "
                f"(safety.max_estimate_gap {sf.max_estimate_gap} m)"
            )
        elif math.isfinite(att) and att > sf.max_attitude_gap:
            why = (
                f"attitude gap: PX4's attitude is {att:.0f} deg from mocap "
                f"(safety.max_attitude_gap {sf.max_attitude_gap:g} deg)"
            )
        if why is None:
            self._gap_since = None
            return None
        if self._gap_since is None:
            self._gap_since = now
        return why if now - self._gap_since >= GAP_PERSIST_S else None
