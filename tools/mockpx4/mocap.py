"""Mocap poses as a ROS 2 mocap driver publishes them through zenoh-bridge-ros2dds.

Payload: ``geometry_msgs/msg/PoseStamped`` in CDR (little endian, 4-byte header ``00 01 00 00``),
world frame ENU, body FLU, ``frame_id`` ``world``; encoded with rosbags (typestore ROS2_JAZZY).
"""

from __future__ import annotations

import math

import numpy as np
from rosbags.typesys import Stores, get_typestore

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
_TS = get_typestore(Stores.ROS2_JAZZY)
_PoseStamped = _TS.types[POSE_STAMPED]
_Header = _TS.types["std_msgs/msg/Header"]
_Time = _TS.types["builtin_interfaces/msg/Time"]
_Pose = _TS.types["geometry_msgs/msg/Pose"]
_Point = _TS.types["geometry_msgs/msg/Point"]
_Quaternion = _TS.types["geometry_msgs/msg/Quaternion"]


def encode_pose_stamped(
    t: float, p_enu: np.ndarray, q_enu_flu: np.ndarray, frame_id: str = "world"
) -> bytes:
    """CDR bytes of a PoseStamped stamped ``t`` [s], position ENU [m], attitude (w, x, y, z)."""
    sec = math.floor(t)
    nanosec = min(round((t - sec) * 1e9), 999_999_999)
    msg = _PoseStamped(
        header=_Header(stamp=_Time(sec=int(sec), nanosec=nanosec), frame_id=frame_id),
        pose=_Pose(
            position=_Point(x=float(p_enu[0]), y=float(p_enu[1]), z=float(p_enu[2])),
            orientation=_Quaternion(
                x=float(q_enu_flu[1]),
                y=float(q_enu_flu[2]),
                z=float(q_enu_flu[3]),
                w=float(q_enu_flu[0]),
            ),
        ),
    )
    return bytes(_TS.serialize_cdr(msg, POSE_STAMPED))


def decode_pose_stamped(payload: bytes) -> tuple[float, np.ndarray, np.ndarray, str]:
    """Inverse of encode_pose_stamped: (t [s], p_enu (3,), q_enu_flu (4,) w x y z, frame_id)."""
    msg = _TS.deserialize_cdr(payload, POSE_STAMPED)
    p, q = msg.pose.position, msg.pose.orientation
    t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return t, np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z]), msg.header.frame_id


def control_key(mocap_key: str) -> str:
    """The control channel key: sibling ``control`` of the mocap key (a/b/pose -> a/b/control)."""
    parent, sep, _ = mocap_key.rstrip("/").rpartition("/")
    return f"{parent}/control" if sep else "control"
