"""Mocap wire formats on Zenoh: decoders and the ENU -> NED frame change.

Formats (the ``[mocap] format`` key):

- ``"ros2-posestamped"``: a ROS 2 ``geometry_msgs/msg/PoseStamped`` as carried by
  zenoh-bridge-ros2dds: the raw CDR sample (4-byte encapsulation header ``00 01 00 00``, then
  the message), no attachment. The key is the topic without its leading ``/``.
- ``"ros2-odometry"``: the same for ``nav_msgs/msg/Odometry`` (``pose.pose`` is used).
- ``"rmw-zenoh"``: the rmw_zenoh form (ROS 2 Jazzy and later). Key
  ``<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<type hash>``, payload CDR as above, the type
  (PoseStamped or Odometry) read from the key. The attachment is 33 bytes: ``<q`` sequence
  number, ``<q`` source timestamp [ns], one length byte (16) and a 16-byte publisher GID.
  Other attachment layouts (rmw_zenoh releases before Jazzy 0.2.4) are ignored, not fatal.
- ``"compact"``: 64 bytes, little endian, ``struct`` format ``<q7d``: ``t_ns`` (int64, the
  source's stamp in nanoseconds, any epoch), ``x, y, z`` (float64, metres), ``qw, qx, qy, qz``
  (float64, unit quaternion, world <- body). The frame (ENU/FLU or NED/FRD) is the one
  configured with ``[mocap] frame``, exactly as for the ROS formats.

Frames: ROS uses world ENU and body FLU (REP-105), PX4 world NED and body FRD. With
``frame = "enu"`` positions map as ``p_ned = (y_enu, x_enu, -z_enu)`` and orientations as
``q_ned_frd = (0, s, s, 0) * q_enu_flu * (0, 1, 0, 0)`` with ``s = sqrt(1/2)`` (Hamilton
products, w x y z), so an identity ENU pose (nose east) is NED yaw +90 degrees.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cache

FORMATS = ("ros2-posestamped", "ros2-odometry", "rmw-zenoh", "compact")
FRAMES = ("enu", "ned")

POSESTAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"

COMPACT = struct.Struct("<q7d")
"""The ``compact`` layout: t_ns (int64), x, y, z, qw, qx, qy, qz (float64), little endian."""

RMW_ATTACHMENT = struct.Struct("<qqB16s")
"""rmw_zenoh (Jazzy >= 0.2.4) attachment: sequence number, source timestamp [ns], GID length
(16), GID."""

FORMAT_TYPES = {"ros2-posestamped": POSESTAMPED, "ros2-odometry": ODOMETRY}

_RMW_TYPES = {
    "geometry_msgs::msg::dds_::PoseStamped_": POSESTAMPED,
    "nav_msgs::msg::dds_::Odometry_": ODOMETRY,
}
_CDR_HEADERS = (b"\x00\x01", b"\x00\x00")  # CDR_LE, CDR_BE (rosbags handles both)
_S = math.sqrt(0.5)


class DecodeError(ValueError):
    """A payload that is not a valid pose in the configured format."""


@dataclass(frozen=True, slots=True)
class RawPose:
    """A decoded pose in the source frame.

    ``pos`` (x, y, z) [m], ``q`` (w, x, y, z) unit quaternion world <- body, ``t_source`` the
    source's stamp [s] (None when it carried none), ``seq``/``gid`` from an rmw_zenoh
    attachment (None otherwise).
    """

    pos: tuple[float, float, float]
    q: tuple[float, float, float, float]
    t_source: float | None
    seq: int | None = None
    gid: bytes | None = None


@cache
def typestore():
    """The rosbags ROS 2 Jazzy type store (built once)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def warm_up(fmt: str) -> None:
    """Build the type store and rosbags' generated deserialisers for ``fmt`` now (about
    0.3 s the first time) instead of on the first received sample."""
    if fmt == "compact":
        return
    ts = typestore()
    for msgtype in (POSESTAMPED, ODOMETRY) if fmt == "rmw-zenoh" else (FORMAT_TYPES[fmt],):
        ts.get_msgdef(msgtype)


def check_format(fmt: str) -> str:
    """Return ``fmt`` or raise ValueError naming ``fmt`` and the allowed values."""
    if fmt not in FORMATS:
        raise ValueError(f"fmt: unknown mocap format {fmt!r}; allowed: {', '.join(FORMATS)}")
    return fmt


def check_frame(frame: str) -> str:
    """Return ``frame`` or raise ValueError naming ``frame`` and the allowed values."""
    if frame not in FRAMES:
        raise ValueError(f"frame: unknown mocap frame {frame!r}; allowed: {', '.join(FRAMES)}")
    return frame


def subscription_key(key: str, fmt: str) -> str:
    """The key expression to subscribe to.

    For ``rmw-zenoh`` a key that does not already name the type gets ``/*/*`` appended
    (type chunk and type-hash chunk: the hash differs between ROS releases, Humble writes
    ``TypeHashNotSupported``). Other formats subscribe to ``key`` as given (wildcards allowed).
    """
    check_format(fmt)
    key = key.strip().strip("/")
    if not key:
        raise ValueError("key: empty mocap key")
    if fmt == "rmw-zenoh" and "::msg::dds_::" not in key:
        return f"{key}/*/*"
    return key


def rmw_type_from_key(key: str) -> str:
    """The ROS message type named by an rmw_zenoh key (``.../<pkg>::msg::dds_::<T>_/<hash>``)."""
    parts = key.split("/")
    if len(parts) < 4:
        raise DecodeError(f"not an rmw_zenoh key (too few chunks): {key!r}")
    dds_type = parts[-2]
    try:
        return _RMW_TYPES[dds_type]
    except KeyError:
        raise DecodeError(
            f"rmw_zenoh type {dds_type!r} is not supported; supported: {', '.join(_RMW_TYPES)}"
        ) from None


def parse_rmw_attachment(attachment: bytes | None) -> tuple[int, int, bytes] | None:
    """(sequence number, source timestamp [ns], GID) from an rmw_zenoh attachment, or None
    when it is missing or has another layout (older rmw_zenoh releases)."""
    if attachment is None or len(attachment) != RMW_ATTACHMENT.size:
        return None
    seq, ts_ns, gid_len, gid = RMW_ATTACHMENT.unpack(attachment)
    if gid_len != 16:
        return None
    return seq, ts_ns, gid


def _stamp(header) -> float | None:
    sec, nsec = int(header.stamp.sec), int(header.stamp.nanosec)
    if sec == 0 and nsec == 0:
        return None
    return sec + nsec * 1e-9


def _checked(
    px: float, py: float, pz: float, qw: float, qx: float, qy: float, qz: float
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Reject non-finite values and non-unit quaternions (norm outside 0.5..1.5); normalise."""
    if not math.isfinite(px + py + pz + qw + qx + qy + qz):  # inf - inf is nan: also caught
        raise DecodeError("pose has non-finite values")
    n2 = qw * qw + qx * qx + qy * qy + qz * qz
    if not 0.25 < n2 < 2.25:
        raise DecodeError(f"quaternion norm {math.sqrt(n2):.3g} is not close to 1")
    k = 1.0 / math.sqrt(n2)
    return (px, py, pz), (qw * k, qx * k, qy * k, qz * k)


def decode_cdr(payload: bytes, msgtype: str) -> RawPose:
    """Decode a CDR ``PoseStamped`` or ``Odometry`` sample (with its 4-byte header)."""
    if len(payload) < 8 or payload[:2] not in _CDR_HEADERS:
        raise DecodeError(f"not a CDR sample ({len(payload)} bytes, header {payload[:4].hex()})")
    try:
        msg = typestore().deserialize_cdr(payload, msgtype)
    except Exception as exc:  # rosbags raises assorted errors on truncated/garbage input
        raise DecodeError(f"bad CDR {msgtype}: {type(exc).__name__}: {exc}") from None
    pose = msg.pose.pose if msgtype == ODOMETRY else msg.pose
    p, o = pose.position, pose.orientation
    pos, q = _checked(p.x, p.y, p.z, o.w, o.x, o.y, o.z)
    return RawPose(pos, q, _stamp(msg.header))


def decode_compact(payload: bytes) -> RawPose:
    """Decode the 64-byte ``compact`` format (see the module docstring)."""
    if len(payload) != COMPACT.size:
        raise DecodeError(f"compact pose must be {COMPACT.size} bytes, got {len(payload)}")
    t_ns, x, y, z, qw, qx, qy, qz = COMPACT.unpack(payload)
    pos, q = _checked(x, y, z, qw, qx, qy, qz)
    return RawPose(pos, q, t_ns * 1e-9)


def encode_compact(t_ns: int, pos, q) -> bytes:
    """Encode a pose in the ``compact`` format: ``pos`` (3,) [m], ``q`` (4,) w x y z."""
    return COMPACT.pack(int(t_ns), *(float(v) for v in pos), *(float(v) for v in q))


def decode(fmt: str, key: str, payload: bytes, attachment: bytes | None = None) -> RawPose:
    """Decode one Zenoh sample of format ``fmt`` received on ``key``; raises DecodeError."""
    if fmt == "compact":
        return decode_compact(payload)
    if fmt == "ros2-posestamped":
        return decode_cdr(payload, POSESTAMPED)
    if fmt == "ros2-odometry":
        return decode_cdr(payload, ODOMETRY)
    if fmt == "rmw-zenoh":
        raw = decode_cdr(payload, rmw_type_from_key(key))
        att = parse_rmw_attachment(attachment)
        if att is None:
            return raw
        seq, _ts_ns, gid = att
        return RawPose(raw.pos, raw.q, raw.t_source, seq, gid)
    raise ValueError(f"fmt: unknown mocap format {fmt!r}; allowed: {', '.join(FORMATS)}")


def qmul(a, b) -> tuple[float, float, float, float]:
    """The Hamilton product a b of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def enu_to_ned(pos, q) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """World ENU / body FLU pose -> world NED / body FRD.

    ``pos`` (x, y, z) ENU [m] -> (n, e, d); ``q`` (w, x, y, z) ENU <- FLU -> NED <- FRD, returned
    with w >= 0 (the same rotation; a canonical sign makes logs comparable).
    """
    x, y, z = pos
    w, qx, qy, qz = qmul(qmul((0.0, _S, _S, 0.0), q), (0.0, 1.0, 0.0, 0.0))
    if w < 0.0:
        w, qx, qy, qz = -w, -qx, -qy, -qz
    return (float(y), float(x), -float(z)), (w, qx, qy, qz)
