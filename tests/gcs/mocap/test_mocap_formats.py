"""Mocap payload decoding and the ENU -> NED frame change (no network; fast)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from gcs.mocap import formats as mf

TS = get_typestore(Stores.ROS2_JAZZY)


def posestamped_cdr(pos, q_wxyz, stamp=(12, 345_000_000), frame_id="world") -> bytes:
    T = TS.types
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]),
            frame_id=frame_id,
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=pos[0], y=pos[1], z=pos[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](
                w=q_wxyz[0], x=q_wxyz[1], y=q_wxyz[2], z=q_wxyz[3]
            ),
        ),
    )
    return bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def odometry_cdr(pos, q_wxyz, stamp=(3, 0)) -> bytes:
    T = TS.types
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=pos[0], y=pos[1], z=pos[2]),
        orientation=T["geometry_msgs/msg/Quaternion"](
            w=q_wxyz[0], x=q_wxyz[1], y=q_wxyz[2], z=q_wxyz[3]
        ),
    )
    vec = T["geometry_msgs/msg/Vector3"]
    msg = T["nav_msgs/msg/Odometry"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]),
            frame_id="odom",
        ),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)
            ),
            covariance=np.zeros(36),
        ),
    )
    return bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def yaw_pitch_roll_deg(q_wxyz) -> np.ndarray:
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w]).as_euler("ZYX", degrees=True)


def test_identity_enu_pose_is_ned_yaw_plus_90() -> None:
    pos, q = mf.enu_to_ned((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    assert pos == (2.0, 1.0, -3.0)
    np.testing.assert_allclose(q, (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)), atol=1e-12)
    np.testing.assert_allclose(yaw_pitch_roll_deg(q), (90.0, 0.0, 0.0), atol=1e-9)


def test_enu_yaw_maps_to_ned_heading() -> None:
    # ENU yaw psi (counter-clockwise from east) is NED heading 90 - psi (clockwise from north).
    for psi in (-170.0, -30.0, 0.0, 45.0, 90.0, 135.0):
        r = Rotation.from_euler("z", psi, degrees=True).as_quat()  # x y z w
        _, q = mf.enu_to_ned((0, 0, 0), (r[3], r[0], r[1], r[2]))
        yaw = yaw_pitch_roll_deg(q)[0]
        assert math.remainder(yaw - (90.0 - psi), 360.0) == pytest.approx(0.0, abs=1e-9)


def test_enu_to_ned_matches_rotation_matrices() -> None:
    # R_ned_frd = T_ned_enu @ R_enu_flu @ T_flu_frd for arbitrary attitudes.
    t_ned_enu = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], float)
    t_flu_frd = np.diag([1.0, -1.0, -1.0])
    for r in Rotation.random(50, random_state=7):
        x, y, z, w = r.as_quat()
        _, q = mf.enu_to_ned((0, 0, 0), (w, x, y, z))
        assert q[0] >= 0.0
        got = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        np.testing.assert_allclose(got, t_ned_enu @ r.as_matrix() @ t_flu_frd, atol=1e-12)


def test_nose_up_pitch_stays_nose_up() -> None:
    # FLU pitch nose-up is a negative rotation about +y (left); in FRD it is positive pitch.
    r = Rotation.from_euler("y", -20.0, degrees=True).as_quat()
    _, q = mf.enu_to_ned((0, 0, 0), (r[3], r[0], r[1], r[2]))
    np.testing.assert_allclose(yaw_pitch_roll_deg(q), (90.0, 20.0, 0.0), atol=1e-9)


def test_posestamped_decode() -> None:
    raw = mf.decode("ros2-posestamped", "mocap/cf1/pose", posestamped_cdr((1, 2, 3), (1, 0, 0, 0)))
    assert raw.pos == (1.0, 2.0, 3.0)
    assert raw.q == (1.0, 0.0, 0.0, 0.0)
    assert raw.t_source == pytest.approx(12.345)
    assert raw.seq is None
    zero = posestamped_cdr((0, 0, 0), (1, 0, 0, 0), stamp=(0, 0))
    assert mf.decode("ros2-posestamped", "k", zero).t_source is None


def test_quaternion_is_normalised() -> None:
    raw = mf.decode("ros2-posestamped", "k", posestamped_cdr((0, 0, 0), (1.1, 0, 0, 0)))
    assert raw.q == pytest.approx((1.0, 0.0, 0.0, 0.0))


def test_odometry_decode() -> None:
    s = math.sqrt(0.5)
    raw = mf.decode("ros2-odometry", "odom", odometry_cdr((4, 5, 6), (s, 0, 0, s)))
    assert raw.pos == (4.0, 5.0, 6.0)
    assert raw.q == pytest.approx((s, 0, 0, s))
    assert raw.t_source == pytest.approx(3.0)


def test_rmw_zenoh_key_and_attachment() -> None:
    key = "0/vrpn_mocap/cf1/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_abcdef"
    gid = bytes(range(16))
    att = struct.pack("<qqB", 41, 1_700_000_000_000_000_000, 16) + gid
    assert len(att) == 33
    raw = mf.decode("rmw-zenoh", key, posestamped_cdr((1, 0, 0), (1, 0, 0, 0)), att)
    assert (raw.seq, raw.gid, raw.pos) == (41, gid, (1.0, 0.0, 0.0))
    # an older / different attachment layout is ignored, the pose still decodes
    raw = mf.decode("rmw-zenoh", key, posestamped_cdr((1, 0, 0), (1, 0, 0, 0)), b"\x01\x02")
    assert raw.seq is None and raw.pos == (1.0, 0.0, 0.0)
    odom_key = "0/odom/nav_msgs::msg::dds_::Odometry_/TypeHashNotSupported"
    assert mf.decode("rmw-zenoh", odom_key, odometry_cdr((1, 2, 3), (1, 0, 0, 0))).pos == (1, 2, 3)
    with pytest.raises(mf.DecodeError, match="not supported"):
        mf.decode("rmw-zenoh", "0/t/std_msgs::msg::dds_::String_/h", b"\x00\x01\x00\x00abcd")


def test_subscription_key() -> None:
    assert mf.subscription_key("0/vrpn_mocap/cf1/pose", "rmw-zenoh") == "0/vrpn_mocap/cf1/pose/*/*"
    full = "0/p/geometry_msgs::msg::dds_::PoseStamped_/*"
    assert mf.subscription_key(full, "rmw-zenoh") == full
    assert mf.subscription_key("/mocap/*/pose", "ros2-posestamped") == "mocap/*/pose"
    with pytest.raises(ValueError, match="key"):
        mf.subscription_key("  ", "compact")
    with pytest.raises(ValueError, match="fmt"):
        mf.subscription_key("a", "json")


def test_compact_round_trip_and_layout() -> None:
    data = mf.encode_compact(1_500_000_000, (1.0, -2.0, 0.5), (1.0, 0.0, 0.0, 0.0))
    assert len(data) == 64
    assert data[:8] == (1_500_000_000).to_bytes(8, "little")
    assert struct.unpack_from("<d", data, 8)[0] == 1.0
    raw = mf.decode("compact", "k", data)
    assert raw.pos == (1.0, -2.0, 0.5)
    assert raw.t_source == pytest.approx(1.5)


@pytest.mark.parametrize(
    ("fmt", "payload", "match"),
    [
        ("ros2-posestamped", b"", "not a CDR"),
        ("ros2-posestamped", b"\xff\xff\x00\x00" + bytes(80), "not a CDR"),
        ("ros2-posestamped", posestamped_cdr((1, 2, 3), (1, 0, 0, 0))[:40], "bad CDR"),
        ("ros2-posestamped", posestamped_cdr((math.nan, 0, 0), (1, 0, 0, 0)), "non-finite"),
        ("ros2-posestamped", posestamped_cdr((0, 0, 0), (0, 0, 0, 0)), "norm"),
        ("ros2-odometry", posestamped_cdr((0, 0, 0), (1, 0, 0, 0)), "bad CDR"),
        ("compact", bytes(63), "64 bytes"),
        ("compact", mf.encode_compact(0, (0, 0, math.inf), (1, 0, 0, 0)), "non-finite"),
        ("rmw-zenoh", posestamped_cdr((0, 0, 0), (1, 0, 0, 0)), "rmw_zenoh key"),
    ],
)
def test_malformed_payloads_raise_decode_error(fmt, payload, match) -> None:
    with pytest.raises(mf.DecodeError, match=match):
        mf.decode(fmt, "mocap/pose", payload)


def test_bad_format_and_frame_names() -> None:
    with pytest.raises(ValueError, match="fmt"):
        mf.check_format("ros1")
    with pytest.raises(ValueError, match="frame"):
        mf.check_frame("nwu")
