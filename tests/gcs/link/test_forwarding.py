"""Mocap forwarding as the vehicle receives it: a transparent UDP relay in front of a real
`mockpx4` counts the ODOMETRY messages the GCS sends (mocap at 120 Hz): they arrive at
`mocap.forward_rate`, not at the mocap rate. About 15 s."""

from __future__ import annotations

import asyncio
import time

import pytest
from fly_helpers import relayed_mock

from gcs.engine.campaign import Campaign
from mission.plan import build_plan

pytestmark = pytest.mark.integration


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
    at_vehicle = relay.rate("ODOMETRY", t0, t1)
    assert mocap_rate > 100.0, mocap_rate  # the mock publishes 120 Hz
    assert abs(at_vehicle - rate) <= 2.0, f"{at_vehicle:.1f} Hz at the vehicle"
