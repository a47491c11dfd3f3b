"""Fast checks of mockpx4's pieces: fault grammar, parameter encoding, modes, mocap payload,
setpoint masks, configuration errors, scheduler, battery, the nsh shell (the PX4 logic:
test_px4_logic.py)."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from tools.mockpx4.battery import Battery
from tools.mockpx4.cli import main as cli_main
from tools.mockpx4.commander import parse_setpoint
from tools.mockpx4.config import parse_config
from tools.mockpx4.faults import Clear, FaultError, FaultSet, parse_control, parse_fault
from tools.mockpx4.mocap import control_key, decode_pose_stamped, encode_pose_stamped
from tools.mockpx4.modes import FlightMode, base_mode
from tools.mockpx4.params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    ParamStore,
    decode_value,
    encode_value,
)
from tools.mockpx4.shell import PROMPT, MavlinkShell
from tools.mockpx4.telemetry import Scheduler, telemetry_rates
from tools.mockpx4.uorb import Topics
from tools.sim import PX4_PARAMS, SimConfig, Simulator


def test_fault_grammar():
    f = parse_fault("mocap_dropout:at=5,duration=2")
    assert (f.name, f.at, f.duration) == ("mocap_dropout", 5.0, 2.0)
    assert not f.active(4.99) and f.active(5.0) and f.active(6.99) and not f.active(7.0)
    g = parse_fault("wind_gust:n=2,e=-1")
    assert g.values == {"n": 2.0, "e": -1.0, "d": 0.0} and math.isinf(g.duration)
    assert parse_fault("battery_low").values == {"level": 0.15}
    for bad, word in [
        ("nonsense", "unknown fault"),
        ("mocap_dropout:speed=3", "speed"),
        ("wind_gust:n", "KEY=VALUE"),
        ("wind_gust:n=fast", "'n'"),
        ("mocap_dropout:duration=0", "duration"),
        ("battery_low:level=2", "level"),
    ]:
        with pytest.raises(FaultError, match=word):
            parse_fault(bad)


def test_control_commands_and_fault_set():
    f = parse_control(b'{"fault": "mocap_dropout", "duration": 2.0}', now=10.0)
    assert (f.at, f.duration) == (10.0, 2.0)
    assert parse_control('{"fault": "clear"}', now=1.0) == Clear(None)
    assert parse_control('{"fault": "clear", "name": "wind_gust"}', now=1.0) == Clear("wind_gust")
    for bad in (
        b"not json",
        b"[1]",
        b'{"fault": 3}',
        b'{"fault": "deny_offboard", "x": 1}',
        b'{"fault": "clear", "name": "nope"}',
    ):
        with pytest.raises(FaultError):
            parse_control(bad, now=0.0)
    fs = FaultSet([parse_fault("deny_offboard:at=1")])
    fs.add(f)
    assert fs.active("deny_offboard", 0.5) is None and fs.active("deny_offboard", 1.5)
    assert fs.active("mocap_dropout", 11.0) is f
    fs.clear(11.0, "mocap_dropout")
    assert fs.active("mocap_dropout", 11.5) is None and fs.active("deny_offboard", 11.5)
    fs.clear(11.0)
    assert fs.active("deny_offboard", 12.0) is None


def test_param_encoding_and_store():
    raw = encode_value(11, MAV_PARAM_TYPE_INT32)
    assert struct.pack("<f", raw) == struct.pack("<i", 11)  # bytewise, as PX4
    assert decode_value(raw, MAV_PARAM_TYPE_INT32) == 11.0
    assert encode_value(1.5, MAV_PARAM_TYPE_REAL32) == 1.5
    sim = Simulator(SimConfig.from_dict({}), seed=0)
    store = ParamStore(PX4_PARAMS, lambda n: sim.params[n], sim.set_param)
    assert set(store.names) == set(PX4_PARAMS)  # the autopilot table: test_px4_logic.py
    pv, _ = store.handle_set("MIS_TAKEOFF_ALT", 1.25, MAV_PARAM_TYPE_REAL32)
    assert pv.value == 1.25 and sim.params["MIS_TAKEOFF_ALT"] == 1.25
    pv, text = store.handle_set("MIS_TAKEOFF_ALT", 500.0, MAV_PARAM_TYPE_REAL32)
    assert pv.value == 1.25 and "rejected" in text  # old value kept and echoed
    pv, _ = store.handle_set("EKF2_EV_CTRL", encode_value(3, 6), MAV_PARAM_TYPE_INT32)
    assert pv.value == 3.0 and pv.ptype == MAV_PARAM_TYPE_INT32
    pv, text = store.handle_set("EKF2_EV_CTRL", 2.5, MAV_PARAM_TYPE_REAL32)  # wrong type
    assert pv is None and "mismatch" in text  # mavlink_parameters.cpp: ignored, no echo
    assert store.handle_set("NO_SUCH_PARAM", 1.0, 9)[0] is None
    assert store.by_index(store.value("MPC_XY_P").index).name == "MPC_XY_P"
    assert store.by_index(len(store.names)) is None


def test_px4_modes():
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert FlightMode.LAND.custom_mode == (4 << 16) | (6 << 24)
    assert FlightMode.DESCEND.custom_mode == FlightMode.LAND.custom_mode  # as PX4 shows it
    assert FlightMode.TAKEOFF.custom_mode == (4 << 16) | (2 << 24)
    assert FlightMode.from_main_sub(4, 3) is FlightMode.HOLD
    assert FlightMode.from_main_sub(6, 0) is FlightMode.OFFBOARD
    assert FlightMode.from_main_sub(1, 0) is FlightMode.MANUAL
    assert FlightMode.from_main_sub(4, 0) is FlightMode.MISSION  # AUTO without sub: Mission
    assert FlightMode.from_main_sub(4, 9) is None and FlightMode.from_main_sub(9, 0) is None
    assert FlightMode.from_custom_mode(FlightMode.LAND.custom_mode) is FlightMode.LAND
    assert FlightMode.HOLD.px4_name == "Hold" and FlightMode.RTL.px4_name == "Return"
    assert base_mode(True) == 129 and base_mode(False) == 1


def test_pose_stamped_payload():
    payload = encode_pose_stamped(12.25, np.array([1.0, 2.0, 3.0]), np.array([1.0, 0, 0, 0]))
    assert payload[:4] == b"\x00\x01\x00\x00"  # CDR little endian header
    t, p, q, frame = decode_pose_stamped(payload)
    assert t == pytest.approx(12.25) and frame == "world"
    np.testing.assert_allclose(p, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(q, [1.0, 0, 0, 0])
    assert control_key("mocap/vehicle/pose") == "mocap/vehicle/control"
    assert control_key("pose") == "control"


def _sp(mask, x=1.0, y=2.0, z=-3.0, vx=0.1, vy=0.2, vz=0.3, ax=0.0, ay=0.0, az=0.0, yaw=0.5):
    return SimpleNamespace(
        type_mask=mask, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz, afx=ax, afy=ay, afz=az, yaw=yaw
    )


def test_setpoint_type_masks():
    sp = parse_setpoint(0.0, _sp(0x9F8))  # position + yaw (MAVSDK set_position_ned)
    np.testing.assert_allclose(sp.pos, [1, 2, -3])
    assert sp.vel is None and sp.acc is None and sp.yaw == 0.5
    sp = parse_setpoint(0.0, _sp(0x9C0))  # position + velocity
    np.testing.assert_allclose(sp.vel, [0.1, 0.2, 0.3])
    assert sp.acc is None
    sp = parse_setpoint(0.0, _sp(0x9C0 & ~0x1C0))  # + acceleration feed-forward
    assert sp.acc is not None
    sp = parse_setpoint(0.0, _sp(0x9C7))  # velocity only
    assert sp.pos is None and sp.vel is not None
    sp = parse_setpoint(0.0, _sp(0x9F8, z=math.nan, yaw=math.nan))  # NaN fields ignored
    assert math.isnan(sp.pos[2]) and sp.yaw is None
    assert parse_setpoint(0.0, _sp(0xFFF)) is None


def test_config_tables_and_errors(tmp_path):
    cfg = parse_config(
        {
            "params": {"MIS_TAKEOFF_ALT": 1.0, "NAV_DLL_ACT": 3, "EKF2_EV_CTRL": 3},
            "telemetry": {"LOCAL_POSITION_NED": 100},
            "wind": {"steady": [1, 0, 0]},
        }
    )
    assert cfg.telemetry["LOCAL_POSITION_NED"] == 100.0
    assert cfg.sim.params["MIS_TAKEOFF_ALT"] == 1.0  # controller/navigator: the simulator
    assert cfg.autopilot_params == {"NAV_DLL_ACT": 3.0, "EKF2_EV_CTRL": 3.0}  # the autopilot
    for bad, word in [
        ({"nope": {}}, "nope"),
        ({"telemetry": {"FOO": 1}}, "FOO"),
        ({"telemetry": {"HEARTBEAT": -1}}, "HEARTBEAT"),
        ({"commander": {"x": 1}}, "commander"),  # the old invented timings are PX4 params now
        ({"params": {"MPC_XY_P": 99}}, "MPC_XY_P"),
        ({"params": {"NAV_DLL_ACT": 4}}, "NAV_DLL_ACT.*not one of"),
        ({"params": {"EKF2_EV_CTRL": 16}}, "EKF2_EV_CTRL.*maximum"),
    ]:
        with pytest.raises(ValueError, match=word):
            parse_config(bad)
    assert telemetry_rates({})["HEARTBEAT"] == 1.0
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\n")
    assert cli_main(["--config", str(bad)]) == 2
    assert cli_main(["--mavlink-out", "nohostport"]) == 2
    assert cli_main(["--fault", "bogus"]) == 2
    assert cli_main(["--mocap-rate", "0"]) == 2
    assert cli_main(["--yaw0", "nan"]) == 2
    assert cli_main(["--mocap-yaw", "400"]) == 2
    with pytest.raises(SystemExit):
        cli_main(["--profile", "factory"])
    with pytest.raises(SystemExit):
        cli_main(["--rc", "--no-rc"])


def test_scheduler_deadlines_do_not_drift():
    sched = Scheduler()
    sched.add("X", 32, 50.0, lambda: "x", now=0.0)
    sent = [t for t in np.arange(0.0, 1.0, 0.001) if sched.due(float(t))]
    assert len(sent) == 50
    np.testing.assert_allclose(np.diff(sent), 0.02, atol=1.1e-3)
    assert sched.set_message_interval(32, 10_000, now=1.0)
    assert sched.streams[32].interval == pytest.approx(0.01)
    assert sched.set_message_interval(32, -1, now=1.0) and math.isinf(sched.next_deadline())
    assert sched.set_message_interval(32, 0, now=1.0)
    assert sched.streams[32].interval == pytest.approx(0.02)
    assert not sched.set_message_interval(999, 0, now=1.0)


def test_battery_drains_faster_in_flight():
    idle, flying = Battery(), Battery()
    for _ in range(600):
        idle.step(0.1, armed=False, thrust_ratio=0.0)
        flying.step(0.1, armed=True, thrust_ratio=1.0)
    assert 0.0 < flying.remaining < idle.remaining < 1.0
    assert flying.voltage < idle.voltage
    flying.override = 0.1
    assert flying.remaining == 0.1


def test_nsh_line_editing_and_interactive_uorb_top():
    """`uorb top` redraws every 1.4 s with the rate over the interval and quits on a key (which
    it consumes); the line typed after it is then read, echoed (backspace edits) and run."""
    topics = Topics()
    sh = MavlinkShell(topics, now=0.0)
    sh.write(b"uorb top vehicle_att\n")
    sh.tick(0.0)
    assert sh.read(1000).decode().endswith(PROMPT + "uorb top vehicle_att\n\033[2J\n")
    for _ in range(14):  # 10 Hz for 1.4 s
        topics.publish("vehicle_attitude")
    sh.tick(1.0)
    assert sh.available() == 0  # not due yet
    sh.tick(1.4)
    table = sh.read(1000).decode()
    assert table.startswith("\033[H") and table.endswith("\033[0J")
    row = [ln for ln in table.split("\033[K") if ln.startswith("vehicle_attitude")]
    assert row and row[0].split()[3] == "10", table
    sh.write(b"qfoi\x7fo\n")
    sh.tick(1.5)
    assert sh.read(1000).decode() == PROMPT + "foi\b \bo\nnsh: foo: command not found\n" + PROMPT
