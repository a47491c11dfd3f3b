"""MAVLink protocol details and the injected faults, with a plain pymavlink GCS (slow: ~25 s)."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import defaultdict

import numpy as np
import pytest

from tools.mockpx4.link import mavlink
from tools.mockpx4.modes import FlightMode
from tools.sim.frames import quat_mul

from .harness import Vehicle, start_mock, stop_mock, zenoh_session

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

CONFIG = """
[params]
MIS_TAKEOFF_ALT = 1.5
"""


class Gcs:
    """A pymavlink GCS on a udpin port: records every message with its arrival time."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.msgs: dict[str, list[tuple[float, object]]] = defaultdict(list)
        self.remote = None
        self.lock = threading.Lock()
        self.running = True
        self.thread = threading.Thread(target=self._rx, daemon=True)
        self.thread.start()

    def _rx(self) -> None:
        while self.running:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            self.remote = addr
            now = time.monotonic()
            for m in self.dec.parse_buffer(data) or []:
                with self.lock:
                    self.msgs[m.get_type()].append((now, m))

    def close(self) -> None:
        self.running = False
        self.thread.join(1)
        if hasattr(self, "feeder"):
            self.feeder.join(1)
        self.sock.close()

    def feed(self, mocap) -> None:
        """As a GCS does: HEARTBEAT at 1 Hz and the mocap pose as ODOMETRY (LOCAL_NED,
        VISION: the frame EKF2 aligns its heading to) at 50 Hz, once the vehicle's address
        is known."""

        def run():
            k = 0
            while self.running:
                time.sleep(0.02)
                if self.remote is None:
                    continue
                if k % 50 == 0:
                    self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 4))
                k += 1
                latest = mocap.latest()
                if latest is None:
                    continue
                _, p, q = latest
                nan21 = [math.nan] * 21
                self.send(self.mav.odometry_encode(
                    0, 1, 12, *(float(x) for x in p), [float(x) for x in q],
                    *[math.nan] * 6, nan21, nan21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 0,
                ))  # fmt: skip

        self.feeder = threading.Thread(target=run, daemon=True)
        self.feeder.start()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.remote)

    def count(self, kind: str, since: float) -> int:
        with self.lock:
            return sum(1 for t, _ in self.msgs[kind] if t >= since)

    def wait(self, kind: str, pred=lambda m: True, since: float | None = None, timeout=3.0):
        since = time.monotonic() if since is None else since
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                for t, m in self.msgs[kind]:
                    if t >= since and pred(m):
                        return m
            time.sleep(0.01)
        return None

    def command(self, cmd: int, *params: float):
        p = [*params, *[0.0] * (7 - len(params))]
        t = time.monotonic()
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        ack = self.wait("COMMAND_ACK", lambda a: a.command == cmd, since=t)
        assert ack is not None, f"no COMMAND_ACK for {cmd}"
        return ack

    def mode(self):
        hb = self.wait("HEARTBEAT", since=time.monotonic() - 1.2)
        return FlightMode.from_custom_mode(hb.custom_mode), bool(hb.base_mode & 128)

    def wait_mode(self, mode: FlightMode, timeout: float = 10.0, since=None) -> float:
        """The arrival time [s monotonic] of the first HEARTBEAT in ``mode`` since ``since``."""
        hb = self.wait(
            "HEARTBEAT",
            lambda h: FlightMode.from_custom_mode(h.custom_mode) is mode,
            since=since,
            timeout=timeout,
        )
        assert hb is not None, f"mode {mode.name} not reported"
        with self.lock:
            return next(t for t, m in self.msgs["HEARTBEAT"] if m is hb)

    def latest(self, kind: str):
        with self.lock:
            return self.msgs[kind][-1][1] if self.msgs[kind] else None

    def setpoint(self, pos) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, *pos, 0, 0, 0, 0, 0, 0, 0.0, 0.0
            )
        )


def stream(gcs: Gcs, pos, seconds: float, rate: float = 30.0, log=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gcs.setpoint(pos)
        if log is not None and (m := gcs.latest("LOCAL_POSITION_NED")) is not None:
            log.append(np.array([m.x, m.y, m.z]))
        time.sleep(1.0 / rate)


def test_protocol_and_faults(tmp_path):
    mp = start_mock(  # main: the origin is reported back (1.14 never does)
        tmp_path, config=CONFIG, faults=("hover_offset:n=0.3,e=-0.2",), extra=("--px4", "1.17")
    )
    gcs = Gcs(mp.udp_port)
    veh = Vehicle(mp)
    veh.session = zenoh_session(mp.zenoh_endpoint)
    sub = veh.session.declare_subscriber(mp.key, lambda s: veh.mocap.add(s.payload.to_bytes()))
    try:
        hb = gcs.wait("HEARTBEAT", timeout=10)
        assert hb is not None
        assert (hb.type, hb.autopilot, hb.base_mode) == (2, 12, 1)
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert FlightMode.from_custom_mode(hb.custom_mode) is FlightMode.HOLD
        gcs.feed(veh.mocap)
        assert gcs.wait("LOCAL_POSITION_NED", timeout=5) is not None
        # SYS_STATUS as PX4's stream fills it: the local position estimate is
        # XY_POSITION_CONTROL, no VISION_POSITION bit, PREARM_CHECK only as a health bit (can
        # arm in the current mode: not in Hold without the origin).
        t = time.monotonic()
        sys_status = gcs.wait("SYS_STATUS", since=t + 0.01)
        present, health = (
            sys_status.onboard_control_sensors_present,
            sys_status.onboard_control_sensors_health,
        )
        assert present & mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        assert not present & mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        assert not present & mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER  # --no-rc
        assert not present & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        assert not health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        # No HOME_POSITION without a global position: the EKF origin first.
        assert gcs.command(512, 242).result == mavlink.MAV_RESULT_FAILED
        t = time.monotonic()
        gcs.send(gcs.mav.set_gps_global_origin_encode(1, 473977420, 85455940, 488000, 0))
        origin = gcs.wait("GPS_GLOBAL_ORIGIN", since=t)
        assert (origin.latitude, origin.longitude, origin.altitude) == (473977420, 85455940, 488000)
        assert gcs.wait("GLOBAL_POSITION_INT", since=t) is not None
        assert gcs.wait(
            "SYS_STATUS",
            lambda m: m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK,
            since=t,
        )

        # Unknown command: UNSUPPORTED, addressed to the sender.
        ack = gcs.command(31000)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        assert (ack.target_system, ack.target_component) == (255, 190)
        # Bad parameters still get an ACK.
        assert gcs.command(176, math.nan, 6, 0).result == mavlink.MAV_RESULT_DENIED
        assert gcs.command(512, math.nan).result == mavlink.MAV_RESULT_UNSUPPORTED
        # Requested messages.
        t = time.monotonic()
        assert gcs.command(512, 148).result == 0
        av = gcs.wait("AUTOPILOT_VERSION", since=t)
        assert av is not None and av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert gcs.command(512, 242).result == 0
        assert gcs.wait("HOME_POSITION", since=t) is not None

        # SET_MESSAGE_INTERVAL: 100 Hz, off, back to the default 50 Hz.
        assert gcs.command(511, 32, 10_000).result == 0
        time.sleep(0.3)
        t = time.monotonic()
        time.sleep(1.0)
        assert 75 <= gcs.count("LOCAL_POSITION_NED", t) <= 110
        assert gcs.command(511, 32, -1).result == 0
        time.sleep(0.2)
        t = time.monotonic()
        time.sleep(0.5)
        assert gcs.count("LOCAL_POSITION_NED", t) == 0
        assert gcs.command(511, 32, 0).result == 0
        assert gcs.command(511, 9999, 1000).result == mavlink.MAV_RESULT_UNSUPPORTED

        # PARAM_REQUEST_LIST: every parameter once, indexed 0..count-1.
        t = time.monotonic()
        gcs.send(gcs.mav.param_request_list_encode(1, 1))
        time.sleep(1.0)
        with gcs.lock:
            pvs = [m for ts, m in gcs.msgs["PARAM_VALUE"] if ts >= t]
        assert pvs and len(pvs) == pvs[0].param_count
        assert sorted(m.param_index for m in pvs) == list(range(pvs[0].param_count))

        # param_echo_off: the value is set but not echoed.
        veh.control({"fault": "param_echo_off", "duration": 2.0})
        time.sleep(0.3)
        t = time.monotonic()
        gcs.send(gcs.mav.param_set_encode(1, 1, b"MPC_XY_P", 1.3, 9))
        time.sleep(0.8)
        assert gcs.count("PARAM_VALUE", t) == 0
        veh.control({"fault": "clear", "name": "param_echo_off"})
        time.sleep(0.3)
        t = time.monotonic()
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"MPC_XY_P", -1))
        pv = gcs.wait("PARAM_VALUE", since=t)
        assert pv is not None and pv.param_value == pytest.approx(1.3)

        # battery_low: BATTERY_STATUS reports it.
        veh.control({"fault": "battery_low", "level": 0.12})
        bs = gcs.wait("BATTERY_STATUS", lambda b: b.battery_remaining == 12, timeout=3)
        assert bs is not None and bs.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_LOW

        # Takeoff: ends within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT and holds there
        # (navigator/mission_block.cpp, loiter.cpp), shifted by the hover_offset fault.
        assert gcs.command(400, 1).result == 0
        t = time.monotonic()
        assert gcs.command(22, *[math.nan] * 7).result == 0
        t_takeoff = gcs.wait_mode(FlightMode.TAKEOFF, timeout=2, since=t)
        gcs.wait_mode(FlightMode.HOLD, timeout=10, since=t_takeoff)
        time.sleep(3.0)
        p = gcs.latest("LOCAL_POSITION_NED")
        np.testing.assert_allclose([p.x, p.y], [0.3, -0.2], atol=0.1)
        assert -0.95 < p.z < -0.6, p.z  # 1.5 - 0.8 m, a little more by the climb speed
        ext = gcs.latest("EXTENDED_SYS_STATE")
        assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR

        # ATTITUDE_QUATERNION and the mocap attitude (ENU/FLU -> NED/FRD) agree.
        aq = gcs.latest("ATTITUDE_QUATERNION")
        q_att = np.array([aq.q1, aq.q2, aq.q3, aq.q4])
        q_moc = veh.mocap.latest()[2]
        dq = quat_mul(np.array([q_att[0], *-q_att[1:]]), q_moc)
        assert 2 * math.degrees(math.acos(min(1.0, abs(dq[0])))) < 1.5

        # deny_offboard, then allowed once cleared; mode reported at once.
        hold = [p.x, p.y, p.z]
        veh.control({"fault": "deny_offboard", "duration": 30})
        stream(gcs, hold, 1.2)
        assert gcs.command(176, 129, 6, 0).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        veh.control({"fault": "clear", "name": "deny_offboard"})
        stream(gcs, hold, 0.3)
        t = time.monotonic()
        assert gcs.command(176, 129, 6, 0).result == 0
        gcs.wait_mode(FlightMode.OFFBOARD, timeout=0.3, since=t)

        # wind_gust: pushes the vehicle off its setpoint, then it recovers.
        stream(gcs, hold, 1.0)
        veh.control({"fault": "wind_gust", "duration": 2.0, "n": 4.0})
        during: list[np.ndarray] = []
        stream(gcs, hold, 2.0, log=during)
        after: list[np.ndarray] = []
        stream(gcs, hold, 3.0)
        stream(gcs, hold, 0.5, log=after)
        dev = max(abs(x[0] - hold[0]) for x in during)
        assert dev > 0.03, dev
        assert max(abs(x[0] - hold[0]) for x in after) < dev / 2

        # Vision samples closer than EKF2's minimum observation interval are dropped.
        p_now = veh.mocap.latest()[1]
        for _ in range(3):
            gcs.send(gcs.mav.odometry_encode(
                0, 20, 12, *(float(x) for x in p_now), [1, 0, 0, 0], *[math.nan] * 6,
                [math.nan] * 21, [math.nan] * 21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 0,
            ))  # fmt: skip
        # ODOMETRY with estimator MOCAP is ignored, as by EKF2 (logged, not fatal).
        gcs.send(
            gcs.mav.odometry_encode(
                0,
                20,
                12,
                0,
                0,
                0,
                [1, 0, 0, 0],
                0,
                0,
                0,
                0,
                0,
                0,
                [math.nan] * 21,
                [math.nan] * 21,
                0,
                6,
                0,
            )
        )
        # Land and auto-disarm.
        assert gcs.command(21).result == 0
        end = time.monotonic() + 15
        while time.monotonic() < end and gcs.mode()[1]:
            time.sleep(0.2)
        assert not gcs.mode()[1], (gcs.mode(), gcs.wait("LOCAL_POSITION_NED", timeout=1.0))
    finally:
        sub.undeclare()
        veh.session.close()
        gcs.close()
        code = stop_mock(mp)
        print(mp.log_text())
    log = mp.log_text()
    assert code == 0, log
    assert "Traceback" not in log, log
    for word in (
        "fault start: hover_offset",
        "fault param_echo_off",
        "fault battery_low",
        "fault deny_offboard",
        "fault wind_gust",
        "estimator_type 6 ignored",
        "not sent (fault param_echo_off)",
        "vision sample dropped: EV data too fast",
    ):
        assert word in log, word
