"""The pilot-takeover witnesses (gcs.engine.safety.takeover): PX4's target against the setpoints the
GCS sent, and the position against the tracking bound."""

from __future__ import annotations

import math

import numpy as np

from gcs.engine.safety.takeover import SENT_WINDOW_S, follows_stream, heartbeats_left
from gcs.link.vehicle import VehicleStatus

NAN3 = (math.nan,) * 3
OFFBOARD, POSCTL = 6 << 16, 3 << 16


def sent_path(t1: float, rate: float = 50.0):
    """A stream moving north at 1 m/s up to `t1` [s]: [(t, pos (3,))]."""
    return [(t, np.array([t, 0.0, -1.0])) for t in np.arange(0.0, t1, 1.0 / rate)]


def status(target=NAN3, t_target=math.nan, position=NAN3, t_position=math.nan):
    return VehicleStatus(target=target, t_target=t_target, position=position, t_position=t_position)


def test_px4s_target_is_or_is_not_a_setpoint_sent() -> None:
    sent = sent_path(10.0)
    ours = tuple(np.float32(x).item() for x in sent[-10][1])  # what MAVLink carries: float32
    assert follows_stream(sent, status(ours, 9.95), since=9.0, now=10.0, bound=0.5) is True
    held = (9.43, 0.02, -1.0)  # Position mode latched a point near, but not on, the stream
    assert follows_stream(sent, status(held, 9.95), since=9.0, now=10.0, bound=0.5) is False
    land = (9.8, 0.0, math.nan)  # Land: no vertical position
    assert follows_stream(sent, status(land, 9.95), since=9.0, now=10.0, bound=0.5) is False
    old = (float(sent[0][1][0]), 0.0, -1.0)  # a setpoint of long ago is not ours any more
    assert sent[-1][0] - sent[0][0] > SENT_WINDOW_S
    assert follows_stream(sent, status(old, 9.95), since=9.0, now=10.0, bound=0.5) is False
    # a target from before the mode change, or a stale one, says nothing
    assert follows_stream(sent, status(held, 8.9), since=9.0, now=10.0, bound=0.5) is None
    assert follows_stream(sent, status(held, 9.3), since=9.0, now=10.0, bound=0.5) is None


def test_without_a_target_the_position_beyond_the_bound_shows_it() -> None:
    sent = sent_path(10.0)
    near = status(position=(9.7, 0.2, -1.0), t_position=9.98)
    far = status(position=(9.7, 0.8, -1.0), t_position=9.98)
    assert follows_stream(sent, near, since=9.0, now=10.0, bound=0.5) is None
    assert follows_stream(sent, far, since=9.0, now=10.0, bound=0.5) is False
    assert follows_stream([], far, since=9.0, now=10.0, bound=0.5) is None


def test_heartbeats_must_cover_more_than_a_heartbeat_period() -> None:
    beats = [(0.0, OFFBOARD), (1.0, POSCTL), (1.1, POSCTL), (1.2, POSCTL)]
    assert not heartbeats_left(beats)
    assert heartbeats_left([*beats, (2.2, POSCTL)])
    assert not heartbeats_left([*beats, (2.2, POSCTL), (2.3, OFFBOARD)])
    assert not heartbeats_left([(1.0, POSCTL), (2.5, POSCTL)])  # two beats are not three
