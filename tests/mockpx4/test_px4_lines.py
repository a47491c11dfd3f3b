"""PX4's behaviours as PX4 SITL showed them, per PX4 line (release/1.14, main), in-process:
take-off end, the failsafe without a height source, the EKF origin, logs, PARAM_SET, the
``sitl`` profile, accelerometer bias, heading alignment, arming refusal reasons, the
magnetometer check."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tools.mockpx4.autopilot import Autopilot
from tools.mockpx4.commander import ACCEPTED, TEMPORARILY_REJECTED, Links
from tools.mockpx4.estimator import EV_FRAME_FRD, EV_FRAME_NED
from tools.mockpx4.failsafe import Action, fall_back
from tools.mockpx4.logs import FlightLogs
from tools.mockpx4.messages import Messages
from tools.mockpx4.modes import FlightMode as M
from tools.mockpx4.params import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, ParamStore
from tools.mockpx4.px4params import AUTOPILOT_PARAMS, SITL_HOVER, ParamTable
from tools.mockpx4.reboot import autosave_delay
from tools.mockpx4.requirements import Flags, refusal
from tools.sim import SimConfig, Simulator
from tools.sim.frames import yaw_of


class Plant:
    """The autopilot over the simulator, faster than real time, vision as LOCAL_NED; PX4
    main's line unless asked (release/1.14 has no global position without GPS: it is armed in
    Takeoff, which needs only a local position)."""

    def __init__(self, px4="1.17", params=None, takeoff=1.5, frame=EV_FRAME_NED):
        sim_cfg = SimConfig.from_dict({"params": {"MIS_TAKEOFF_ALT": takeoff}})
        self.sim = Simulator(sim_cfg, seed=3)
        self.ap = Autopilot(self.sim, ParamTable("lab", params), 3, px4)
        self.ap.links = Links(rc=False, gcs=True)
        self.cm = self.ap.commander
        self.frame = frame

    def run(self, seconds: float, vision=True) -> None:
        for k in range(round(seconds / self.sim.dt)):
            st = self.sim.state
            if vision and k % 5 == 0:
                self.ap.add_vision(st.t, st.pos, yaw_of(st.q), self.frame)
            self.ap.step()

    def fly(self, seconds=6.0) -> None:
        self.run(0.5)
        assert self.ap.set_origin(47.4, 8.5, 0.0)
        self.run(0.1)
        if not self.cm.global_origin:  # release/1.14 without GPS: no Hold to arm in
            assert self.cm.cmd_set_mode(M.TAKEOFF)[0] == ACCEPTED
        assert self.cm.cmd_arm(True, False)[0] == ACCEPTED
        assert self.cm.cmd_takeoff()[0] == ACCEPTED
        self.run(seconds)


def test_takeoff_ends_within_nav_mc_alt_rad_and_holds_there():
    """navigator/takeoff.cpp, mission_block.cpp is_mission_item_reached, loiter.cpp: SITL held
    0.70 m (setpoint) for a 1.5 m take-off."""
    p = Plant()
    p.fly()
    assert p.cm.mode is M.HOLD
    held = p.ap.target.pos
    assert -0.85 < held[2] < -0.65  # 1.5 - 0.8 m, a little more by the climb speed
    assert abs(p.sim.state.pos[2] - held[2]) < 0.1
    p = Plant(params={"NAV_MC_ALT_RAD": 0.1})
    p.fly()
    assert -1.5 < p.ap.target.pos[2] < -1.35


def test_no_height_source_terminates_on_1_14_descends_on_main():
    """failsafe/framework.cpp (modeCanRun), mode_requirements.cpp of each line."""
    lost = Flags(gcs_link=True, px4="1.14")
    assert fall_back(Action.LAND, lost) == Action.TERMINATE
    assert fall_back(Action.LAND, Flags(gcs_link=True, px4="1.17")) == Action.DESCEND
    relaxed = Flags(local_alt=True, local_position_relaxed=True, gcs_link=True, px4="1.14")
    assert fall_back(Action.LAND, relaxed) == Action.DESCEND  # 1.14 Land: strict position
    p = Plant("1.17", params={"COM_FAIL_ACT_T": 0.0, "EKF2_BARO_CTRL": 0})
    p.fly()
    p.run(8.0, vision=False)  # EKF2_NOAID_TOUT 5 s, no barometer
    texts = [t for _, t in p.cm.notices]
    assert p.cm.mode is M.DESCEND and "Failsafe: blind land" in texts
    p.run(20.0, vision=False)
    assert not p.cm.armed and "Disarmed by landing" in texts + [t for _, t in p.cm.notices]


def test_barometer_keeps_the_height_and_land_disarms():
    p = Plant("1.17", params={"EKF2_BARO_CTRL": 1, "COM_FAIL_ACT_T": 0.0})
    p.fly()
    p.run(8.0, vision=False)
    assert p.cm.mode is M.DESCEND and p.ap.est.z_valid
    p.run(15.0, vision=False)
    assert not p.cm.armed


def test_ekf_origin_per_line():
    """ekf_helper.cpp setEkfGlobalOrigin, ev_height_control.cpp, streams/GPS_GLOBAL_ORIGIN.hpp."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    p = Plant("1.14")
    p.run(0.5)
    z0 = p.ap.est.pos[2]
    assert p.ap.set_origin(47.4, 8.5, 32.0)
    p.run(0.2)
    assert p.ap.est.pos[2] - z0 == pytest.approx(32.0, abs=0.05)  # "position gap 32.31 m"
    assert Messages(mav, p.ap, lambda: 0).gps_global_origin() is None  # never reported
    p.run(1.0, vision=False)
    p.run(0.5)  # vision height fusion starts again: reset to the vision z
    assert abs(p.ap.est.pos[2] - p.sim.state.pos[2]) < 0.05
    p = Plant("1.17")
    p.run(0.5)
    assert p.ap.set_origin(47.4, 8.5, 32.0)
    p.run(0.2)
    assert abs(p.ap.est.pos[2] - p.sim.state.pos[2]) < 0.05  # kept
    assert Messages(mav, p.ap, lambda: 0).gps_global_origin().altitude == 32000
    p.run(1.0, vision=False)
    p.run(0.5)  # restart: the altitude reset to the vision height drops the origin's
    assert p.ap.est.pos[2] - p.sim.state.pos[2] == pytest.approx(32.0, abs=0.05)


class Link:
    def __init__(self):
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


def test_logs_zero_based_in_directory_order_and_open_log_short(tmp_path):
    """mavlink_log_handler.cpp: ids from 0 in readdir order; an open log listed short."""
    link = Link()
    logs = FlightLogs(link, tmp_path)
    q = (1.0, 0.0, 0.0, 0.0)
    for flight in range(3):
        for k in range(200):
            logs.tick(k * 20_000, k < 199, "HOLD", (0, 0, flight), (0, 0, 0), q)
    for k in range(50):
        logs.tick(k * 20_000, True, "HOLD", (0, 0, 0), (0, 0, 0), q)  # still being written
    logs.handle(mavlink.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF))
    entries = [m for m in link.sent if m.get_type() == "LOG_ENTRY"]
    assert [e.id for e in entries] == [0, 1, 2, 3] and entries[0].last_log_num == 3
    import os

    order = [e.name for e in os.scandir(tmp_path)]
    names = [p.name for p, _ in logs.directory_list()]
    assert names == order  # directory-read order, not by age
    open_size = dict(logs.directory_list())[logs._writer.path]
    closed = max(s for _, s in logs.files)
    assert open_size < closed  # the logger has not written it out
    logs.close()


def test_param_set_semantics_and_autosave():
    """mavlink_parameters.cpp: type mismatch ignored, no echo; no range check. parameters.cpp:
    autosave 300 ms after a write, at most every 2 s."""
    table = ParamTable("lab")

    def set_(name, value):
        table.set(name, value, check_range=False)

    store = ParamStore(AUTOPILOT_PARAMS, table.stored, set_)
    pv, text = store.handle_set("COM_OF_LOSS_T", 2.0, MAV_PARAM_TYPE_INT32)
    assert pv is None and "mismatch" in text
    pv, _ = store.handle_set("COM_OF_LOSS_T", 99.0, MAV_PARAM_TYPE_REAL32)  # max 60
    assert pv is not None and pv.value == 99.0
    assert autosave_delay(100.0) == pytest.approx(0.3)
    assert autosave_delay(0.5) == pytest.approx(1.5)
    assert autosave_delay(1.8) == pytest.approx(0.3)


def test_sitl_profile_hover_and_lag():
    """Measured on PX4 SITL (px4params.SitlHover): lag of the estimate behind the truth."""
    assert ParamTable("sitl")["EKF2_HGT_REF"] == 3
    sim = Simulator(SimConfig.from_dict({"wind": {"dryden_sigma": list(SITL_HOVER.wind_sigma)}}))
    ap = Autopilot(sim, ParamTable("sitl", {"EKF2_EVP_NOISE": 0.1}), 3, "1.17", SITL_HOVER.lag_s)
    ap.links = Links(gcs=True)
    cm = ap.commander
    errs = []
    for k in range(round(14.0 / sim.dt)):
        st = sim.state
        if k % 5 == 0:
            ap.add_vision(st.t, st.pos, yaw_of(st.q), EV_FRAME_NED)
        if k == 100:
            ap.set_origin(47.4, 8.5, 0.0)
        if k == 150:
            cm.cmd_arm(True, False)
            cm.cmd_takeoff()
        ap.step()
        if st.t > 8.0:
            errs.append(ap.est.pos - sim.state.pos)
    rms = np.sqrt(np.mean(np.square(errs), axis=0))
    assert 0.003 < rms.max() < 0.3


def test_accel_bias_learned_without_vision_refuses_arming():
    """estimatorCheck.cpp "High Accelerometer Bias" (0.75 EKF2_ABL_LIM)."""
    p = Plant()
    p.run(0.5)
    p.ap.set_origin(47.4, 8.5, 0.0)
    p.run(40.0, vision=False)
    p.run(1.0)
    result, text = p.cm.cmd_arm(True, False)
    assert result == TEMPORARILY_REJECTED and "High Accelerometer Bias" in text
    assert (2, "Preflight Fail: High Accelerometer Bias") in p.cm.notices
    p.run(15.0)
    assert p.cm.cmd_arm(True, False)[0] == ACCEPTED


def test_local_frd_vision_never_aligns_the_heading():
    """ev_yaw_control.cpp: LOCAL_FRD clears yaw_align -> "heading estimate not stable"."""
    p = Plant(frame=EV_FRAME_FRD)
    p.run(0.5)
    p.ap.set_origin(47.4, 8.5, 0.0)
    p.run(5.0)
    result, text = p.cm.cmd_arm(True, False)
    assert result == TEMPORARILY_REJECTED and "heading estimate not stable" in text


def test_refusal_reasons_per_line():
    """modeCheck.cpp: events only on 1.14; STATUSTEXT on main."""
    assert refusal("global_position", "1.14") == (
        "check_modes_global_pos",
        "No valid global position estimate",
        None,
    )
    assert (
        refusal("global_position", "1.17")[2] == "Preflight Fail: No valid global position estimate"
    )
    assert refusal("accel_bias", "1.14")[2] == "Preflight Fail: High Accelerometer Bias"
    p = Plant("1.14")
    p.run(0.5)
    p.cm.cmd_arm(True, False)
    assert p.cm.arm_events and not any("global" in t for _, t in p.cm.notices)


def test_magnetometer_check_follows_sys_has_mag():
    """magnetometerCheck.cpp: runs unless SYS_HAS_MAG = 0, whatever EKF2_MAG_TYPE (5 here)."""
    p = Plant(params={"SYS_HAS_MAG": 1})
    p.run(0.5)
    p.ap.set_origin(47.4, 8.5, 0.0)
    p.run(0.5)
    p.cm.mag_calibrated = False
    assert "mag" in p.cm.arm_failure_keys()
    p = Plant(params={"SYS_HAS_MAG": 0})  # reboot_required: a new boot with it
    p.run(0.5)
    p.cm.mag_calibrated = False
    assert "mag" not in p.cm.arm_failure_keys()


def test_takeoff_end_without_a_global_position_per_line():
    """Commander.cpp after the take-off: release/1.14 asks for Loiter unforced, refused without
    a global position, so it loiters in Takeoff where it ended (takeoff.cpp); main forces
    Loiter and the failsafe, Hold being unable to run, falls through Return to Land."""
    for line, mode in (("1.14", M.TAKEOFF), ("1.17", M.LAND)):
        p = Plant(line)
        p.run(0.5)
        assert p.cm.cmd_set_mode(M.TAKEOFF)[0] == ACCEPTED  # no origin: no Hold to arm in
        assert p.cm.cmd_arm(True, False)[0] == ACCEPTED
        p.run(3.0)
        assert p.cm.mode is mode and p.cm.armed, line
        if line == "1.14":
            held = p.ap.target.pos
            assert -0.85 < held[2] < -0.65  # 1.5 m - NAV_MC_ALT_RAD, as with an origin
            p.run(3.0)
            assert abs(p.sim.state.pos[2] - held[2]) < 0.1 and p.cm.mode is M.TAKEOFF
        else:
            assert p.cm.in_failsafe
