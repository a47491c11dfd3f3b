"""MAVLink framing for the SITL bridge: split datagrams into frames by their headers (no full
decode on the relay's path), drop offboard setpoints, build the interval request and decode
HIL_STATE_QUATERNION frames with pymavlink.

Frames (MAVLink serialisation, https://mavlink.io/en/guide/serialization.html): v1 starts
0xFE, ``len`` at byte 1, message id at byte 5, 8 bytes around the payload; v2 starts 0xFD,
``len`` at byte 1, ``incompat_flags`` at byte 2 (bit 0: signed, 13 more bytes), a 24-bit
little-endian message id at bytes 7..9, 12 bytes around the payload.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "HIL_STATE_QUATERNION", "SETPOINT_IDS", "TruthDecoder", "interval_request", "source_system",
    "split_frames",
    "without_setpoints",
]  # fmt: skip

HIL_STATE_QUATERNION = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115
SETPOINT_IDS = frozenset({
    mavlink2.MAVLINK_MSG_ID_MANUAL_SETPOINT,  # 81
    mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,  # 82
    mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,  # 84
    mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,  # 86
    mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,  # 139
})  # fmt: skip
"""The offboard setpoints a ``setpoint_loss`` fault drops (PX4 takes them as offboard control
signal: `src/modules/mavlink/mavlink_receiver.cpp`)."""


def split_frames(data: bytes) -> list[tuple[int | None, bytes]]:
    """The frames of one datagram as (message id, frame bytes); bytes that are not a whole
    frame come last with id None."""
    out: list[tuple[int | None, bytes]] = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif magic == 0xFE and i + 6 <= n:
            size, msgid = 8 + data[i + 1], data[i + 5]
        else:
            break
        if i + size > n:
            break
        out.append((msgid, data[i : i + size]))
        i += size
    if i < n:
        out.append((None, data[i:]))
    return out


def source_system(data: bytes) -> int | None:
    """The system id of the first frame of a datagram (None when it holds no frame)."""
    if len(data) >= 6 and data[0] == 0xFD:
        return data[5]
    if len(data) >= 4 and data[0] == 0xFE:
        return data[3]
    return None


def without_setpoints(data: bytes) -> bytes:
    """``data`` without its offboard setpoint frames (SETPOINT_IDS); b"" when nothing is left."""
    frames = split_frames(data)
    if not any(msgid in SETPOINT_IDS for msgid, _ in frames):
        return data
    return b"".join(frame for msgid, frame in frames if msgid not in SETPOINT_IDS)


def interval_request(rate_hz: float, sysid: int = 1, compid: int = 1) -> bytes:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL (511) for HIL_STATE_QUATERNION at ``rate_hz``
    [Hz] to PX4 ``sysid``/``compid`` (SITL instance i is system i + 1: MAV_SYS_ID in
    `ROMFS/px4fmu_common/init.d-posix/rcS`), sent by the bridge as 255/200 (it is not a GCS:
    it sends no HEARTBEAT, PX4's GCS-link loss detection stays the real GCS's)."""
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=200)
    msg = mav.command_long_encode(
        sysid, compid, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        float(HIL_STATE_QUATERNION), 1e6 / rate_hz, 0, 0, 0, 0, 0,
    )  # fmt: skip
    return msg.pack(mav)


class TruthDecoder:
    """Decodes the HIL_STATE_QUATERNION frames of datagrams from PX4's GCS link (CRC checked
    by pymavlink); the other frames are skipped unparsed."""

    def __init__(self) -> None:
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True

    def decode(self, data: bytes) -> list:
        """The HIL_STATE_QUATERNION messages (pymavlink objects) of one datagram."""
        out = []
        for msgid, frame in split_frames(data):
            if msgid != HIL_STATE_QUATERNION:
                continue
            try:
                msgs = self._mav.parse_buffer(frame) or []
            except mavlink2.MAVError:
                continue
            out += [m for m in msgs if m.get_msgId() == HIL_STATE_QUATERNION]
        return out
