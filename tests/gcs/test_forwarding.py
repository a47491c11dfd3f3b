"""Mocap forwarding as the vehicle receives it: a transparent UDP relay in front of a real
`mockpx4` counts the ODOMETRY messages the GCS sends (mocap at 120 Hz): they arrive at
`mocap.forward_rate`, not at the mocap rate. About 15 s."""

from __future__ import annotations

import asyncio
import time

import pytest
from fly_helpers import SHORT, MavlinkRelay

from gcs.campaign import Campaign
from gcs.simproc import SimProcess, free_udp_port
from mission.config import config_to_dict, load_config

pytestmark = pytest.mark.integration


@pytest.mark.timeout(90)
async def test_mocap_reaches_the_vehicle_at_the_forward_rate(tmp_path):
    rate = 50.0  # mocap.forward_rate, the default
    cfg0 = load_config(None, dict(SHORT))
    async with SimProcess(config_to_dict(cfg0)["sim"], log_path=tmp_path / "mock.log") as ep:
        gcs_port = free_udp_port()
        relay = MavlinkRelay(int(ep.mavlink_url.rsplit(":", 1)[1]), gcs_port)
        await relay.start()
        cfg = load_config(None, {
            **SHORT, "vehicle.url": f"udpin://127.0.0.1:{gcs_port}",
            "mocap.endpoints": [ep.zenoh_endpoint], "mocap.key": ep.mocap_key,
            "mocap.forward_rate": rate,
        })  # fmt: skip
        c = Campaign(cfg, n_trials=1)
        try:
            await c.connect()
            await asyncio.sleep(2.0)  # mocap flowing, forwarding settled
            t0 = time.monotonic()
            await asyncio.sleep(5.0)
            t1 = time.monotonic()
            mocap_rate = c.mocap.rate_hz
        finally:
            await c.shutdown()
            relay.close()
    at_vehicle = relay.rate("ODOMETRY", t0, t1)
    assert mocap_rate > 100.0, mocap_rate  # the mock publishes 120 Hz
    assert abs(at_vehicle - rate) <= 2.0, f"{at_vehicle:.1f} Hz at the vehicle"
