"""How far PX4's own estimate is from mocap: the position and attitude gaps that the readiness
check (`gcs.px4.checks`) and the flight monitor (`gcs.engine.safety.monitor`) judge, and the
heading of an attitude.

Frames: positions NED [m]; quaternions w x y z, NED -> FRD (MAVLink ATTITUDE_QUATERNION).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["TELEMETRY_FRESH_S", "attitude_gap_deg", "estimate_gaps", "yaw_deg"]

TELEMETRY_FRESH_S = 0.2
"""PX4's estimate older than this is not compared with mocap [s] (50 Hz telemetry: 10 periods)."""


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
