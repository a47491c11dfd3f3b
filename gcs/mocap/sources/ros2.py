"""Mocap from a ROS 2 topic, read straight from DDS with cyclonedds: no ROS installation, no
bridge.

The reader joins DDS domain ``domain_id`` on the topic ``rt/<topic>`` with ROS 2's type name
(``geometry_msgs::msg::dds_::PoseStamped_`` or ``nav_msgs::msg::dds_::Odometry_``) and the
reliability and durability of ROS 2's sensor-data profile (rmw ``qos_profile_sensor_data``:
best effort, volatile), which vrpn_mocap publishes with by default (its ``sensor_data_qos``
parameter) and which also match reliable publishers (motion_capture_tracking, mocap4ros2, most
others). History is not part of QoS matching: the reader keeps the last
:data:`READER_DEPTH` samples (the profile's 5 would lose samples whenever the GCS stalls for
more than 20 ms at 240 Hz).
Each sample's raw CDR bytes go to `gcs.mocap.client.MocapClient.feed`, decoded there exactly as
the same message bridged onto Zenoh.

Network: cyclonedds reads ``CYCLONEDDS_URI`` (an XML file or inline XML) when the domain is
created, so interfaces, peers and multicast are configured the way cyclonedds users expect.
"""

from __future__ import annotations

import logging
import os
import time
from typing import TYPE_CHECKING

from gcs.mocap.client import MocapError
from gcs.mocap.sources.ros2_types import TYPES, dds_topic

if TYPE_CHECKING:
    from gcs.mocap.client import MocapClient

log = logging.getLogger(__name__)

READER_DEPTH = 256
"""Samples the reader holds until they are taken (about 1 s at 240 Hz)."""


class Ros2Source:
    """Subscribe to ``topic`` (a ROS 2 name, e.g. ``/vrpn_mocap/cf1/pose``) on DDS domain
    ``domain_id`` (0..232); ``fmt`` ``"ros2-posestamped"`` or ``"ros2-odometry"``."""

    def __init__(self, topic: str, domain_id: int = 0, fmt: str = "ros2-posestamped") -> None:
        if fmt not in TYPES:
            raise ValueError(f"fmt: the ros2 source reads {', '.join(TYPES)}, got {fmt!r}")
        if not 0 <= int(domain_id) <= 232:
            raise ValueError(f"domain_id: must be in [0, 232], got {domain_id!r}")
        self.topic = dds_topic(topic)
        self.domain_id = int(domain_id)
        self.fmt = fmt
        self._participant = None
        self._reader = None
        self._client: MocapClient | None = None

    def describe(self) -> str:
        uri = "CYCLONEDDS_URI set" if os.environ.get("CYCLONEDDS_URI") else "cyclonedds defaults"
        return f"DDS topic {self.topic!r} on domain {self.domain_id} ({uri})"

    def open(self, client: MocapClient) -> None:
        from cyclonedds.core import DDSException, Listener, Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self._client = client
        qos = Qos(
            Policy.Reliability.BestEffort,
            Policy.Durability.Volatile,
            Policy.History.KeepLast(READER_DEPTH),
        )
        try:
            dp = DomainParticipant(self.domain_id)
            topic = Topic(dp, self.topic, TYPES[self.fmt])
            self._reader = DataReader(
                dp, topic, qos=qos, listener=Listener(on_data_available=self._on_data)
            )
        except DDSException as exc:
            raise MocapError(f"mocap: cannot join {self.describe()}: {exc}") from None
        self._participant = dp

    def close(self) -> None:
        reader, dp = self._reader, self._participant
        self._reader = self._participant = None
        if reader is not None:
            reader.set_listener(None)
        del reader, dp  # cyclonedds deletes the entities when they are collected

    def _on_data(self, reader) -> None:
        """cyclonedds' listener thread: take every waiting sample as raw CDR and feed it."""
        from cyclonedds._clayer import ddspy_take
        from cyclonedds.core import InstanceState, SampleState, ViewState

        t = time.monotonic()
        client, reader = self._client, self._reader  # the argument may be None at shutdown
        if client is None or reader is None:
            return
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        while True:
            taken = ddspy_take(reader._ref, mask, 64)
            if isinstance(taken, int):  # a DDS return code: the reader is gone
                return
            for data, info in taken:
                if info.valid_data:
                    client.feed(self.topic, data, None, t)
            if len(taken) < 64:
                return
