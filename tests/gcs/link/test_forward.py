"""Other ground stations alongside the GCS (`vehicle.forward`, gcs.link.relay): the allow-list
of what a station may send the vehicle (fast), the relay inside the sender lock on real UDP
sockets (fast), and a pymavlink "QGroundControl" beside `gcs fly --sim` (slow): it sees the
vehicle's telemetry at the rates the GCS asked for, its reads are answered, its commands are
dropped, reported, and change nothing."""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest
from fly_helpers import only_session, read_summary, run_gcs_async, set_args, short_overrides

from gcs.link.lock import SenderLock
from gcs.link.relay import READS, allowed, message_name

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

QGC = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # QGroundControl's ids
OFFBOARD, POSCTL = 6 << 16, 3 << 16  # PX4 custom modes (px4_custom_mode.h)


def encoded(msg) -> tuple[int, bytes]:
    """(message id, payload as sent: MAVLink 2 truncates trailing zeros) of `msg`."""
    frame = msg.pack(QGC)
    return msg.id, frame[10 : 10 + frame[1]]


def command(cmd: int, *params: float):
    p = [*params, *[0.0] * (7 - len(params))]
    return QGC.command_long_encode(1, 1, cmd, 0, *p)


READ_MESSAGES = [
    QGC.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0),
    QGC.param_request_read_encode(1, 1, b"NAV_DLL_ACT", -1),
    QGC.param_request_list_encode(1, 1),
    QGC.mission_request_list_encode(1, 1, 0),
    QGC.mission_request_int_encode(1, 1, 0, 0),
    QGC.mission_request_encode(1, 1, 0, 0),
    QGC.mission_ack_encode(1, 1, 0, 0),
    command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
]
COMMANDS = [
    command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
    command(mavlink.MAV_CMD_DO_SET_MODE, 1.0, 3.0),
    command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32.0, 1e6),
    QGC.command_int_encode(1, 1, 0, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    QGC.set_mode_encode(1, 1, 3 << 16),
    QGC.param_set_encode(1, 1, b"NAV_DLL_ACT", 0.0, mavlink.MAV_PARAM_TYPE_INT32),
    QGC.mission_count_encode(1, 1, 1, 0),
    QGC.mission_item_int_encode(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0),
    QGC.mission_clear_all_encode(1, 1, 0),
    QGC.set_position_target_local_ned_encode(0, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    QGC.manual_control_encode(1, 0, 0, 500, 0, 0),
    QGC.request_data_stream_encode(1, 1, 0, 10, 1),
    QGC.file_transfer_protocol_encode(0, 1, 1, [0, 0, 0, 4, *[0] * 247]),  # OpenFileRO
    QGC.timesync_encode(0, 123),
    QGC.system_time_encode(1, 0),
    QGC.log_request_list_encode(1, 1, 0, 0xFFFF),
    QGC.log_erase_encode(1, 1),
    QGC.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0),
]


def test_only_reads_pass_from_a_station_by_default() -> None:
    t0 = time.perf_counter()
    for msg in READ_MESSAGES:
        assert allowed(*encoded(msg)), msg.get_type()
    for msg in COMMANDS:
        assert not allowed(*encoded(msg)), msg.get_type()
    assert time.perf_counter() - t0 < 0.05
    assert set(READS) == {0, 20, 21, 40, 43, 47, 51}  # an allow-list: nothing else
    mode = encoded(COMMANDS[1])
    assert message_name(*mode) == "COMMAND_LONG MAV_CMD_DO_SET_MODE"
    assert message_name(*encoded(COMMANDS[5])) == "PARAM_SET"


def udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    return s


def recv_types(sock: socket.socket, wait_s: float) -> list[str]:
    """The message types of every frame `sock` receives within `wait_s` [s]."""
    return [m.get_type() for m in recv_frames(sock, wait_s)]


def test_the_lock_relays_the_autopilot_to_a_station_and_only_its_reads_back() -> None:
    vehicle_port = udp()  # the address the autopilot sends to, freed for the lock
    port = vehicle_port.getsockname()[1]
    vehicle_port.close()
    station = udp()  # a QGroundControl listening (udpin), as on 14550
    drops: list[str] = []
    from gcs.link.relay import StationRelay

    relay = StationRelay([f"udpout://127.0.0.1:{station.getsockname()[1]}"], on_drop=drops.append)
    lock = SenderLock(f"udpin://127.0.0.1:{port}", relay=relay)
    host, _, inner_port = lock.start().split("://")[1].rpartition(":")
    mavsdk, autopilot = udp(), udp()
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        hb_gcs = gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0).pack(gcs)
        mavsdk.sendto(hb_gcs, (host, int(inner_port)))
        beat = ap.heartbeat_encode(2, 12, 0, OFFBOARD, 4).pack(ap)
        autopilot.sendto(beat + ap.attitude_quaternion_encode(0, 1, 0, 0, 0, 0, 0, 0).pack(ap),
                         ("127.0.0.1", port))  # fmt: skip
        assert recv_types(station, 0.5) == ["HEARTBEAT", "ATTITUDE_QUATERNION"]
        assert recv_types(mavsdk, 0.2) == ["HEARTBEAT", "ATTITUDE_QUATERNION"]
        relay_addr = (host, int(inner_port))
        read = QGC.param_request_read_encode(1, 1, b"NAV_DLL_ACT", -1).pack(QGC)
        arm = command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).pack(QGC)
        forged = ap.heartbeat_encode(2, 12, 0, POSCTL, 4).pack(ap)  # claims the autopilot
        selfish = gcs.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs)
        for data in (read + arm, forged, selfish, arm):
            station.sendto(data, relay.stations[0].link.sock.getsockname())
        assert recv_types(autopilot, 0.5) == ["PARAM_REQUEST_READ"]  # reads only, to it only
        assert recv_types(mavsdk, 0.2) == []  # a station never speaks to MAVSDK
        st = relay.stations[0]
        assert st.dropped == {"COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM": 2}
        assert st.impostors == 2 and st.passed == 1
        assert any("sent COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM: dropped" in d for d in drops)
        assert sum("COMPONENT_ARM_DISARM" in d for d in drops) == 1  # reported once per REPORT_S
        assert any("claims the autopilot's system 1" in d for d in drops)
        assert "x2" in relay.summary()
        assert relay_addr == (host, int(inner_port))
    finally:
        lock.close()
        for s in (station, mavsdk, autopilot):
            s.close()


class Station(threading.Thread):
    """A pymavlink "QGroundControl" listening on `port` (udpin, as QGroundControl on 14550):
    keeps (t monotonic [s], message) of everything it hears; once the vehicle speaks it reads a
    parameter, asks it to arm while disarmed and to go to Position mode in Offboard."""

    def __init__(self, port: int, param: str) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.param, self.heard, self.sent = param, [], {}
        self.stop = threading.Event()

    def run(self) -> None:
        mav = self.conn.mav
        while not self.stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            now = time.monotonic()
            self.heard.append((now, msg))
            if msg.get_type() != "HEARTBEAT" or msg.get_srcSystem() != 1:
                continue
            if "param" not in self.sent:
                self.sent["param"] = now
                mav.param_request_read_send(1, 1, self.param.encode(), -1)
                mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            armed = msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if not armed and "arm" not in self.sent:
                self.sent["arm"] = now
                mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                      1, 0, 0, 0, 0, 0, 0)  # fmt: skip
            if msg.custom_mode == OFFBOARD and "mode" not in self.sent:
                self.sent["mode"] = now
                mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      1 | 128, 3, 0, 0, 0, 0, 0)  # fmt: skip

    def messages(self, kind: str, t0: float = 0.0, t1: float = float("inf")) -> list:
        return [m for t, m in self.heard if m.get_type() == kind and t0 <= t <= t1]

    def rate(self, kind: str, t0: float, t1: float) -> float:
        return len(self.messages(kind, t0, t1)) / (t1 - t0)


@pytest.mark.integration
@pytest.mark.timeout(180)
async def test_a_station_sees_the_flight_and_its_commands_are_dropped(tmp_path) -> None:
    probe = udp()
    port = probe.getsockname()[1]
    probe.close()
    station = Station(port, "COM_OF_LOSS_T")
    station.start()
    out = tmp_path / "sessions"
    args = ["fly", "--sim", "--trials", "1", "--out", str(out)]
    forward = {"vehicle.forward": [f"udpout://127.0.0.1:{port}"]}
    try:
        rc, _, stderr = await run_gcs_async(
            *args, *set_args(short_overrides(**forward)), timeout=150
        )
    finally:
        station.stop.set()
        station.join(2.0)
        station.conn.close()
    assert rc == 0, stderr
    assert [t["status"] for t in read_summary(only_session(out))["trials"]] == ["ok"]
    # telemetry at its rates: what the GCS asked for (`gcs.link.vehicle`: 50 Hz position and
    # attitude quaternion, 10 Hz POSITION_TARGET_LOCAL_NED), PX4's onboard-link default for the
    # rest (ATTITUDE 100 Hz: `src/modules/mavlink/mavlink_main.cpp`, MAVLINK_MODE_ONBOARD)
    offboard = [t for t, m in station.heard if m.get_type() == "HEARTBEAT"
                and m.get_srcSystem() == 1 and m.custom_mode == OFFBOARD]  # fmt: skip
    assert len(offboard) >= 5, "the station never saw the vehicle in Offboard"
    t0, t1 = offboard[0], offboard[-1]
    assert 0.7 <= station.rate("HEARTBEAT", t0, t1) <= 1.5
    assert 35.0 <= station.rate("LOCAL_POSITION_NED", t0, t1) <= 55.0
    assert 35.0 <= station.rate("ATTITUDE_QUATERNION", t0, t1) <= 55.0
    assert 80.0 <= station.rate("ATTITUDE", t0, t1) <= 110.0
    assert 7.0 <= station.rate("POSITION_TARGET_LOCAL_NED", t0, t1) <= 11.0
    # its read is answered on the one link
    values = [m for m in station.messages("PARAM_VALUE") if m.param_id == "COM_OF_LOSS_T"]
    assert values and values[0].param_type == mavlink.MAV_PARAM_TYPE_REAL32
    # its commands are dropped (no answer, the mode unchanged) and reported
    assert {"arm", "mode"} <= set(station.sent)
    acks = [m for m in station.messages("COMMAND_ACK") if m.target_system == 255]
    assert acks == []
    modes = [m.custom_mode for m in station.messages("HEARTBEAT", station.sent["mode"])]
    assert modes and POSCTL not in modes
    for name in ("MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_DO_SET_MODE"):
        assert f"sent COMMAND_LONG {name}: dropped" in stderr
    assert "dropped from other ground stations" in stderr  # the end-of-flight summary
    events = (only_session(out) / "events.jsonl").read_text()
    assert "COMMAND_LONG MAV_CMD_DO_SET_MODE: dropped" in events


@pytest.mark.integration
@pytest.mark.timeout(90)
@pytest.mark.parametrize("commands", [False, True])
async def test_a_station_commands_only_with_forward_commands(tmp_path, commands) -> None:
    """On the ground against the mock (no flight): a station's SET_MESSAGE_INTERVAL (a command
    changing the link's rates) is answered only with `vehicle.forward_commands`; the ACK is
    addressed to the station and MAVSDK's own commands are unaffected."""
    import asyncio

    from gcs.link.vehicle import Vehicle
    from gcs.simproc import SimProcess

    station = udp()
    async with SimProcess({}, log_path=tmp_path / "mockpx4.log") as ep:
        forward = (f"udpout://127.0.0.1:{station.getsockname()[1]}",)
        vehicle = Vehicle(ep.mavlink_url, forward=forward, forward_commands=commands)
        notes: list[str] = []
        vehicle.add_listener(lambda kind, v: notes.append(v) if kind == "forward_dropped" else 0)
        await vehicle.connect(20.0)
        try:
            loop = asyncio.get_running_loop()
            gcs_side = vehicle.sender_lock.relay.stations[0].link.sock.getsockname()
            ess = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE  # at 5 Hz, its default
            msg = command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(ess), 2e5)
            station.sendto(msg.pack(QGC), gcs_side)
            heard = await loop.run_in_executor(None, recv_frames, station, 1.5)
            acks = [m for m in heard if m.get_type() == "COMMAND_ACK" and m.target_system == 255]
            if commands:
                assert [(a.command, a.result) for a in acks] == [
                    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED)
                ]
                assert not notes
            else:
                assert acks == []
                await asyncio.sleep(0.1)
                assert any("MAV_CMD_SET_MESSAGE_INTERVAL: dropped" in n for n in notes)
            assert await vehicle.get_param("COM_OF_LOSS_T") > 0  # MAVSDK's own reads work
        finally:
            await vehicle.close()
            station.close()


def recv_frames(sock: socket.socket, wait_s: float) -> list:
    """Every message `sock` receives within `wait_s` [s]."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out, deadline = [], time.monotonic() + wait_s
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            data, _ = sock.recvfrom(65535)
        except TimeoutError:
            break
        out += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    return out
