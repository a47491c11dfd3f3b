"""Where mocap comes from: ``mocap.source`` = ``"zenoh"`` (default), ``"ros2"`` (a ROS 2 topic
read straight from DDS) or ``"motioncapture"`` (OptiTrack, Vicon, Qualisys, VRPN through
libmotioncapture). Every source feeds :meth:`gcs.mocap.client.MocapClient.feed` -> ``ingest``: one
path for rate, age, recording, forwarding and the gate.
"""

from __future__ import annotations

import os
from typing import Any

from gcs.mocap.client import MocapClient

SOURCES = ("zenoh", "ros2", "motioncapture")

LOOPBACK_CYCLONEDDS = (
    '<CycloneDDS><Domain id="any"><General><Interfaces>'
    '<NetworkInterface address="127.0.0.1" multicast="false"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
    '<Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>'
)
"""A ``CYCLONEDDS_URI`` value keeping DDS on loopback, unicast only (the simulator and tests)."""


def _get(mc: Any, name: str, default: Any) -> Any:
    return getattr(mc, name, default)


def make_client(mc: Any, **kwargs: Any) -> MocapClient:
    """The MocapClient for the ``[mocap]`` table ``mc`` (a ``MocapConfig``); ``kwargs`` go to
    MocapClient (``rate_window_s``, ``connect_timeout_s``, ``limits``)."""
    source = _get(mc, "source", "zenoh")
    if source == "zenoh":
        return MocapClient(
            list(mc.endpoints), mc.key, mc.format, mc.frame, mc.max_age_s,
            multicast=mc.multicast, zenoh_config=_get(mc, "zenoh_config", ""), **kwargs,
        )  # fmt: skip
    if source == "ros2":
        from gcs.mocap.sources.ros2 import Ros2Source

        src = Ros2Source(mc.topic, mc.domain_id, mc.format)
        return MocapClient([], src.topic, mc.format, mc.frame, mc.max_age_s, source=src, **kwargs)
    if source == "motioncapture":
        from gcs.mocap.sources.motioncapture import MotionCaptureSource

        src = MotionCaptureSource(mc.system, mc.hostname, mc.rigid_body)
        return MocapClient([], src.key, "compact", mc.frame, mc.max_age_s, source=src, **kwargs)
    raise ValueError(f"mocap.source: unknown {source!r}; allowed: {', '.join(SOURCES)}")


def loopback_dds_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default ``os.environ``) with ``CYCLONEDDS_URI`` set to loopback-only unless the
    user already set it."""
    out = dict(os.environ if env is None else env)
    out.setdefault("CYCLONEDDS_URI", LOOPBACK_CYCLONEDDS)
    return out
