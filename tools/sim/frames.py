"""Quaternions (w, x, y, z, Hamilton) and the NED/FRD <-> ENU/FLU conversions.

A quaternion `q` "NED->FRD" rotates body (FRD) vectors into the world (NED) frame:
`v_ned = R(q) @ v_frd`, the PX4 convention for vehicle attitude.
"""

from __future__ import annotations

import math

import numpy as np

#: NED <-> ENU world axes swap (an involution: the same matrix both ways).
T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: FRD <-> FLU body axes (rotation by pi about x).
T_FRD_FLU = np.diag([1.0, -1.0, -1.0])
_Q_WORLD = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])  # quaternion of T_NED_ENU
_Q_BODY = np.array([0.0, 1.0, 0.0, 0.0])  # quaternion of T_FRD_FLU


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, both (4,) w x y z."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (4,) w x y z."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def dcm_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) w x y z, w >= 0, of a rotation matrix (3, 3)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array(
            [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
        )
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array(
            [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
        )
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array(
            [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
        )
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Level attitude with heading `yaw` (rad, NED: 0 = north, positive clockwise from above)."""
    return np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])


def yaw_of(q: np.ndarray) -> float:
    """Heading (rad) of a NED->FRD quaternion (ZYX Euler yaw)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector (3,) rad."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]]) / math.sqrt(
            1.0 + 0.25 * angle * angle
        )
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), s * v[0], s * v[1], s * v[2]])


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """World vector(s) (..., 3) NED -> ENU (the same swap converts ENU -> NED)."""
    v = np.asarray(v, dtype=float)
    return v[..., [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


enu_to_ned = ned_to_enu


def q_ned_frd_to_enu_flu(q: np.ndarray) -> np.ndarray:
    """Attitude NED->FRD (4,) w x y z -> ENU->FLU (4,) w x y z (e.g. for a ROS pose)."""
    return quat_mul(quat_mul(_Q_WORLD, np.asarray(q, dtype=float)), _Q_BODY)


def q_enu_flu_to_ned_frd(q: np.ndarray) -> np.ndarray:
    """Attitude ENU->FLU (4,) w x y z -> NED->FRD (4,) w x y z."""
    return quat_mul(quat_mul(_Q_WORLD, np.asarray(q, dtype=float)), _Q_BODY)
