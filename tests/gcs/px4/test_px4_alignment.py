"""PX4's estimate against mocap, on a real `mockpx4` process: the EKF origin the GCS sets so
Hold works, a mocap frame rotated from north (fine with EKF2 yaw fusion: PX4's frame is the
vision frame), a rigid body whose forward axis is misdefined (refused before arming, naming
the attitude gap), and no yaw step when offboard starts. Slow (about a minute)."""

from __future__ import annotations

import asyncio
import math

import pytest
from fly_helpers import flying

from gcs.engine.campaign import PreflightError
from gcs.px4.gaps import yaw_deg

pytestmark = pytest.mark.integration


@pytest.mark.timeout(180)
async def test_rotated_mocap_frame_flies_origin_set_hold_accepted_no_yaw_step(tmp_path):
    async with flying(tmp_path, 1, **{"sim.mocap_yaw": 30.0, "sim.yaw0": 50.0,
                                      "gate.dwell": 0.5}) as c:  # fmt: skip
        assert await c.vehicle.origin() is None, "the lab vehicle boots without an origin"
        await c.takeoff()
        origin = await c.vehicle.origin()
        heading = c.flight.pump.heading_deg
        att_yaw = yaw_deg(c.vehicle.status.attitude)
        yaws = []

        async def watch() -> None:
            while True:
                yaws.append(yaw_deg(c.vehicle.status.attitude))
                await asyncio.sleep(0.05)

        watcher = asyncio.create_task(watch())
        result = await c.run_trial()
        watcher.cancel()
        await c.hold()
        mode = (await asyncio.sleep(0.5)) or c.vehicle.status.flight_mode
    assert origin is not None and origin[0] == pytest.approx(c.cfg.vehicle.origin[0], abs=1e-5)
    assert mode == "HOLD", "Hold should be accepted once the GCS has set the EKF origin"
    assert result.status == "ok", result.status
    # the heading held is the one at entry (no yaw step), and it was held during the trial
    assert abs((heading - att_yaw + 180) % 360 - 180) < 5.0, (heading, att_yaw)
    worst = max(abs((y - heading + 180) % 360 - 180) for y in yaws if math.isfinite(y))
    assert worst < 10.0, f"heading wandered {worst:.1f} deg from {heading:.1f}"


@pytest.mark.timeout(120)
async def test_misdefined_rigid_body_is_refused_before_arming(tmp_path):
    """A rigid body whose forward axis is off by 90 deg, on a vehicle whose heading comes from
    its magnetometer (vision position fusion only): PX4's attitude and mocap's differ by 90 deg
    and arming is refused naming the attitude gap. (With vision yaw fusion PX4 adopts the
    body's heading itself, and at rest the two agree: see the README's first-flight list.)"""
    mag_heading = {"EKF2_EV_CTRL": 3, "EKF2_MAG_TYPE": 0}
    overrides = {"sim.body_yaw": 90.0, "sim.params": mag_heading, "safety.px4_checks": False}
    async with flying(tmp_path, 1, **overrides) as c:
        with pytest.raises(PreflightError) as err:
            await c.takeoff()
        armed = c.vehicle.status.armed
        phase = c.phase
    msg = str(err.value)
    assert "attitude gap mocap - PX4" in msg and "90 deg" in msg, msg
    assert "<= 10 deg" in msg, msg
    assert not armed and phase != "takeoff"


@pytest.mark.timeout(90)
async def test_a_refused_command_shows_px4s_reason(tmp_path):
    """Arming a vehicle out of the box (no origin, no vision fusion): PX4 refuses and the error
    carries the reason PX4 sent with the refusal (STATUSTEXT)."""
    from gcs.link.vehicle import VehicleError

    async with flying(tmp_path, 1, **{"sim.profile": "fresh"}) as c:
        await asyncio.sleep(1.0)
        with pytest.raises(VehicleError) as err:
            await c.vehicle.arm()
        armed = c.vehicle.status.armed
    msg = str(err.value)
    assert msg.startswith("arm refused") and "(autopilot: " in msg, msg
    assert "Preflight Fail" in msg, msg
    assert not armed
