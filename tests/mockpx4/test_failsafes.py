"""Failsafes and guards of mockpx4 seen through the real MAVSDK 4 (slow: about 20 s each)."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from mavsdk.asyncio.plugins.action import ActionError
from mavsdk.asyncio.plugins.offboard import OffboardError, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamError
from mavsdk.asyncio.plugins.telemetry import FlightMode

from tools.mockpx4.link import mavlink

from .harness import Vehicle, start_mock, stop_mock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

NO_VISION = """
[params]
EKF2_EV_CTRL = 0
MIS_TAKEOFF_ALT = 1.0
"""


async def take_off(v: Vehicle) -> None:
    await v.wait_health(timeout=20)
    await v.action.arm()
    await v.wait_armed(True)
    await v.action.takeoff()
    await v.wait_mode(FlightMode.HOLD, timeout=15)


async def start_offboard(v: Vehicle) -> None:
    p = await v.position()
    await v.offboard.set_position_ned(PositionNedYaw(float(p[0]), float(p[1]), float(p[2]), 0.0))
    await asyncio.sleep(1.2)
    await v.offboard.start()
    await v.wait_mode(FlightMode.OFFBOARD, timeout=3)


def finish(mp) -> str:
    code = stop_mock(mp)
    log = mp.log_text()
    assert code == 0, log
    assert "Traceback" not in log, log
    return log


async def test_offboard_loss_holds_then_lands(tmp_path):
    mp = start_mock(tmp_path, config=NO_VISION)
    try:
        async with Vehicle(mp).connect() as v:
            texts: list[str] = []

            async def collect():
                async for st in v.telemetry.subscribe_status_text():
                    texts.append(st.text)

            task = asyncio.create_task(collect())
            await take_off(v)
            await start_offboard(v)
            # Cut the link both ways for longer than COM_OF_LOSS_T (1 s), shorter than
            # MAVSDK's 3 s heartbeat timeout: setpoints stop arriving.
            v.control({"fault": "mavlink_outage", "duration": 1.6})
            await v.wait_mode(FlightMode.HOLD, timeout=6)
            await v.wait_mode(FlightMode.LAND, timeout=6)
            await v.wait_armed(False, timeout=15)
            task.cancel()
            assert any(t.startswith("Failsafe") and "LAND" in t for t in texts), texts
    finally:
        log = finish(mp)
    assert "fault start: mavlink_outage" in log
    assert "failsafe: no offboard setpoint" in log
    assert log.index("-> HOLD (failsafe") < log.index("-> LAND (failsafe")


async def test_vision_loss_lands_and_no_vision_no_arming(tmp_path):
    mp = start_mock(tmp_path)  # EKF2_EV_CTRL = 15: the position comes from external vision
    try:
        veh = Vehicle(mp)
        veh.forward_vision = False
        async with veh.connect() as v:
            await asyncio.sleep(1.0)
            with pytest.raises(ActionError) as err:
                await v.action.arm()
            assert err.value.result.name == "COMMAND_DENIED"
            assert not (await v.telemetry.health()).is_local_position_ok

            v.forward_vision = True
            await v.action.set_takeoff_altitude(1.0)
            await take_off(v)
            v.control({"fault": "mocap_dropout", "duration": 30.0})
            t_cut = time.monotonic()
            await v.wait_mode(FlightMode.LAND, timeout=5)
            assert time.monotonic() - t_cut > 0.4  # vision timeout is 0.5 s
            await v.wait_armed(False, timeout=15)
            n_before = len(v.mocap.t)
            await asyncio.sleep(0.5)
            assert len(v.mocap.t) == n_before  # still no mocap during the dropout
    finally:
        log = finish(mp)
    assert "fault mocap_dropout" in log
    assert "failsafe: vision position lost" in log
    assert "arming denied" in log


async def test_guards_params_malformed_offboard_refusal_disarm_in_air(tmp_path):
    mp = start_mock(tmp_path, config=NO_VISION)
    try:
        async with Vehicle(mp).connect() as v:
            await v.wait_health(timeout=20)
            # A parameter out of range is rejected and the old value kept.
            with pytest.raises(ParamError):
                await v.param.set_param_float("MPC_XY_P", 50.0)
            assert await v.param.get_param_float("MPC_XY_P") == pytest.approx(0.95)
            await v.param.set_param_float("MPC_XY_P", 1.1)
            assert await v.param.get_param_float("MPC_XY_P") == pytest.approx(1.1)
            assert await v.param.get_param_int("EKF2_EV_CTRL") == 0

            # Malformed traffic is logged and survived.
            host, port = mp.bound_addr()
            enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            good = enc.param_request_read_encode(1, 1, b"MPC_XY_P", -1).pack(enc)
            bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for junk in (
                    b"\xfd\x09garbage-not-mavlink" * 5,
                    good[:7],
                    bad_crc,
                    b"",
                    bytes(range(256)),
                    b"\xfe" * 300,
                ):
                    s.sendto(junk, (host, port))
            await asyncio.sleep(0.3)
            assert mp.proc.poll() is None
            assert await v.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(1.0)

            await take_off(v)
            # Disarming in the air is denied.
            with pytest.raises(ActionError) as err:
                await v.action.disarm()
            assert err.value.result.name == "COMMAND_DENIED"
            assert await v.telemetry.armed()

            # OFFBOARD is refused without a setpoint stream of about 1 s before it.
            p = await v.position()
            await v.offboard.set_position_ned(PositionNedYaw(*(float(x) for x in p), 0.0))
            with pytest.raises(OffboardError) as err:
                await v.offboard.start()
            assert err.value.result.name == "COMMAND_DENIED"
            await asyncio.sleep(1.2)
            await v.offboard.start()
            await v.wait_mode(FlightMode.OFFBOARD, timeout=3)
            await v.offboard.stop()
            await v.wait_mode(FlightMode.HOLD, timeout=3)
            await v.action.land()
            await v.wait_armed(False, timeout=15)
    finally:
        log = finish(mp)
    assert "malformed MAVLink" in log
    assert "rejected" in log and "MPC_XY_P=50" in log
    assert "disarm denied: in air" in log
    assert "offboard denied" in log
