"""The GCS's flight against mockpx4 with the real MAVSDK 4 and a real Zenoh subscriber.

Slow (about 40 s): takeoff, the climb finished in offboard, a figure-eight segment, hold,
land.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.offboard import PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from .harness import Vehicle, start_mock, stop_mock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SCALE, OMEGA = 0.6, 1.0  # figure-eight: n = s sin(wt), e = s sin(wt) cos(wt)


def figure_eight(t: float, hover: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity (NED) of the figure-eight through ``hover`` at time t [s]."""
    s, w = SCALE, OMEGA
    pos = hover + np.array([s * math.sin(w * t), s * math.sin(w * t) * math.cos(w * t), 0.0])
    vel = np.array([s * w * math.cos(w * t), s * w * math.cos(2 * w * t), 0.0])
    return pos, vel


async def test_takeoff_offboard_figure_eight_land(tmp_path):
    mp = start_mock(tmp_path)
    try:
        veh = Vehicle(mp)
        async with veh.connect() as v:
            health = await v.ready_to_arm(timeout=20)
            assert health.is_local_position_ok and health.is_armable
            assert v.mocap.frames == {"world"}

            await v.action.set_takeoff_altitude(1.5)
            assert await v.action.get_takeoff_altitude() == pytest.approx(1.5)

            await v.action.arm()
            await v.wait_armed(True)
            await v.action.takeoff()
            await v.wait_mode(FlightMode.HOLD, timeout=15)
            # PX4 ends the take-off once within NAV_MC_ALT_RAD (0.8 m) of it and holds where it
            # ended (navigator/mission_block.cpp is_mission_item_reached, loiter.cpp)
            p = await v.position()
            assert -0.95 < p[2] < -0.6, p
            await v.wait_for(
                v.telemetry.subscribe_landed_state,
                lambda s: s == LandedState.IN_AIR,
                2,
                "landed state IN_AIR",
            )

            hover = np.array([0.0, 0.0, -1.5])
            await v.offboard.set_position_velocity_ned(
                PositionNedYaw(*hover, 0.0), VelocityNedYaw(0.0, 0.0, 0.0, 0.0)
            )
            await asyncio.sleep(1.2)
            await v.offboard.start()
            await v.wait_mode(FlightMode.OFFBOARD, timeout=3)
            # The rest of the climb in offboard, as the GCS finishes it.
            await v.wait_for(
                v.telemetry.subscribe_position_velocity_ned,
                lambda pv: abs(pv.position.down_m - hover[2]) < 0.03,
                8,
                "the hover altitude",
            )
            await asyncio.sleep(1.0)

            lpn: list[tuple[float, np.ndarray]] = []

            async def record():
                async for pv in v.telemetry.subscribe_position_velocity_ned():
                    q = pv.position
                    lpn.append((time.monotonic(), np.array([q.north_m, q.east_m, q.down_m])))

            rec = asyncio.create_task(record())
            t0 = time.monotonic()
            track = []
            while (t := time.monotonic() - t0) < 2 * math.pi / OMEGA:
                pos, vel = figure_eight(t, hover)
                await v.offboard.set_position_velocity_ned(
                    PositionNedYaw(*pos, 0.0), VelocityNedYaw(*vel, 0.0)
                )
                latest = v.mocap.latest()
                if latest is not None and t > 1.0:
                    track.append(np.linalg.norm(latest[1] - pos))
                await asyncio.sleep(0.02)
            rec.cancel()

            # LOCAL_POSITION_NED agrees with the mocap pose (ENU -> NED) received at that time.
            tm, pm = v.mocap.arrays()
            assert len(tm) > 100 and len(lpn) > 100
            # Two measures: against the mocap pose interpolated at the arrival time (includes
            # both receivers' scheduling delays), and against the nearest mocap pose within
            # +-0.15 s of it (the same path, robust to those delays).
            at_time, on_path = [], []
            for t_rx, p_lpn in lpn:
                i = int(np.searchsorted(tm, t_rx))
                if 0 < i < len(tm):
                    w = (t_rx - tm[i - 1]) / max(tm[i] - tm[i - 1], 1e-6)
                    at_time.append(np.linalg.norm(p_lpn - (pm[i - 1] + w * (pm[i] - pm[i - 1]))))
                    near = (tm > t_rx - 0.15) & (tm < t_rx + 0.15)
                    on_path.append(np.min(np.linalg.norm(pm[near] - p_lpn, axis=1)))
            at_time, on_path = np.array(at_time), np.array(on_path)
            print(
                f"LPN - mocap at arrival time: median {np.median(at_time) * 100:.2f} cm, p95 "
                f"{np.percentile(at_time, 95) * 100:.2f} cm; nearest on the path: median "
                f"{np.median(on_path) * 100:.2f} cm, p95 {np.percentile(on_path, 95) * 100:.2f} cm"
            )
            assert len(on_path) > 100
            assert np.median(on_path) < 0.01 and np.percentile(on_path, 95) < 0.03
            assert np.median(at_time) < 0.04
            # It flew the shape: it moved through the figure-eight, lagging behind the stream.
            assert pm[:, 0].max() - pm[:, 0].min() > 0.5 * SCALE
            print(f"tracking error of the raw setpoint stream: mean {np.mean(track) * 100:.1f} cm")
            assert 0.005 < np.mean(track) < SCALE, np.mean(track)

            await v.offboard.stop()
            await v.wait_mode(FlightMode.HOLD, timeout=3)
            await v.action.land()
            await v.wait_for(
                v.telemetry.subscribe_landed_state,
                lambda s: s == LandedState.ON_GROUND,
                15,
                "landed",
            )
            await v.wait_armed(False, timeout=10)
    finally:
        code = stop_mock(mp)
    assert code == 0, mp.log_text()
    log = mp.log_text()
    assert "Traceback" not in log, log
