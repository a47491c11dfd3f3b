"""PX4's failsafes in mockpx4 seen through the real MAVSDK 4 over UDP (slow: 15-30 s each):
offboard loss (COM_OBL_RC_ACT and its fallbacks), data-link loss (NAV_DLL_ACT), RC loss with
COM_RCL_EXCEPT, and vision loss (dead reckoning until EKF2_NOAID_TOUT, then Descend)."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.offboard import PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode

from .harness import Vehicle, start_mock, stop_mock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

# The take-off ends within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT (navigator/
# mission_block.cpp): 1.5 m holds about 0.7 m up.
CONFIG = """
[params]
MIS_TAKEOFF_ALT = 1.5
COM_DISARM_LAND = 0.5
"""


async def take_off(v: Vehicle) -> None:
    """EKF origin, Hold (after a landing PX4 returns to the last armable mode, possibly
    Offboard), arm, take off (ending within NAV_MC_ALT_RAD of MIS_TAKEOFF_ALT) and hold."""
    await v.action.hold()
    await v.ready_to_arm(timeout=20)
    await v.action.arm()
    await v.wait_armed(True)
    await v.action.takeoff()
    await v.wait_mode(FlightMode.HOLD, timeout=15)


async def start_offboard(v: Vehicle) -> None:
    """Offboard at the current position (PX4 needs one fresh setpoint, not a long stream)."""
    p = await v.position()
    await v.offboard.set_position_ned(PositionNedYaw(float(p[0]), float(p[1]), float(p[2]), 0.0))
    await asyncio.sleep(0.2)
    await v.offboard.start()
    await v.wait_mode(FlightMode.OFFBOARD, timeout=3)


def finish(mp) -> str:
    code = stop_mock(mp)
    log = mp.log_text()
    print(log)  # shown when the test fails
    assert code == 0, log
    assert "Traceback" not in log, log
    return log


async def test_offboard_loss_lands_without_origin_and_holds_with_it(tmp_path):
    mp = start_mock(tmp_path, config=CONFIG)  # lab: COM_OBL_RC_ACT = 5 (Hold)
    try:
        async with Vehicle(mp).connect() as v:
            v.collect_status_texts()
            # Without an EKF origin Hold cannot run (nor can it end a take-off: main forces
            # it and fails safe, Commander.cpp): arm in Offboard, as the GCS does, and climb.
            await v.wait_for(
                v.telemetry.subscribe_position_velocity_ned, lambda _: True, 10, "position"
            )
            p = await v.position()
            up = PositionNedYaw(float(p[0]), float(p[1]), float(p[2]) - 1.0, 0.0)
            await v.offboard.set_position_ned(up)
            await asyncio.sleep(0.2)
            await v.offboard.start()  # disarmed: every mode change is accepted
            await v.wait_mode(FlightMode.OFFBOARD, timeout=3)
            await v.wait_for(  # armable in Offboard once PX4 hears the GCS and the setpoints
                v.telemetry.subscribe_health, lambda h: h.is_armable, 5, "armable"
            )
            await v.action.arm()
            await v.wait_for(
                v.telemetry.subscribe_position_velocity_ned,
                lambda pv: pv.position.down_m < p[2] - 0.8,
                8,
                "the climb",
            )
            # Setpoints stop arriving for longer than COM_OF_LOSS_T (1 s); MAVSDK sees the mode
            # change and stops its stream. No origin: Hold -> Return -> Land fallback.
            v.control({"fault": "setpoint_loss", "duration": 30.0})
            mode = await v.wait_for(
                v.telemetry.subscribe_flight_mode,
                lambda m: m != FlightMode.OFFBOARD,
                6,
                "leaving offboard",
            )
            assert mode == FlightMode.LAND
            await v.wait_armed(False, timeout=15)
            assert "Failsafe activated" in v.status_texts()
            v.control({"fault": "clear", "name": "setpoint_loss"})

            # With the origin, the same loss ends in Hold (COM_OBL_RC_ACT = 5).
            await take_off(v)
            await start_offboard(v)
            v.control({"fault": "setpoint_loss", "duration": 30.0})
            mode = await v.wait_for(
                v.telemetry.subscribe_flight_mode,
                lambda m: m != FlightMode.OFFBOARD,
                6,
                "leaving offboard",
            )
            assert mode == FlightMode.HOLD
            await asyncio.sleep(1.0)
            assert await v.telemetry.flight_mode() == FlightMode.HOLD  # no invented landing
            await v.action.land()
            await v.wait_armed(False, timeout=15)
    finally:
        log = finish(mp)
    assert "fault start: setpoint_loss" in log
    assert "nav state OFFBOARD -> LAND (failsafe LAND)" in log
    assert "nav state OFFBOARD -> HOLD (failsafe HOLD)" in log


async def test_data_link_loss_holds_then_lands(tmp_path):
    # lab: NAV_DLL_ACT = 3 (Land). The outage also stops the vision forwarded over the link:
    # EKF2_NOAID_TOUT at its maximum (10 s) keeps the position valid throughout. Landed from
    # 0.7 m before the link is back, it stays armed (in Land) for COM_DISARM_LAND.
    config = CONFIG.replace("COM_DISARM_LAND = 0.5", "COM_DISARM_LAND = 3.0")
    config += "COM_DL_LOSS_T = 5\nCOM_FAIL_ACT_T = 2.0\nEKF2_NOAID_TOUT = 10000000\n"
    mp = start_mock(tmp_path, config=config)
    try:
        async with Vehicle(mp).connect() as v:
            await take_off(v)
            t_cut = time.monotonic()
            v.control({"fault": "mavlink_outage", "duration": 8.0})
            await asyncio.sleep(8.5)
            mode = await v.wait_for(
                v.telemetry.subscribe_flight_mode, lambda _: True, 8, "the link back"
            )
            assert mode == FlightMode.LAND  # kept after the link returns (until a mode change)
            assert time.monotonic() - t_cut > 8.0
            await v.wait_armed(False, timeout=15)
    finally:
        log = finish(mp)
    # COM_DL_LOSS_T after the last heartbeat, Hold for COM_FAIL_ACT_T, then NAV_DLL_ACT.
    hold = log.index("failsafe: HOLD (cause GCS connection loss, then LAND)")
    assert hold < log.index("nav state HOLD -> LAND (failsafe LAND)")


async def test_rc_loss_ignored_in_offboard_lands_in_hold(tmp_path):
    config = CONFIG + "NAV_RCL_ACT = 3\nCOM_FAIL_ACT_T = 0.5\n"  # lab: COM_RCL_EXCEPT = 4
    mp = start_mock(tmp_path, config=config, extra=("--rc",))
    try:
        async with Vehicle(mp).connect() as v:
            rc = await v.wait_for(
                v.telemetry.subscribe_rc_status, lambda r: r.is_available, 5, "RC"
            )
            assert rc.is_available
            await take_off(v)
            await start_offboard(v)
            v.control({"fault": "rc_loss", "duration": 2.0})  # excepted in Offboard
            await asyncio.sleep(2.5)
            assert await v.telemetry.flight_mode() == FlightMode.OFFBOARD
            await v.offboard.stop()
            await v.wait_mode(FlightMode.HOLD, timeout=3)
            v.control({"fault": "rc_loss", "duration": 30.0})  # not excepted in Hold
            await v.wait_mode(FlightMode.LAND, timeout=5)
            await v.wait_armed(False, timeout=15)
    finally:
        log = finish(mp)
    assert "fault start: rc_loss" in log
    assert "cause manual control loss" in log


async def test_vision_loss_dead_reckons_until_noaid_tout_then_descends(tmp_path):
    mp = start_mock(tmp_path, config=CONFIG)
    try:
        veh = Vehicle(mp)
        async with veh.connect() as v:
            await take_off(v)
            await asyncio.sleep(1.0)
            lpn: list[tuple[float, np.ndarray]] = []

            async def record():
                async for pv in v.telemetry.subscribe_position_velocity_ned():
                    q = pv.position
                    lpn.append((time.monotonic(), np.array([q.north_m, q.east_m, q.down_m])))

            task = asyncio.create_task(record())
            v.forward_vision = False  # the GCS stops forwarding; mocap (the truth) goes on
            t_cut = time.monotonic()
            await v.wait_mode(FlightMode.LAND, timeout=9)  # Descend shows as AUTO/LAND
            t_fs = time.monotonic() - t_cut
            await asyncio.sleep(0.5)
            task.cancel()
            tm, pm = v.mocap.arrays()

            def error_at(t_rx: float, p: np.ndarray) -> float:
                i = min(int(np.searchsorted(tm, t_rx)), len(tm) - 1)
                return float(np.linalg.norm(p[:2] - pm[i][:2]))

            after = [(t - t_cut, error_at(t, p)) for t, p in lpn if t > t_cut]
            last = after[-1][0]
            early = [e for dt, e in after if 0.3 < dt < 1.3]
            late = [e for dt, e in after if last - 1.0 < dt <= last]
            print(
                f"LPN for {last:.2f} s after vision stopped; horizontal error "
                f"{np.mean(early) * 100:.1f} cm early, {np.mean(late) * 100:.1f} cm late; "
                f"failsafe after {t_fs:.2f} s"
            )
            assert 4.5 < last < 5.8  # EKF2_NOAID_TOUT = 5 s (receiver delays aside)
            assert np.mean(late) > 3 * np.mean(early) and np.mean(late) > 0.3  # grows
            assert last < t_fs + 0.5  # the failsafe follows the loss of the position
    finally:
        log = finish(mp)
    assert "failsafe: DESCEND" in log or "(failsafe DESCEND)" in log, log
