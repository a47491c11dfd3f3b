"""PX4's logic in the mock, in-process and faster than real time: mode requirements, the
failsafe framework's choices, EKF2's use of vision, the land detector, parameter profiles and
reboot_required. The same behaviour over UDP with MAVSDK: test_px4_behaviour.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tools.mockpx4.autopilot import Autopilot
from tools.mockpx4.commander import (
    ACCEPTED,
    LANDED_IN_AIR,
    LANDED_ON_GROUND,
    TEMPORARILY_REJECTED,
    Links,
    Setpoint,
)
from tools.mockpx4.estimator import EV_FRAME_FRD, EV_FRAME_NED, VisionEstimator, min_obs_interval
from tools.mockpx4.failsafe import Action, Failsafe, fall_back, mode_fallback
from tools.mockpx4.landdetector import AutoDisarm, LandDetector
from tools.mockpx4.modes import FlightMode as M
from tools.mockpx4.px4params import AUTOPILOT_PARAMS, LAB_PROFILE, ParamTable
from tools.mockpx4.requirements import Flags, arm_failures, can_run, reject_text
from tools.sim import SimConfig, Simulator
from tools.sim.frames import yaw_of

LAB = Flags(
    local_position=True,
    local_position_relaxed=True,
    global_position=False,
    local_alt=True,
    gcs_link=True,
)


def test_mode_requirements_as_mode_requirements_cpp():
    assert not can_run(M.HOLD, LAB) and not can_run(M.RTL, LAB)  # need a global position
    assert can_run(M.TAKEOFF, LAB) and can_run(M.LAND, LAB) and can_run(M.DESCEND, LAB)
    assert not can_run(M.OFFBOARD, LAB)  # no offboard signal
    assert can_run(M.OFFBOARD, Flags(offboard_signal=True))  # attitude + signal only
    assert not can_run(M.POSCTL, LAB)  # needs manual control (RC)
    with_origin = Flags(**{**LAB.__dict__, "global_position": True, "home_position": True})
    assert can_run(M.HOLD, with_origin) and can_run(M.RTL, with_origin)
    assert arm_failures(M.HOLD, LAB) == ["No valid global position estimate"]
    assert arm_failures(M.HOLD, with_origin) == []
    assert arm_failures(M.LAND, LAB) == ["Mode not suitable for arming"]
    assert arm_failures(M.TAKEOFF, Flags(local_alt=True, gcs_link=True)) == [
        "No valid local position estimate"
    ]
    assert "No connection to the ground control station" in arm_failures(
        M.TAKEOFF, Flags(**{**LAB.__dict__, "gcs_link": False})
    )
    assert reject_text(M.HOLD) == "Switching to Hold is currently not available"


def test_failsafe_choices_as_failsafe_cpp():
    # Offboard loss, COM_OBL_RC_ACT 5 (Hold): Hold needs the origin, else Return, else Land.
    assert mode_fallback(LAB, M.OFFBOARD, 5, 0) == Action.RTL
    assert fall_back(Action.RTL, LAB) == Action.LAND
    assert fall_back(Action.HOLD, LAB) == Action.LAND
    # COM_OBL_RC_ACT 0 (Position) without RC: the failsafe's modeCanRun ignores manual control
    # (framework.cpp, "handled separately"), so Position it is - a hazard without a pilot,
    # which is why `gcs px4 check` requires COM_OBL_RC_ACT 4 or 5.
    assert fall_back(mode_fallback(LAB, M.OFFBOARD, 0, 0), LAB) == Action.FALLBACK_POSCTRL
    # No position at all: Land needs the relaxed local position -> Descend.
    lost = Flags(local_alt=True, gcs_link=True)
    assert fall_back(Action.LAND, lost) == Action.DESCEND
    assert mode_fallback(lost, M.HOLD, 5, 0) == Action.RTL

    params = {**{n: s.default for n, s in AUTOPILOT_PARAMS.items()}, "NAV_DLL_ACT": 3}
    params["COM_FAIL_ACT_T"] = 1.0
    fs = Failsafe()
    hold = Flags(**{**LAB.__dict__, "global_position": True, "home_position": True})
    assert fs.update(0.01, True, M.HOLD, hold, params).mode is M.HOLD
    no_gcs = Flags(**{**hold.__dict__, "gcs_link": False})
    d = fs.update(0.01, True, M.HOLD, no_gcs, params)
    assert (d.mode, d.delayed) == (M.HOLD, Action.LAND)  # Hold for COM_FAIL_ACT_T first
    for _ in range(100):
        d = fs.update(0.01, True, M.HOLD, no_gcs, params)
    assert d.mode is M.LAND and d.cause == "GCS connection loss"
    d = fs.update(0.01, True, M.HOLD, hold, params)  # link back: kept until a mode change
    assert d.mode is M.LAND
    fs.user_mode_changed()
    assert fs.update(0.01, True, M.HOLD, hold, params).mode is M.HOLD
    # Without the origin the delay is skipped (Hold cannot run): Land at once.
    fs = Failsafe()
    d = fs.update(0.01, True, M.TAKEOFF, Flags(**{**LAB.__dict__, "gcs_link": False}), params)
    assert d.mode is M.LAND
    # The link is ignored while landing (failsafe.cpp: dll_loss_ignored_land) and disarmed.
    assert (
        Failsafe()
        .update(0.01, True, M.LAND, Flags(**{**LAB.__dict__, "gcs_link": False}), params)
        .action
        == Action.NONE
    )


def test_rc_loss_exceptions_and_rc_lost_at_arming():
    params = {n: s.default for n, s in AUTOPILOT_PARAMS.items()}
    params.update(NAV_RCL_ACT=3, COM_RCL_EXCEPT=4, COM_FAIL_ACT_T=0.0)
    rc = Flags(**{**LAB.__dict__, "manual_control": True, "offboard_signal": True})
    no_rc = Flags(**{**rc.__dict__, "manual_control": False})
    fs = Failsafe()
    fs.update(0.01, True, M.OFFBOARD, rc, params)  # armed with RC
    assert fs.update(0.01, True, M.OFFBOARD, no_rc, params).action == Action.NONE  # excepted
    assert fs.update(0.01, True, M.TAKEOFF, no_rc, params).mode is M.LAND  # not excepted
    fs = Failsafe()
    fs.update(0.01, True, M.TAKEOFF, no_rc, params)  # armed without RC: RC loss optional
    assert fs.update(0.01, True, M.TAKEOFF, no_rc, params).action == Action.NONE


def vision_est(params: dict):
    table = {n: s.default for n, s in AUTOPILOT_PARAMS.items()}
    table.update(params)
    return VisionEstimator(table, np.random.default_rng(0))


def test_ekf2_vision_frames_heights_interval_and_dead_reckoning():
    m = math.radians(30.0)
    p_true = np.array([2.0, 0.0, -1.0])
    p_mocap = np.array([2 * math.cos(m), -2 * math.sin(m), -1.0])  # mocap frame 30 deg from N
    # Yaw bit off, magnetometer heading: LOCAL_FRD rotated into the EKF's (north) frame.
    est = vision_est({"EKF2_EV_CTRL": 3, "EKF2_HGT_REF": 3, "EKF2_MAG_TYPE": 0})
    assert est.add_vision(0.0, p_mocap, -m, EV_FRAME_FRD, p_true, 0.0) is None
    e = est.update(0.01, p_true, np.zeros(3), 0.0)
    np.testing.assert_allclose(e.pos, p_true, atol=1e-9)
    assert e.xy_valid and e.z_valid and e.delta == 0.0
    # Yaw bit on: the vision frame is the EKF frame, its yaw the heading.
    est = vision_est({"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "EKF2_MAG_TYPE": 5})
    est.add_vision(0.0, p_mocap, -m, EV_FRAME_FRD, p_true, 0.0)
    e = est.update(0.01, p_true, np.zeros(3), 0.0)
    np.testing.assert_allclose(e.pos, p_mocap, atol=1e-9)
    assert e.yaw == pytest.approx(-m) and e.delta == pytest.approx(-m)
    # No heading source (no magnetometer, no vision yaw): never aligned, nothing fused.
    est = vision_est({"EKF2_EV_CTRL": 3, "EKF2_MAG_TYPE": 5})
    est.add_vision(0.0, p_mocap, -m, EV_FRAME_FRD, p_true, 0.0)
    assert not est.update(0.01, p_true, np.zeros(3), 0.0).xy_valid
    # Samples closer than EKF2's minimum observation interval (10 ms by default) are dropped.
    assert min_obs_interval(200.0, 10_000) == pytest.approx(0.010)
    est = vision_est({"EKF2_EV_CTRL": 11, "EKF2_MAG_TYPE": 5, "EKF2_BARO_CTRL": 0})
    kept = [est.add_vision(k * 0.004, p_true, 0.0, EV_FRAME_FRD, p_true, 0.0) for k in range(50)]
    assert kept.count(None) == 17 and est.dropped_fast == 33  # 250 Hz in, ~83 Hz kept
    # Dead reckoning after the last sample: a growing error, then invalid at EKF2_NOAID_TOUT.
    errs = [
        np.linalg.norm(est.update(t, p_true, np.zeros(3), 0.0).pos - p_true)
        for t in (0.3, 2.0, 4.9)
    ]
    assert errs[0] < 0.01 < errs[1] < errs[2]
    e = est.update(5.3, p_true, np.zeros(3), 0.0)
    assert not e.xy_valid and not e.z_valid  # and no baro to hold the height
    # Height reference: the baro (default) drifts against the truth; vision height does not.
    est = vision_est({"EKF2_EV_CTRL": 11, "EKF2_MAG_TYPE": 5, "EKF2_HGT_REF": 0})
    zs = []
    for k in range(600):
        t = k * 0.02
        est.add_vision(t, p_true, 0.0, EV_FRAME_FRD, p_true, 0.0)
        zs.append(est.update(t + 0.001, p_true, np.zeros(3), 0.0).pos[2] - p_true[2])
    assert np.ptp(zs) > 0.05  # baro height wanders by decimetres in 12 s
    assert np.std(zs[-100:]) < np.ptp(zs)


def test_land_detector_timing_and_auto_disarm():
    ld, ad = LandDetector(), AutoDisarm()
    params = {"LNDMC_TRIG_TIME": 1.0, "COM_DISARM_LAND": 2.0, "COM_DISARM_PRFLT": 10.0}
    ad.on_arm(0.0)
    assert ld.update(0.0, True, True, False, 0.0, params)  # still landed after arming
    assert ad.update(9.9, True, params) is None
    assert ad.update(10.0, True, params) == "auto preflight disarming"
    ad.on_arm(20.0)
    assert not ld.update(21.0, True, False, False, -1.0, params)  # lift-off: at once
    assert ad.update(21.0, False, params) is None
    t_touch = 30.0
    for k in range(200):
        t = t_touch + k * 0.01
        landed = ld.update(t, True, True, True, 0.05, params)
        if landed:
            break
    assert t - t_touch == pytest.approx(1.0, abs=0.011)  # LNDMC_TRIG_TIME
    assert ad.update(t, True, params) is None
    assert ad.update(t + 2.0, True, params) == "landing"  # COM_DISARM_LAND


def test_profiles_and_reboot_required():
    fresh, lab = ParamTable("fresh"), ParamTable("lab")
    assert fresh["EKF2_EV_CTRL"] == 0 and fresh["EKF2_HGT_REF"] == 1
    assert all(lab[n] == v for n, v in LAB_PROFILE.items())
    assert lab.set("EKF2_HGT_REF", 0)  # reboot_required: stored, not yet used
    assert lab.stored("EKF2_HGT_REF") == 0 and lab["EKF2_HGT_REF"] == 3
    assert not lab.set("NAV_DLL_ACT", 1) and lab["NAV_DLL_ACT"] == 1  # applies at once
    assert lab.pending() == ["EKF2_HGT_REF"]
    lab.reboot()
    assert lab["EKF2_HGT_REF"] == 0 and not lab.pending()
    for name, value in (("EKF2_MAG_TYPE", 3), ("COM_OBL_RC_ACT", 8), ("EKF2_NOAID_TOUT", 1.5)):
        with pytest.raises(ValueError, match=name):
            lab.set(name, value)
    with pytest.raises(ValueError, match="profile"):
        ParamTable("factory")


class Plant:
    """The autopilot over the real simulator, stepped faster than real time, with vision."""

    def __init__(self, profile="lab", params=None, seed=3):
        self.sim = Simulator(SimConfig.from_dict({"params": {"MIS_TAKEOFF_ALT": 2.0}}), seed=seed)
        self.ap = Autopilot(self.sim, ParamTable(profile, params), seed=seed)
        self.ap.links = Links(rc=False, gcs=True)
        self.cm = self.ap.commander

    def run(self, seconds: float, vision=True, setpoint=None) -> None:
        for k in range(round(seconds / self.sim.dt)):
            st = self.sim.state
            if vision and k % 5 == 0:
                self.ap.add_vision(st.t, st.pos, yaw_of(st.q), EV_FRAME_NED)
            if setpoint is not None:
                sp = Setpoint(st.t, np.array(setpoint, float), None, None, 0.0)
                self.cm.on_setpoint(sp)
            self.ap.step()


def test_commander_flies_px4s_sequence_in_the_lab():
    p = Plant()
    p.run(0.5)
    assert p.cm.user_mode is M.HOLD  # boots in Hold
    result, text = p.cm.cmd_arm(True, False)
    assert result == TEMPORARILY_REJECTED and "global position" in text
    assert p.cm.arm_events[-1] == ("check_modes_global_pos", "No valid global position estimate")
    assert p.cm.set_origin(47.4, 8.5, 488.0)
    p.run(0.1)
    assert p.cm.cmd_arm(True, False)[0] == ACCEPTED
    assert p.cm.landed_state == LANDED_ON_GROUND
    assert p.cm.cmd_takeoff()[0] == ACCEPTED
    p.run(4.0)
    assert p.cm.mode is M.HOLD and p.cm.landed_state == LANDED_IN_AIR
    assert -1.45 < p.sim.state.pos[2] < -1.15  # held where NAV_MC_ALT_RAD (0.8 m) ended it
    assert p.cm.cmd_arm(False, False)[0] == TEMPORARILY_REJECTED  # not landed
    assert p.cm.cmd_set_mode(M.OFFBOARD)[0] == TEMPORARILY_REJECTED  # no offboard signal
    p.run(0.1, setpoint=(0.5, 0.0, -1.0))
    assert p.cm.cmd_set_mode(M.OFFBOARD)[0] == ACCEPTED
    p.run(3.0, setpoint=(0.5, 0.0, -1.0))
    assert p.sim.state.pos[0] == pytest.approx(0.5, abs=0.1)
    p.run(1.2)  # setpoints stop: COM_OF_LOSS_T = 1 s -> COM_OBL_RC_ACT = Hold
    assert p.cm.mode is M.HOLD and p.cm.user_mode is M.OFFBOARD
    assert (2, "Failsafe activated") in p.cm.notices
    assert p.cm.cmd_land()[0] == ACCEPTED
    p.run(5.0)
    assert not p.cm.armed and p.cm.user_mode is M.OFFBOARD  # back to the last armable mode
    assert p.sim.state.pos[0] == pytest.approx(0.5, abs=0.15)  # landed where it held
    assert (6, "Disarmed by landing") in p.cm.notices


def test_position_target_is_the_offboard_setpoint_then_the_new_modes():
    """POSITION_TARGET_LOCAL_NED (streams/POSITION_TARGET_LOCAL_NED.hpp) reports the position
    controller's input: the GCS's setpoint in Offboard, Hold's latched point after it."""
    from pymavlink.dialects.v20 import common as mavlink

    from tools.mockpx4.messages import Messages

    p = Plant()
    msgs = Messages(mavlink.MAVLink(None, srcSystem=1, srcComponent=1), p.ap, lambda: 0)
    assert msgs.position_target_local_ned() is None  # disarmed: no controller output
    p.cm.set_origin(47.4, 8.5, 488.0)
    p.run(0.5)
    p.cm.cmd_arm(True, False)
    p.cm.cmd_takeoff()
    p.run(4.0)
    p.run(0.1, setpoint=(0.5, 0.25, -1.0))
    assert p.cm.cmd_set_mode(M.OFFBOARD)[0] == ACCEPTED
    p.run(1.0, setpoint=(0.5, 0.25, -1.0))
    m = msgs.position_target_local_ned()
    assert (m.x, m.y, m.z) == (0.5, 0.25, -1.0)
    assert m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and not m.type_mask & 0b111
    at_switch = p.ap.est.pos.copy()  # still on its way to the setpoint
    p.cm.cmd_set_mode(M.HOLD)
    p.run(0.5)
    m = msgs.position_target_local_ned()
    held = np.array([m.x, m.y, m.z])
    assert np.all(np.isfinite(held)) and not np.allclose(held, (0.5, 0.25, -1.0), atol=1e-3)
    assert np.linalg.norm(held - at_switch) < 0.05  # the point where Hold began
    p.cm.cmd_land()
    p.run(0.2)
    m = msgs.position_target_local_ned()
    assert m.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE and m.vz > 0  # descending
