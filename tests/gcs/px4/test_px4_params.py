"""The GCS's PX4 knowledge without a vehicle: the parameter table against PX4's defaults and a
configured vehicle, what setup writes, backups, the policy table and the attitude maths."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs.engine.safety.policy import RULES, Action, Cause
from gcs.px4 import params
from gcs.px4.gaps import attitude_gap_deg, yaw_deg
from gcs.px4.setup import read_backup, write_backup

# PX4 defaults: main (params_*.yaml, commander_params.c, system_params.c) and release/1.14
# (ekf2_params.c: EKF2_EV_CTRL 15)
FRESH = {
    "EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 1, "EKF2_GPS_CTRL": 7, "EKF2_BARO_CTRL": 1,
    "EKF2_MAG_TYPE": 0, "SYS_HAS_MAG": 1, "SYS_HAS_GPS": 1, "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 0, "NAV_DLL_ACT": 0, "COM_RCL_EXCEPT": 0, "COM_ARM_WO_GPS": 1,
    "EKF2_EV_DELAY": 0.0, "EKF2_EVP_NOISE": 0.1, "EKF2_RNG_CTRL": 1,
}  # fmt: skip
FRESH_114 = {**FRESH, "EKF2_EV_CTRL": 15}
LAB = {**FRESH, **params.changes(FRESH)}


def test_px4_defaults_are_not_ready_and_name_what_is_wrong():
    rows = {r.name: r for r in params.evaluate(FRESH)}
    wrong = {n for n, r in rows.items() if r.status == "wrong"}
    assert wrong == {
        "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_GPS_CTRL", "SYS_HAS_MAG", "COM_OBL_RC_ACT",
        "NAV_DLL_ACT", "COM_RCL_EXCEPT",
    }  # fmt: skip
    advised = {n for n, r in rows.items() if r.status == "advice"}
    assert advised == {"EKF2_MAG_TYPE", "SYS_HAS_GPS", "EKF2_EVP_NOISE", "EKF2_RNG_CTRL"}
    ok = ("COM_OF_LOSS_T", "COM_ARM_WO_GPS", "EKF2_BARO_CTRL")
    assert all(rows[n].status == "ok" for n in ok)
    # 1.14 fuses all of vision by default
    rows = {r.name: r for r in params.evaluate(FRESH_114)}
    assert rows["EKF2_EV_CTRL"].status == "ok"


def test_setup_writes_the_lab_values_and_then_nothing():
    ch = params.changes(FRESH)
    assert ch["EKF2_EV_CTRL"] == 11 and ch["EKF2_HGT_REF"] == 3 and ch["EKF2_MAG_TYPE"] == 5
    assert ch["SYS_HAS_MAG"] == 0 and ch["SYS_HAS_GPS"] == 0
    assert ch["EKF2_EVP_NOISE"] == 0.02 and ch["EKF2_RNG_CTRL"] == 0
    assert ch["COM_OBL_RC_ACT"] == 5 and ch["NAV_DLL_ACT"] == 3 and ch["COM_RCL_EXCEPT"] == 4
    assert "EKF2_BARO_CTRL" not in ch  # the default keeps the barometer for height fallback
    assert "EKF2_EV_CTRL" not in params.changes(FRESH_114)
    assert all(isinstance(v, int) for k, v in ch.items() if params.kind_of(k) is int)
    assert params.needs_reboot(ch)  # EKF2_HGT_REF, SYS_HAS_MAG, ... are reboot_required
    assert params.needs_reboot(["SYS_HAS_MAG"]) and params.needs_reboot(["SYS_HAS_GPS"])
    assert not params.needs_reboot(["COM_OBL_RC_ACT", "NAV_DLL_ACT", "EKF2_BARO_CTRL"])
    assert all(r.status == "ok" for r in params.evaluate(LAB))
    assert params.changes(LAB) == {}
    # 15 (velocity fusion too) is as good as 11; other bits of COM_RCL_EXCEPT are kept
    assert params.changes({**LAB, "EKF2_EV_CTRL": 15, "COM_RCL_EXCEPT": 7}) == {}
    assert params.changes({**LAB, "EKF2_EV_CTRL": 3}) == {"EKF2_EV_CTRL": 11}


def test_a_barometer_switched_off_blocks():
    """With EKF2_BARO_CTRL 0 nothing holds the height once mocap is lost: PX4 cannot Land or
    Descend and terminates the flight."""
    rows = {r.name: r for r in params.evaluate({**LAB, "EKF2_BARO_CTRL": 0})}
    assert rows["EKF2_BARO_CTRL"].status == "wrong"
    assert params.changes({**LAB, "EKF2_BARO_CTRL": 0}) == {"EKF2_BARO_CTRL": 1}


def test_hold_is_advised_against_without_a_global_position():
    rows = {r.name: r for r in params.evaluate(LAB, global_position=False)}
    assert rows["COM_OBL_RC_ACT"].status == "advice"  # Hold: falls back to Return, Land
    assert "Land" in rows["COM_OBL_RC_ACT"].why
    assert rows["NAV_DLL_ACT"].status == "ok"  # Land
    land = {**LAB, "COM_OBL_RC_ACT": 4, "NAV_DLL_ACT": 1}
    rows = {r.name: r for r in params.evaluate(land, global_position=False)}
    assert rows["COM_OBL_RC_ACT"].status == "ok" and rows["NAV_DLL_ACT"].status == "advice"
    assert all(r.status == "ok" for r in params.evaluate(land, global_position=True))


def test_ev_delay_follows_the_measured_latency():
    assert params.changes(LAB, latency_ms=42.4) == {"EKF2_EV_DELAY": 42.0}
    assert params.changes({**LAB, "EKF2_EV_DELAY": 35.0}, latency_ms=42.4) == {}
    row = next(r for r in params.evaluate(LAB, latency_ms=80.0) if r.name == "EKF2_EV_DELAY")
    assert row.status == "advice" and "80 ms" in row.required
    # within PX4's declared 0-300 ms (PX4 accepts any value on PARAM_SET)
    assert params.changes(LAB, latency_ms=450.0) == {"EKF2_EV_DELAY": 300.0}


def test_ev_delay_is_zero_with_capture_timestamps():
    """With the capture time in ODOMETRY PX4 dates the pose itself: EKF2_EV_DELAY ~ 0."""
    cap = {"timestamp": "capture"}
    assert params.changes(LAB, latency_ms=42.4, **cap) == {}
    assert params.changes(LAB, **cap) == {}
    set_ = {**LAB, "EKF2_EV_DELAY": 40.0}
    assert params.changes(set_, latency_ms=42.4, **cap) == {"EKF2_EV_DELAY": 0.0}
    row = next(r for r in params.evaluate(set_, 42.4, **cap) if r.name == "EKF2_EV_DELAY")
    assert row.status == "advice" and "capture" in row.required
    row = next(r for r in params.evaluate(LAB, 42.4, **cap) if r.name == "EKF2_EV_DELAY")
    assert row.status == "ok"


def test_unreadable_parameters_block(tmp_path):
    rows = {r.name: r.status for r in params.evaluate({**LAB, "EKF2_EV_CTRL": None})}
    assert rows["EKF2_EV_CTRL"] == "unreadable"
    # an advised one the autopilot does not have is not written (setup would fail on it)
    assert "SYS_HAS_GPS" not in params.changes({**LAB, "SYS_HAS_GPS": None})
    assert params.changes({**LAB, "SYS_HAS_MAG": None}) == {"SYS_HAS_MAG": 0}


def test_backup_round_trip_and_bad_files(tmp_path):
    path = tmp_path / "b.json"
    write_backup(path, {"EKF2_EV_CTRL": 0, "COM_OF_LOSS_T": 1.0, "NAV_DLL_ACT": None})
    back = read_backup(path)
    assert back == {"EKF2_EV_CTRL": 0, "COM_OF_LOSS_T": 1.0}
    assert isinstance(back["EKF2_EV_CTRL"], int) and isinstance(back["COM_OF_LOSS_T"], float)
    doc = json.loads(path.read_text())
    doc["params"]["EKF2_EV_CTRL"]["value"] = "zero"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="EKF2_EV_CTRL"):
        read_backup(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not a parameter backup"):
        read_backup(path)


@pytest.mark.parametrize(
    ("cause", "action", "retry"),
    [
        (Cause.MOCAP, Action.LAND, True),
        (Cause.LINK, Action.WAIT_LINK, True),
        (Cause.PILOT, Action.HAND_OVER, False),
        (Cause.MODE_UNCONFIRMED, Action.LAND, False),
        (Cause.DEVIATION, Action.RETURN, True),
        (Cause.ESTIMATE, Action.LAND, False),
        (Cause.POSITION, Action.LAND, False),
        (Cause.GATE, Action.RETURN, False),
        (Cause.OPERATOR, Action.STOP, False),
    ],
)
def test_policy_table(cause, action, retry):
    assert (RULES[cause].action, RULES[cause].retry) == (action, retry)


def test_attitude_gap_and_yaw():
    def q_yaw(deg):
        h = math.radians(deg) / 2
        return (math.cos(h), 0.0, 0.0, math.sin(h))

    assert yaw_deg(q_yaw(30.0)) == pytest.approx(30.0)
    assert yaw_deg(q_yaw(-135.0)) == pytest.approx(-135.0)
    assert attitude_gap_deg(q_yaw(10.0), q_yaw(100.0)) == pytest.approx(90.0)
    assert attitude_gap_deg(q_yaw(170.0), q_yaw(-170.0)) == pytest.approx(20.0)
    assert attitude_gap_deg(q_yaw(5.0), np.negative(q_yaw(5.0))) == pytest.approx(0.0, abs=1e-6)
    assert math.isnan(attitude_gap_deg(q_yaw(0.0), (math.nan,) * 4))


def _q_yaw(deg):
    h = math.radians(deg) / 2
    return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


class _Mocap:
    """The two things the monitor reads of a `gcs.mocap.client.MocapClient`."""

    def __init__(self, sample, t):
        self.latest, self._t = sample, t

    def age_s(self, now):
        return now - self._t


class _Vehicle:
    def __init__(self, status):
        self.status = status


def test_flight_monitor_names_the_cause():
    from dataclasses import replace

    from gcs.engine.safety.monitor import FlightMonitor
    from gcs.link.vehicle import VehicleStatus
    from gcs.mocap.client import MocapSample
    from mission.config import load_config

    cfg = load_config()
    sample = MocapSample(t=0.0, pos=np.array([1.0, 0.0, -1.5]), q=_q_yaw(20.0))
    ok = VehicleStatus(connected=True, landed_state="IN_AIR", position=(1.02, 0.0, -1.5),
                       attitude=tuple(_q_yaw(22.0)))  # fmt: skip

    def check(mon, status, now, mocap_age=0.01, telemetry_age=0.02):
        status = replace(status, t_position=now - telemetry_age, t_attitude=now - telemetry_age)
        return mon.problem(_Vehicle(status), _Mocap(sample, now - mocap_age), now)

    mon = FlightMonitor(cfg)
    assert check(mon, ok, 100.0) is None
    # a gap counts only once it persists (GAP_PERSIST_S)
    far = replace(ok, position=(1.6, 0.0, -1.5))
    assert check(mon, far, 100.0) is None
    why = check(mon, far, 100.35)
    assert why.cause is Cause.ESTIMATE
    assert why.detail.startswith("estimate gap") and "0.60 m" in why.detail, why
    mon.reset()
    turned = replace(ok, attitude=tuple(_q_yaw(60.0)))
    assert check(mon, turned, 100.0) is None
    assert check(mon, turned, 100.35).detail.startswith("attitude gap")
    assert check(mon, turned, 100.35).cause is Cause.ESTIMATE
    # PX4 stopped sending its position but still its attitude: the position is lost
    stale = VehicleStatus(**{**ok.__dict__, "t_position": 98.5, "t_attitude": 99.99})
    lost = mon.problem(_Vehicle(stale), _Mocap(sample, 99.99), 100.0)
    assert lost.detail.startswith("position lost") and lost.cause is Cause.POSITION
    # both streams stopped together, the attitude's last sample a little later: not yet the
    # position alone, and the link once nothing came for HEARTBEAT_GAP_S
    stalling = VehicleStatus(**{**ok.__dict__, "t_position": 98.95, "t_attitude": 99.05})
    assert mon.problem(_Vehicle(stalling), _Mocap(sample, 99.99), 100.0) is None
    link = mon.problem(_Vehicle(stalling), _Mocap(sample, 99.99), 100.1)
    assert link.detail.startswith("link lost") and link.cause is Cause.LINK
    # nothing at all for over a second: the link
    assert check(mon, ok, 100.0, telemetry_age=1.5).detail.startswith("link lost")
    assert check(mon, ok, 100.0, mocap_age=0.5).detail.startswith("mocap lost")
    assert check(mon, ok, 100.0, mocap_age=0.5).cause is Cause.MOCAP
