"""mockpx4 behaves like PX4 in a GPS-free mocap lab, seen through the real MAVSDK 4
over UDP (slow: 10-30 s each): mode requirements and PX4's reasons, the EKF origin and global
position, external vision as EKF2 fuses it (frames, heading, height reference), the land
detector and auto-disarm, start conditions, the two parameter profiles and a reboot."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.action import ActionError
from mavsdk.asyncio.plugins.offboard import OffboardError, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from .harness import Vehicle, start_mock, stop_mock

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

# The take-off ends within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT (navigator/
# mission_block.cpp): 1.5 m holds about 0.7 m up.
CONFIG = "[params]\nMIS_TAKEOFF_ALT = 1.5\nCOM_DISARM_LAND = 0.5\n"


def finish(mp) -> str:
    code = stop_mock(mp)
    log = mp.log_text()
    assert code == 0, log
    assert "Traceback" not in log, log
    return log


async def heading_deg(v: Vehicle) -> float:
    """The autopilot's heading [deg] from its next ATTITUDE_QUATERNION."""
    q = await v.wait_for(v.telemetry.subscribe_attitude_quaternion, lambda _: True, 5, "att")
    return math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2)))


async def armable(v: Vehicle, want: bool = True, timeout: float = 5.0):
    return await v.wait_for(
        v.telemetry.subscribe_health, lambda h: h.is_armable == want, timeout, f"armable={want}"
    )


async def lpn_and_vision(v: Vehicle, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (LOCAL_POSITION_NED, latest mocap pose in the mocap frame) over ``seconds``."""
    out_l, out_v = [], []

    async def run():
        async for pv in v.telemetry.subscribe_position_velocity_ned():
            q = pv.position
            latest = v.mocap.latest()
            if latest is not None:
                out_l.append([q.north_m, q.east_m, q.down_m])
                out_v.append(latest[1])

    task = asyncio.create_task(run())
    await asyncio.sleep(seconds)
    task.cancel()
    return np.array(out_l), np.array(out_v)


async def test_fresh_vehicle_refuses_with_px4_reasons_yaw0_and_rc(tmp_path):
    mp = start_mock(tmp_path, config=CONFIG, profile="fresh", extra=("--yaw0", "90", "--rc"))
    try:
        async with Vehicle(mp).connect() as v:
            v.collect_status_texts()
            assert await v.param.get_param_int("EKF2_EV_CTRL") == 0  # PX4's defaults
            assert await v.param.get_param_int("EKF2_HGT_REF") == 1
            assert await v.param.get_param_int("COM_OBL_RC_ACT") == 0
            assert await v.param.get_param_int("NAV_DLL_ACT") == 0
            rc = await v.wait_for(v.telemetry.subscribe_rc_status, lambda r: True, 5, "RC")
            assert rc.is_available  # --rc
            assert await heading_deg(v) == pytest.approx(90.0, abs=1.0)  # --yaw0, magnetometer
            await asyncio.sleep(1.5)  # vision arrives, but EKF2_EV_CTRL = 0 ignores it
            health = await v.telemetry.health()
            assert not health.is_local_position_ok and not health.is_armable
            with pytest.raises(ActionError) as err:
                await v.action.arm()
            assert err.value.result.name == "COMMAND_DENIED"
            await asyncio.sleep(0.3)
            texts = v.status_texts()
            assert "Preflight Fail: No valid local position estimate" in texts, texts
            assert "Preflight Fail: No valid global position estimate" in texts, texts
            assert not await v.telemetry.armed()
    finally:
        log = finish(mp)
    assert "arming denied: No valid local position estimate" in log


async def test_lab_without_origin_hold_is_unavailable(tmp_path):
    mp = start_mock(tmp_path, config=CONFIG)
    try:
        async with Vehicle(mp).connect() as v:
            v.collect_status_texts()
            await v.wait_for(
                v.telemetry.subscribe_position_velocity_ned, lambda _: True, 10, "position"
            )
            assert await v.telemetry.flight_mode() == FlightMode.HOLD  # boots in Hold
            await asyncio.sleep(1.2)
            health = await v.telemetry.health()
            assert health.is_local_position_ok and not health.is_armable  # Hold needs global
            assert not health.is_home_position_ok  # HOME_POSITION needs a global position
            assert await v.messages("GLOBAL_POSITION_INT", 1.0) == []  # no origin, none
            with pytest.raises(ActionError):
                await v.action.arm()
            await asyncio.sleep(0.3)
            assert "Preflight Fail: No valid global position estimate" in v.status_texts()
            # "Armable" follows the mode (modeCheck.cpp): Takeoff needs a local position only,
            # Land prevents arming. Disarmed, every mode change is accepted.
            await v.action.takeoff()
            await v.wait_mode(FlightMode.TAKEOFF, timeout=3)
            await armable(v, True)
            await v.action.land()
            await v.wait_mode(FlightMode.LAND, timeout=3)
            await armable(v, False)
            await v.action.takeoff()
            await armable(v, True)
            # A climb long enough to go offboard during it: at its end main forces Hold, which
            # cannot run, and fails safe (Commander.cpp); release/1.14 stays in Takeoff.
            await v.action.set_takeoff_altitude(2.5)
            await v.action.arm()  # in Takeoff: climbs
            await asyncio.sleep(0.8)
            p = await v.position()
            await v.offboard.set_position_ned(PositionNedYaw(*(float(x) for x in p), 0.0))
            await asyncio.sleep(0.2)
            await v.offboard.start()
            await v.wait_mode(FlightMode.OFFBOARD, timeout=3)
            # Armed, Hold is refused with PX4's reason; offboard.stop() asks for Hold.
            with pytest.raises(OffboardError) as err:
                await v.offboard.stop()
            assert err.value.result.name == "COMMAND_DENIED"
            await asyncio.sleep(0.3)
            assert "Switching to Hold is currently not available" in v.status_texts()
            with pytest.raises(ActionError):
                await v.action.return_to_launch()
            await v.action.land()
            await v.wait_armed(False, timeout=15)
    finally:
        log = finish(mp)
    assert "COMMAND 176 -> result 1" in log  # TEMPORARILY_REJECTED, as Commander.cpp


async def test_origin_gives_global_position_home_and_hold(tmp_path):
    # PX4 main: SET_GPS_GLOBAL_ORIGIN gives a global position; release/1.14 without GNSS never
    # has one (ekf2/EKF/gps_checks.cpp, tests/mockpx4/test_px4_lines.py)
    mp = start_mock(tmp_path, config=CONFIG, extra=("--px4", "1.17"))
    try:
        async with Vehicle(mp).connect() as v:
            await v.wait_for(
                v.telemetry.subscribe_position_velocity_ned, lambda _: True, 10, "position"
            )
            answer = asyncio.create_task(v.messages("GPS_GLOBAL_ORIGIN", 1.0))
            await asyncio.sleep(0.2)
            await v.set_origin(47.3, 8.5, 500.0)
            origins = await answer
            assert origins and origins[0]["latitude"] == 473000000
            assert origins[0]["altitude"] == 500000
            origin = await v.telemetry.get_gps_global_origin()  # REQUEST_MESSAGE(49)
            assert origin.latitude_deg == pytest.approx(47.3)
            gpi = await v.messages("GLOBAL_POSITION_INT", 1.0)
            assert len(gpi) >= 5
            assert gpi[-1]["lat"] == pytest.approx(473000000, abs=20)  # at the origin
            assert gpi[-1]["alt"] == pytest.approx(500000, abs=50)
            health = await v.wait_health(timeout=5)
            assert health.is_home_position_ok and health.is_armable
            await v.action.arm()  # in Hold, now that it can run
            await v.wait_armed(True)
            await v.action.disarm()
            await v.wait_armed(False)
    finally:
        finish(mp)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Signed angle from the horizontal of ``b`` to that of ``a`` [deg] (NED: clockwise)."""
    d = math.atan2(a[1], a[0]) - math.atan2(b[1], b[0])
    return math.degrees((d + math.pi) % (2 * math.pi) - math.pi)


async def fly_offboard_to(v: Vehicle, target, seconds: float) -> None:
    await v.offboard.set_position_ned(PositionNedYaw(*target, 0.0))
    await asyncio.sleep(0.2)
    await v.offboard.start()
    await v.wait_mode(FlightMode.OFFBOARD, timeout=3)
    await asyncio.sleep(seconds)


async def test_vision_frames_yaw_bit_off_rotates_into_north(tmp_path):
    # Yaw bit off (EKF2_EV_CTRL = 3), magnetometer heading, mocap frame 30 deg from north, and
    # the baro as height reference (it drifts against mocap). The pose goes as ODOMETRY in
    # LOCAL_FRD, which EKF2 rotates into its heading (ev_pos_control.cpp); a NED pose
    # (VISION_POSITION_ESTIMATE) would be taken as north-aligned, unrotated.
    config = CONFIG + "EKF2_EV_CTRL = 3\nEKF2_MAG_TYPE = 0\nEKF2_HGT_REF = 0\nEKF2_BARO_CTRL = 1\n"
    mp = start_mock(tmp_path, config=config, extra=("--mocap-yaw", "30"))
    try:
        async with Vehicle(mp, frd=True).connect() as v:
            await v.ready_to_arm(timeout=20)
            lpn, vis = await lpn_and_vision(v, 3.0)  # on the ground
            dz = lpn[:, 2] - vis[:, 2]
            print(f"baro height - mocap height over 3 s: {np.ptp(dz) * 100:.1f} cm peak to peak")
            assert np.ptp(dz) > 0.02
            await v.action.arm()
            await v.action.takeoff()
            await v.wait_mode(FlightMode.HOLD, timeout=15)
            await fly_offboard_to(v, (1.2, 0.0, -0.8), 5.0)  # settled, on a loaded machine too
            lpn, vis = await lpn_and_vision(v, 1.0)
            a = [angle_deg(p, q) for p, q in zip(lpn, vis, strict=True)]
            print(f"LOCAL_POSITION_NED vs vision: rotated by {np.median(a):.2f} deg")
            assert np.median(a) == pytest.approx(30.0, abs=1.5)
            r = np.linalg.norm(lpn[:, :2], axis=1) - np.linalg.norm(vis[:, :2], axis=1)
            assert np.median(np.abs(r)) < 0.03
            assert np.median(lpn[:, 0]) == pytest.approx(1.2, abs=0.1)  # flies the NED frame
            await v.offboard.stop()
            await v.action.land()
            await v.wait_armed(False, timeout=15)
    finally:
        finish(mp)


async def test_vision_yaw_sets_heading_and_a_misdefined_body_flies_rotated(tmp_path):
    # Lab (yaw bit on): the vision frame is the EKF frame, the vision yaw its heading. The rigid
    # body's forward axis is off by 25 deg: its commands come out rotated.
    mp = start_mock(tmp_path, config=CONFIG, extra=("--mocap-yaw", "30", "--body-yaw", "25"))
    try:
        async with Vehicle(mp).connect() as v:
            await v.ready_to_arm(timeout=20)
            lpn, vis = await lpn_and_vision(v, 1.0)
            assert np.max(np.linalg.norm(lpn[:, :2] - vis[:, :2], axis=1)) < 0.01
            assert await heading_deg(v) == pytest.approx(-5.0, abs=1.5)  # 0 - 30 + 25: vision
            await v.action.arm()
            await v.action.takeoff()
            await v.wait_mode(FlightMode.HOLD, timeout=15)
            start = v.mocap.latest()[1]
            await fly_offboard_to(v, (start[0] + 1.5, start[1], -0.8), 0.0)
            path = []
            while len(path) < 200:
                p = v.mocap.latest()[1]
                if np.linalg.norm((p - start)[:2]) > 0.4:
                    break
                path.append(p)
                await asyncio.sleep(0.01)
            heading = angle_deg(p - start, np.array([1.0, 0.0, 0.0]))
            print(f"commanded +x in the vision frame, moved off at {heading:.1f} deg")
            assert heading == pytest.approx(-25.0, abs=10.0)
            await asyncio.sleep(4.0)
            final = v.mocap.latest()[1]
            assert final[0] - start[0] == pytest.approx(1.5, abs=0.2)  # still converges
            await v.offboard.stop()
            await v.action.land()
            await v.wait_armed(False, timeout=15)
    finally:
        finish(mp)


async def test_land_detector_timing_and_auto_disarm(tmp_path):
    mp = start_mock(tmp_path, config="[params]\nMIS_TAKEOFF_ALT = 1.5\nCOM_DISARM_PRFLT = 3.0\n")
    try:
        async with Vehicle(mp).connect() as v:
            v.collect_status_texts()
            await v.ready_to_arm(timeout=20)
            await v.action.arm()
            t_arm = time.monotonic()
            assert await v.telemetry.landed_state() == LandedState.ON_GROUND
            await v.wait_armed(False, timeout=6)  # never took off: COM_DISARM_PRFLT
            assert 2.5 < time.monotonic() - t_arm < 4.5
            await asyncio.sleep(0.3)
            assert "Disarmed by auto preflight disarming" in v.status_texts()

            states: list[tuple[float, LandedState]] = []

            async def record():
                async for s in v.telemetry.subscribe_landed_state():
                    states.append((time.monotonic(), s))

            # MAVSDK asks EXTENDED_SYS_STATE at 1 Hz; the take-off (to 0.7 m) is shorter
            await v.telemetry.set_rate_landed_state(10.0)
            task = asyncio.create_task(record())
            await v.action.arm()
            await asyncio.sleep(1.0)
            t_cmd = time.monotonic()
            await v.action.takeoff()
            await v.wait_mode(FlightMode.HOLD, timeout=15)
            before = {s for t, s in states if t < t_cmd}
            assert before == {LandedState.ON_GROUND}  # armed on the ground: still landed
            await v.wait_for(
                v.telemetry.subscribe_landed_state, lambda s: s == LandedState.IN_AIR, 2, "air"
            )
            assert LandedState.TAKING_OFF in [s for _, s in states]
            await v.action.land()
            t_touch = None
            while t_touch is None:
                p = v.mocap.latest()[1]
                if p[2] > -0.02:
                    t_touch = time.monotonic()
                await asyncio.sleep(0.01)
            await v.wait_armed(False, timeout=10)
            t_disarm = time.monotonic()
            task.cancel()
            t_ground = next(t for t, s in states if s == LandedState.ON_GROUND and t > t_touch)
            assert 0.6 < t_ground - t_touch < 2.2  # as MAVSDK sees it (10 Hz, delays)
            assert 2.5 < t_disarm - t_touch < 4.0
            await asyncio.sleep(0.3)
            assert "Disarmed by landing" in v.status_texts()
    finally:
        log = finish(mp)

    def sim_t(text: str) -> float:  # simulated time of the last log line with ``text``
        line = [ln for ln in log.splitlines() if text in ln][-1]
        return float(line.split("t=")[1].split()[0])

    contact, landed = sim_t("land detector: ground contact"), sim_t("land detector: landed")
    disarmed = sim_t("disarmed (landing)")
    print(
        f"landed {landed - contact:.3f} s after ground contact, disarmed "
        f"{disarmed - landed:.3f} s later (simulated time)"
    )
    assert landed - contact == pytest.approx(1.0, abs=0.02)  # LNDMC_TRIG_TIME
    assert disarmed - landed == pytest.approx(2.0, abs=0.02)  # COM_DISARM_LAND


async def test_reboot_applies_reboot_required_params_and_keeps_them(tmp_path):
    mp = start_mock(tmp_path, config=CONFIG)
    try:
        async with Vehicle(mp).connect() as v:
            await v.ready_to_arm(timeout=20)
            await v.param.set_param_int("EKF2_BARO_CTRL", 1)  # applies at once
            await v.param.set_param_int("EKF2_HGT_REF", 0)  # reboot_required
            assert await v.param.get_param_int("EKF2_HGT_REF") == 0  # stored, echoed
            lpn, vis = await lpn_and_vision(v, 2.0)
            assert np.ptp(lpn[:, 2] - vis[:, 2]) < 0.005  # still the vision height
            await v.action.arm()
            with pytest.raises(ActionError):
                await v.action.reboot()  # not while armed
            await v.action.disarm()
            await v.wait_armed(False)
            boot_before = (await v.messages("ATTITUDE_QUATERNION", 0.3))[-1]["time_boot_ms"]
            await v.action.reboot()
            t0 = time.monotonic()
            await asyncio.sleep(1.0)
            assert await v.messages("HEARTBEAT", 1.5) == []  # silent while it reboots
            await v.wait_for(
                v.telemetry.subscribe_position_velocity_ned, lambda _: True, 10, "back"
            )
            print(f"back {time.monotonic() - t0:.1f} s after the reboot command")
            boot_after = (await v.messages("ATTITUDE_QUATERNION", 0.3))[-1]["time_boot_ms"]
            assert boot_after < boot_before and boot_after < 3000
            assert await v.param.get_param_int("EKF2_HGT_REF") == 0  # kept
            assert await v.param.get_param_int("EKF2_EV_CTRL") == 11
            lpn, vis = await lpn_and_vision(v, 3.0)
            print(f"after the reboot: baro height - mocap {np.ptp(lpn[:, 2] - vis[:, 2]):.3f} m")
            assert np.ptp(lpn[:, 2] - vis[:, 2]) > 0.02  # now the baro, drifting
            assert not (await v.telemetry.health()).is_home_position_ok  # origin: a new boot
    finally:
        log = finish(mp)
    assert "rebooted (1): saved parameters applied" in log
    assert "COMMAND 246 -> result 2" in log  # DENIED while armed
