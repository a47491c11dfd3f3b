"""External vision: mocap poses forwarded to the autopilot as VISION_POSITION_ESTIMATE, which
PX4 takes as a pose in a NED frame (`src/modules/mavlink/mavlink_receiver.cpp`,
handle_message_vision_position_estimate: POSE_FRAME_NED, on vehicle_visual_odometry, fused by
EKF2). :class:`ForwardingMixin` is a part of `gcs.link.vehicle.Vehicle`.

Why not ODOMETRY: MAVSDK's Mocap plugin sends ODOMETRY only as MOCAP_NED (frame 14, which PX4
drops) or LOCAL_FRD, and EKF2 treats an FRD pose's yaw as relative: it never sets its heading
alignment from it, and PX4 main (2026) then fails its pre-flight heading check for ever
("heading estimate not stable"). A NED pose aligns the heading on every line. Indoors without a
magnetometer the lab's mocap frame turned to NED (`mocap.frame`) is the vehicle's north.

`forward_pose` queues poses; one task sends the newest at `forward_rate_hz` (each pose at most
once), so a 120-240 Hz mocap stream does not fill a telemetry radio. `timestamp` "arrival"
sends ODOMETRY time_usec 0 (PX4 stamps the sample on arrival, EKF2_EV_DELAY covers the
latency); "capture" sends the capture time as Unix time in microseconds and enables MAVSDK
timesync, with which PX4 converts it to its own clock (`src/modules/mavlink/
mavlink_receiver.cpp`, handle_message_odometry / sync_stamp).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

import numpy as np
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    PositionBody,
    VisionPositionEstimate,
)

from gcs.link.status import VehicleError

log = logging.getLogger("gcs.link.vehicle")  # one logger for the whole adapter


class ForwardingMixin:
    """Pose forwarding through the `_mocap` plugin; counts `forwarded` and `forward_errors`,
    keeps `forward_times` (monotonic send times [s] of the last poses, at most 500)."""

    forward_rate_hz: float
    timestamp: str
    forwarded: int
    forward_errors: int
    forward_times: list[float]
    _mocap: MocapAsync | None
    _forward_latest: tuple[float, np.ndarray, np.ndarray] | None

    def forward_pose(self, t: float, pos_ned: np.ndarray, q_ned_frd: np.ndarray) -> None:
        """Queue one mocap pose for the vehicle (VISION_POSITION_ESTIMATE, NED).

        Called from the event loop for every mocap sample; the forwarding task sends the newest
        queued pose every 1 / forward_rate_hz s (older ones are superseded, each is sent at
        most once). `t` monotonic capture time [s], `pos_ned` (3,) m, `q_ned_frd` (4,) w x y z.
        """
        self._forward_latest = (t, pos_ned, q_ned_frd)

    def forward_rate(self, window_s: float = 2.0) -> float:
        """Poses sent per second over the last `window_s` [Hz]."""
        now = time.monotonic()
        return sum(1 for t in self.forward_times if now - t <= window_s) / window_s

    async def _forward_loop(self) -> None:
        """Send the newest pose on absolute deadlines at forward_rate_hz."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.forward_rate_hz
        nxt = loop.time()
        while True:
            nxt += period
            delay = nxt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -period:  # fell behind (a stall): resynchronise, no burst
                nxt = loop.time()
            item, self._forward_latest = self._forward_latest, None
            if item is not None and self._mocap is not None:
                self._send_odometry(*item)

    def _send_odometry(self, t: float, p: np.ndarray, q: np.ndarray) -> None:
        """Send one pose: `t` monotonic capture time [s], `p` (3,) NED m, `q` (4,) w x y z."""
        nan = float("nan")
        time_usec = 0
        if self.timestamp == "capture":
            time_usec = int((t + time.time() - time.monotonic()) * 1e6)
        roll, pitch, yaw = euler_321(q)
        vpe = VisionPositionEstimate(
            time_usec=time_usec,
            position_body=PositionBody(float(p[0]), float(p[1]), float(p[2])),
            angle_body=AngleBody(roll, pitch, yaw),
            pose_covariance=Covariance([nan]),
            reset_counter=0,
        )
        try:
            plugin = getattr(self._mocap, "_plugin", None)
            if plugin is None:
                raise VehicleError("mocap: no synchronous plugin")
            plugin.set_vision_position_estimate(vpe)  # the C call directly: no executor hop
            self.forwarded += 1
            self.forward_times.append(time.monotonic())
            if len(self.forward_times) > 500:
                del self.forward_times[:-250]
        except Exception as exc:  # MavsdkError or anything else: forwarding must not die
            self.forward_errors += 1
            if self.forward_errors in (1, 10, 100, 1000):
                log.warning(
                    "forwarding mocap to the vehicle failed (%d): %s", self.forward_errors, exc
                )


def euler_321(q: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad], Z-Y-X (3-2-1) Euler angles of `q` (4,) w x y z NED <- FRD, as
    PX4's `matrix::Eulerf` reads them back into the same quaternion."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
