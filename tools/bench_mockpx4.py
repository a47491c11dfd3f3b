"""Benchmark of the simulated vehicle: real-time factor of the physics + controller core, and the
timing jitter of mockpx4's LOCAL_POSITION_NED and mocap publication while it flies.

    python tools/bench_mockpx4.py [--duration 20] [--mocap-rate 120]

Jitter = |inter-arrival time - nominal period| at the receiver: a UDP socket decoded with
pymavlink (stamped by the kernel on arrival, SO_TIMESTAMPNS) and a Zenoh subscriber (stamped in
its callback, GIL switch interval 0.5 ms); the receiver runs
under SCHED_FIFO when permitted so that it measures the sender, not its own scheduling. mockpx4
runs twice: by default and with ``--realtime`` (SCHED_FIFO when permitted); its own send
lateness (send time minus deadline) is quoted from its log. The vehicle flies a
figure-eight in OFFBOARD (s = 1 m, omega = 1 rad/s) driven from here over MAVLink. Baseline in
the same process: a thread sleeping on absolute 50 Hz deadlines (what the machine's scheduler
alone gives). Targets: RTF >= 4, p99 jitter <= 5 ms.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from tools.mockpx4.mocap import decode_pose_stamped
from tools.sim import enu_to_ned, q_enu_flu_to_ned_frd

REPO = Path(__file__).resolve().parents[1]
LPN_ID = 32
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def jitter_ms(t: np.ndarray, period: float) -> tuple[float, float, float]:
    """(p50, p99, max) of |diff(t) - period| in ms."""
    d = np.abs(np.diff(t) - period) * 1e3
    return float(np.percentile(d, 50)), float(np.percentile(d, 99)), float(d.max())


def bench_rtf(seconds: float = 10.0) -> float:
    """Real-time factor of tools.sim stepping a figure-eight at its controller rate."""
    from tools.sim import SimConfig, Simulator

    sim = Simulator(SimConfig.from_dict({}), seed=0)
    sim.reset()
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.5))
    sim.step(3.0)
    dt = 0.02
    t0 = time.perf_counter()
    for k in range(int(seconds / dt)):
        t = k * dt
        sim.set_target(
            pos=(math.sin(t), math.sin(t) * math.cos(t), -1.5),
            vel=(math.cos(t), math.cos(2 * t), 0.0),
        )
        sim.step(dt)
    return seconds / (time.perf_counter() - t0)


def bench_autopilot_rtf(seconds: float = 10.0) -> float:
    """Real-time factor of the mock's flight stack (estimator + commander + battery + sim)."""
    from tools.mockpx4.autopilot import Autopilot
    from tools.mockpx4.commander import Links, Setpoint
    from tools.mockpx4.estimator import EV_FRAME_FRD
    from tools.mockpx4.modes import FlightMode
    from tools.mockpx4.px4params import ParamTable
    from tools.sim import SimConfig, Simulator
    from tools.sim.frames import yaw_of

    sim = Simulator(SimConfig.from_dict({"params": {"MIS_TAKEOFF_ALT": 1.5}}))
    ap = Autopilot(sim, ParamTable("lab"))
    ap.links = Links(rc=False, gcs=True)

    def vision(k: int) -> None:  # 50 Hz of vision, as a GCS forwards mocap
        if k % 5 == 0:
            st = sim.state
            ap.add_vision(st.t, st.pos, yaw_of(st.q), EV_FRAME_FRD)

    for k in range(int(0.5 / sim.dt)):
        vision(k)
        ap.step()
    ap.commander.set_origin(47.4, 8.5, 488.0)
    ap.commander.cmd_arm(True, False)
    ap.commander.cmd_takeoff()
    for k in range(int(4.0 / sim.dt)):
        vision(k)
        ap.step()
    n = int(seconds / sim.dt)
    t0 = time.perf_counter()
    for k in range(n):
        t = sim.t
        ap.commander.on_setpoint(
            Setpoint(t, np.array([math.sin(k * sim.dt), 0.0, -1.5]), None, None, 0.0)
        )
        if k == 300:
            ap.commander.cmd_set_mode(FlightMode.OFFBOARD)
        vision(k)
        ap.step()
    return seconds / (time.perf_counter() - t0)


def baseline_sleep_jitter(seconds: float, rate: float) -> tuple[float, float, float]:
    """Jitter of a plain absolute-deadline sleep loop at ``rate`` in this process."""
    stamps = []
    period = 1.0 / rate
    nxt = time.monotonic()
    end = nxt + seconds
    while nxt < end:
        dly = nxt - time.monotonic()
        if dly > 0:
            time.sleep(dly)
        stamps.append(time.perf_counter())
        nxt += period
    return jitter_ms(np.array(stamps), period)


class Link:
    """Minimal MAVLink GCS: a UDP socket, an arrival-stamping thread, a pymavlink decoder."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec.robust_parsing = True
        self.remote = None
        self.lpn_t: list[float] = []
        self.heartbeat = None
        self.acks: list = []
        self.stop = False
        self.th = threading.Thread(target=self._rx, daemon=True)
        self.th.start()

    def _rx(self) -> None:
        while not self.stop:
            try:
                data, anc, _flags, addr = self.sock.recvmsg(2048, 256)
            except TimeoutError:
                continue
            t = time.time()
            for level, kind, cdata in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= 16:
                    sec, nsec = struct.unpack("qq", cdata[:16])
                    t = sec + nsec * 1e-9  # the kernel's arrival time
            self.remote = addr
            for m in self.dec.parse_buffer(data) or []:
                mid = m.get_msgId()
                if mid == LPN_ID:
                    self.lpn_t.append(t)
                elif m.get_type() == "HEARTBEAT":
                    self.heartbeat = m
                elif m.get_type() == "COMMAND_ACK":
                    self.acks.append(m)

    def send(self, msg) -> None:
        if self.remote:
            self.sock.sendto(msg.pack(self.mav), self.remote)

    def command(self, cmd: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.acks)
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            for a in self.acks[n:]:
                if a.command == cmd:
                    return a.result
            time.sleep(0.01)
        raise RuntimeError(f"no COMMAND_ACK for {cmd}")

    def mode(self) -> int:
        return (self.heartbeat.custom_mode >> 16) & 0xFF if self.heartbeat else -1

    def gcs_heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4))

    def vision(self, pos, q) -> None:
        """The mocap pose as ODOMETRY (LOCAL_FRD, estimator VISION), as the GCS forwards it."""
        nan21 = [math.nan] * 21
        self.send(
            self.mav.odometry_encode(
                0, mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD,
                *(float(x) for x in pos), [float(x) for x in q], *[math.nan] * 6,
                nan21, nan21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 0,
            )
        )  # fmt: skip

    def setpoint(self, pos, vel) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9C0, *pos, *vel, 0, 0, 0, 0.0, 0.0
            )
        )


def fly(duration: float, mocap_rate: float, realtime: bool) -> dict:
    """Run mockpx4, fly the figure-eight in OFFBOARD, return arrival stamps and its own stats."""
    udp = free_port(socket.SOCK_DGRAM)
    zport = free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zport}"
    key = "bench/vehicle/pose"
    tmp = tempfile.TemporaryDirectory()
    cfg = Path(tmp.name) / "bench_mockpx4.toml"
    cfg.write_text("[params]\nMIS_TAKEOFF_ALT = 1.5\n")
    link = Link(udp)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tools.mockpx4",
            "--mavlink-out",
            f"127.0.0.1:{udp}",
            "--zenoh-listen",
            endpoint,
            "--mocap-key",
            key,
            "--mocap-rate",
            str(mocap_rate),
            "--config",
            str(cfg),
            "--profile",
            "lab",
            "--log-level",
            "INFO",
            *(["--realtime"] if realtime else []),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready = proc.stdout.readline().strip()
        assert re.match(r"^mockpx4 ready ", ready), ready
        conf = zenoh.Config()
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(conf)
        mocap_t: list[float] = []
        recording = threading.Event()
        latest: list = []

        def on_pose(sample) -> None:
            if recording.is_set():
                mocap_t.append(time.perf_counter())
            _, p_enu, q_enu, _ = decode_pose_stamped(sample.payload.to_bytes())
            latest[:] = [enu_to_ned(p_enu), q_enu_flu_to_ned_frd(q_enu)]

        def feed() -> None:  # GCS heartbeat 1 Hz, vision 50 Hz
            k = 0
            while not link.stop:
                if k % 50 == 0:
                    link.gcs_heartbeat()
                if latest:
                    link.vision(*latest)
                k += 1
                time.sleep(0.02)

        sub = session.declare_subscriber(key, on_pose)
        while link.heartbeat is None:
            time.sleep(0.05)
        threading.Thread(target=feed, daemon=True).start()
        time.sleep(1.5)  # vision fused, the GCS heard
        link.send(link.mav.set_gps_global_origin_encode(1, 473977420, 85455940, 488000, 0))
        time.sleep(0.3)
        assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert link.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == 0
        time.sleep(4.0)
        hover = np.array([0.0, 0.0, -1.5])
        t0 = time.monotonic()
        offboard = False
        while (t := time.monotonic() - t0) < duration + 1.5:
            tt = max(t - 1.5, 0.0)
            pos = hover + np.array([math.sin(tt), math.sin(tt) * math.cos(tt), 0.0])
            vel = np.array([math.cos(tt), math.cos(2 * tt), 0.0]) if t > 1.5 else np.zeros(3)
            link.setpoint(pos, vel)
            if not offboard and t > 1.2:
                assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0) == 0
                offboard = True
                link.lpn_t.clear()
                recording.set()
            time.sleep(0.02)
        recording.clear()
        in_offboard = link.mode() == 6
        link.command(mavlink.MAV_CMD_NAV_LAND)
        sub.undeclare()
        session.close()
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        link.stop = True
        tmp.cleanup()
    own = [ln.split(" INFO ")[-1] for ln in err.splitlines() if "lateness" in ln or "SCHED" in ln]
    return {
        "lpn": np.array(link.lpn_t),
        "mocap": np.array(mocap_t),
        "offboard": in_offboard,
        "own": own,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=15.0, help="seconds of figure-eight")
    ap.add_argument("--mocap-rate", type=float, default=120.0)
    ap.add_argument(
        "--receiver-priority",
        type=int,
        default=10,
        help="SCHED_FIFO priority of this measuring process (0: normal)",
    )
    args = ap.parse_args()
    sys.setswitchinterval(0.0005)  # the receiving threads must not wait 5 ms for the GIL
    receiver = "normal priority"
    if args.receiver_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.receiver_priority))
            receiver = f"SCHED_FIFO {args.receiver_priority}"
        except (AttributeError, OSError) as exc:
            receiver = f"normal priority (SCHED_FIFO denied: {exc})"

    rtf = bench_rtf()
    rtf_ap = bench_autopilot_rtf()
    base50 = baseline_sleep_jitter(3.0, 50.0)
    print(f"receiver (this process): {receiver}")
    print(f"physics+controller real-time factor: {rtf:.2f}x (target >= 4x)")
    print(f"+ mock flight stack (Autopilot)    : {rtf_ap:.2f}x (ratio {rtf_ap / rtf:.2f})")
    print(f"baseline sleep loop 50 Hz jitter   : p50 {base50[0]:.3f} ms  p99 {base50[1]:.3f} ms")
    ok = rtf >= 4.0
    for realtime in (False, True):
        r = fly(args.duration, args.mocap_rate, realtime)
        label = "--realtime (SCHED_FIFO)" if realtime else "default"
        print(
            f"mockpx4 {label}: OFFBOARD figure-eight s=1 m, w=1 rad/s, {args.duration:g} s, "
            f"still in OFFBOARD: {r['offboard']}"
        )
        for name, t, period in (
            ("LOCAL_POSITION_NED", r["lpn"], 0.02),
            ("mocap (Zenoh)", r["mocap"], 1.0 / args.mocap_rate),
        ):
            j = jitter_ms(t, period)
            rate = (len(t) - 1) / max(t[-1] - t[0], 1e-9)
            print(
                f"  {name:19s}: {len(t)} msgs at {rate:.1f} Hz, jitter p50 {j[0]:.3f} ms  "
                f"p99 {j[1]:.3f} ms  max {j[2]:.2f} ms  (p99 / baseline p99 "
                f"{j[1] / max(base50[1], 1e-6):.2f})"
            )
            if not realtime:
                ok = ok and j[1] <= 5.0
        for ln in r["own"]:
            print(f"  mockpx4 log: {ln}")
    print("targets met (RTF, default-mode p99)" if ok else "targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
