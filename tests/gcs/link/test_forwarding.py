"""Mocap forwarding as the vehicle receives it: a transparent UDP relay in front of a real
`mockpx4` counts the VISION_POSITION_ESTIMATE messages the GCS sends (mocap at 120 Hz): they
arrive at `mocap.forward_rate`, not at the mocap rate. About 15 s. The Euler angles they carry
give back the quaternion PX4 rebuilds from them (milliseconds)."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from fly_helpers import relayed_mock
from scipy.spatial.transform import Rotation

from gcs.engine.campaign import Campaign
from gcs.link.forwarding import euler_321
from mission.plan import build_plan


@pytest.mark.integration
@pytest.mark.timeout(90)
async def test_mocap_reaches_the_vehicle_at_the_forward_rate(tmp_path):
    rate = 50.0  # mocap.forward_rate, the default
    async with relayed_mock(tmp_path, **{"mocap.forward_rate": rate}) as (relay, cfg):
        c = Campaign(build_plan(cfg), n_trials=1)
        try:
            await c.connect()
            await asyncio.sleep(2.0)  # mocap flowing, forwarding settled
            t0 = time.monotonic()
            await asyncio.sleep(5.0)
            t1 = time.monotonic()
            mocap_rate = c.mocap.rate_hz
        finally:
            await c.shutdown()
    at_vehicle = relay.rate("VISION_POSITION_ESTIMATE", t0, t1)
    assert relay.rate("ODOMETRY", t0, t1) == 0.0  # MAVSDK's ODOMETRY frames: FRD or dropped
    assert mocap_rate > 100.0, mocap_rate  # the mock publishes 120 Hz
    assert abs(at_vehicle - rate) <= 2.0, f"{at_vehicle:.1f} Hz at the vehicle"


def test_the_euler_angles_sent_rebuild_the_pose_quaternion():
    """PX4 rebuilds q = Eulerf(roll, pitch, yaw) (3-2-1): the angles sent must give back the
    mocap quaternion (NED <- FRD), including near the pitch singularity's edge."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        r = Rotation.from_euler("ZYX", [rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5),
                                        rng.uniform(-3.1, 3.1)])  # fmt: skip
        x, y, z, w = r.as_quat()
        roll, pitch, yaw = euler_321(np.array([w, x, y, z]))
        back = Rotation.from_euler("ZYX", [yaw, pitch, roll])
        assert (back.inv() * r).magnitude() < 1e-9
    assert euler_321(np.array([1.0, 0.0, 0.0, 0.0])) == (0.0, 0.0, 0.0)
