"""Is an uncommanded mode change a pilot taking over? Two independent witnesses must agree.

1. The autopilot's own heartbeats (`gcs.link.lock` keeps them, one per heartbeat, from the
   locked autopilot only): the trailing run of heartbeats reporting a main mode other than
   OFFBOARD holds at least CONFIRM_HEARTBEATS of them over at least CONFIRM_SPAN_S, longer
   than PX4's heartbeat period (1 s, `streams/HEARTBEAT.hpp` at 1 Hz), so a burst of forged
   heartbeats between two of the autopilot's own does not make a run.
2. The telemetry shows the vehicle no longer follows the GCS's stream. PX4's position
   controller takes its setpoint from the mode flown (`mc_pos_control`: in Offboard the
   GCS's setpoint, in Position/Hold the latched point, in Land the descent) and PX4 streams
   it as POSITION_TARGET_LOCAL_NED (`src/modules/mavlink/streams/POSITION_TARGET_LOCAL_NED.hpp`
   from uORB vehicle_local_position_setpoint, `PositionControl::getLocalPositionSetpoint`).
   In Offboard that target is one of the setpoints the GCS sent (to float32 precision); a
   target that matches none of those sent in the last SENT_WINDOW_S is another mode's. Without
   a fresh target, LOCAL_POSITION_NED farther than the tracking bound from every setpoint sent
   in that window also shows it. An autopilot that never streamed a target leaves the
   heartbeats alone to decide.

Heartbeats that say "left" while PX4's target is still the GCS's setpoint are not a pilot (a
pilot's mode would set its own target): forged or corrupted. The campaign keeps streaming and,
if such doubt persists for DOUBT_LAND_S, lands (`gcs.engine.safety.policy`, cause
"mode-unconfirmed").

Times are monotonic seconds; positions NED metres in the autopilot's local frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "CONFIRM_HEARTBEATS",
    "CONFIRM_SPAN_S",
    "DOUBT_CLEAR_S",
    "DOUBT_LAND_S",
    "follows_stream",
    "heartbeats_left",
    "is_offboard",
    "is_pilot_mode",
    "pilot_flies",
]

PX4_OFFBOARD = 6
"""PX4 main mode OFFBOARD (custom_mode bits 16-23, `src/modules/commander/px4_custom_mode.h`)."""
CONFIRM_HEARTBEATS = 3
"""Consecutive heartbeats of the autopilot that must report another mode."""
CONFIRM_SPAN_S = 1.2
"""... over at least this long [s] (more than PX4's 1 s heartbeat period)."""
SENT_WINDOW_S = 1.0
"""PX4's target is compared with the setpoints sent this long before it arrived [s]
(COM_OF_LOSS_T's default: PX4 flies the last setpoint at most that long)."""
TARGET_MATCH_M = 1e-3
"""PX4's target within this of a setpoint sent is that setpoint [m] (float32 on the wire:
6e-5 m at 1 km)."""
TELEMETRY_FRESH_S = 0.5
"""A target or position older than this says nothing [s]."""
DOUBT_LAND_S = 5.0
"""Heartbeats that keep contradicting the telemetry this long end the flight: land [s]."""
DOUBT_CLEAR_S = 3.0
"""No heartbeat reporting another mode for this long (and OFFBOARD reported): doubt cleared
[s]."""


def is_offboard(custom_mode: int) -> bool:
    """Whether a PX4 HEARTBEAT custom_mode is OFFBOARD."""
    return (int(custom_mode) >> 16) & 0xFF == PX4_OFFBOARD


PX4_PILOT_MODES = frozenset({1, 2, 3, 5, 7, 8})
"""PX4 main modes only a pilot selects: MANUAL, ALTCTL, POSCTL, ACRO, STABILIZED, RATTITUDE
(`px4_custom_mode.h`)."""


def is_pilot_mode(custom_mode: int) -> bool:
    """Whether a PX4 HEARTBEAT custom_mode is a mode only a pilot selects."""
    return (int(custom_mode) >> 16) & 0xFF in PX4_PILOT_MODES


def pilot_flies(
    beats: Sequence[tuple[float, int]],
    n: int = CONFIRM_HEARTBEATS,
    span_s: float = CONFIRM_SPAN_S,
) -> bool:
    """Whether the autopilot's heartbeats (t, custom_mode), oldest first, say a pilot flies:
    the trailing run of pilot modes holds at least `n` of them over at least `span_s` [s]. A
    forger's heartbeats between the autopilot's own (which report the GCS's mode) never make
    such a run."""
    run: list[tuple[float, int]] = []
    for beat in reversed(beats):
        if not is_pilot_mode(beat[1]):
            break
        run.append(beat)
    return len(run) >= n and run[0][0] - run[-1][0] >= span_s


def trailing_run(beats: Sequence[tuple[float, int]]) -> list[tuple[float, int]]:
    """The heartbeats (t, custom_mode) after the last OFFBOARD one (oldest first)."""
    run: list[tuple[float, int]] = []
    for beat in reversed(beats):
        if is_offboard(beat[1]):
            break
        run.append(beat)
    return run[::-1]


def heartbeats_left(
    beats: Sequence[tuple[float, int]],
    n: int = CONFIRM_HEARTBEATS,
    span_s: float = CONFIRM_SPAN_S,
) -> bool:
    """Whether the heartbeats (t, custom_mode), oldest first, say the autopilot left OFFBOARD:
    the trailing run of other modes has at least `n` heartbeats over at least `span_s` [s]."""
    run = trailing_run(beats)
    return len(run) >= n and run[-1][0] - run[0][0] >= span_s


def follows_stream(
    sent: Sequence[tuple[float, np.ndarray]],
    status,
    since: float,
    now: float,
    bound: float,
) -> bool | None:
    """Whether the telemetry shows the vehicle flying the GCS's stream.

    Args:
        sent: (t, pos (3,)) of the setpoints sent, oldest first.
        status: the `gcs.link.vehicle.VehicleStatus` (target, t_target, position, t_position).
        since: only telemetry received after this counts (the mode change) [s].
        now: the current time [s].
        bound: the tracking bound [m] (`safety.max_deviation`).

    Returns True when PX4's target is a setpoint sent, False when it is not or (without a
    fresh target) the position is beyond `bound` from every setpoint sent, None when the
    telemetry cannot tell.
    """

    def window(t: float) -> np.ndarray:
        pts = [p for ts, p in sent if t - SENT_WINDOW_S <= ts <= t]
        return np.asarray(pts, float).reshape(-1, 3)

    def fresh(t: float) -> bool:
        return math.isfinite(t) and t > since and now - t <= TELEMETRY_FRESH_S

    if fresh(status.t_target):
        pts = window(status.t_target)
        target = np.asarray(status.target, float)
        if len(pts) == 0:
            return None
        if not np.all(np.isfinite(target)):  # the GCS sends positions only
            return False
        return bool(np.min(np.linalg.norm(pts - target, axis=1)) <= TARGET_MATCH_M)
    if fresh(status.t_position):
        pts = window(status.t_position)
        pos = np.asarray(status.position, float)
        far = len(pts) and np.all(np.isfinite(pos))
        if far and np.min(np.linalg.norm(pts - pos, axis=1)) > bound:
            return False
    return None
