"""PX4 SITL's surroundings in a lab, as one child process (``python -m gcs.sitl.bridge``).

1. MAVLink relay: binds 127.0.0.1:14540+i, where PX4 instance i's offboard link sends
   (`ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink`), forwards PX4's datagrams to the GCS
   (which listens with ``udpin://127.0.0.1:GCS_PORT``) and the GCS's to PX4 at
   127.0.0.1:14580+i.
2. Mocap from SIH's ground truth: from its own UDP socket (127.0.0.1:24540+i, a fixed port:
   PX4's GCS link sends to the first address it hears from for the rest of its life,
   `src/modules/mavlink/mavlink_receiver.cpp`, so every bridge of instance i must use the same
   one) it asks PX4's GCS link (UDP
   18570+i) for HIL_STATE_QUATERNION at ``--rate`` Hz (MAV_CMD_SET_MESSAGE_INTERVAL, again
   every few seconds and whenever the stream stops, as after a PX4 restart; never a
   HEARTBEAT: that would hide a real GCS-link loss from PX4), turns each sample into a lab pose
   (`gcs.sitl.truth`), stamps it with its arrival time (``time.monotonic_ns()``: PX4 sends
   ``time_usec`` 0), impairs it (noise, latency, dropouts) and publishes it in the ``compact``
   format (`gcs.mocap.formats`) on ``--key`` from its own Zenoh session listening on
   ``--zenoh-listen``, multicast scouting off.
3. Faults on the sibling ``control`` key (`gcs.sitl.faults`).

It prints ``sitl ready mavlink=udpin://127.0.0.1:P zenoh=tcp/127.0.0.1:T key=K`` once it has
heard PX4 on both links and published its first pose, then ``sitl px4 silent`` when PX4's
offboard link has been silent SILENT_S and ``sitl px4 back`` when it speaks again (a restart);
it ends on SIGINT/SIGTERM, or with its
parent (``--exit-with-parent``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import selectors
import signal
import socket
import sys
import time

import zenoh

from gcs.mocap.formats import encode_compact
from gcs.sitl.faults import BridgeFaults
from gcs.sitl.mavframes import TruthDecoder, interval_request, source_system, without_setpoints
from gcs.sitl.truth import Impairment, Truth

__all__ = ["Bridge", "main"]

HOST = "127.0.0.1"
TRUTH_PORT_BASE = 24540  # the bridge's own port on PX4's GCS link: 24540 + i
REQUEST_EVERY_S = 3.0  # the interval request is repeated this often [s]
STALE_S = 0.5  # and this long after the last HIL_STATE_QUATERNION [s] (PX4 restarted)
SILENT_S = 1.5  # PX4's offboard link silent this long: "sitl px4 silent" on stdout [s]


def control_key(mocap_key: str) -> str:
    """The sibling ``control`` key of the mocap key (a/b/pose -> a/b/control)."""
    parent, sep, _ = mocap_key.rstrip("/").rpartition("/")
    return f"{parent}/control" if sep else "control"


def _log(text: str) -> None:
    print(f"sitl bridge: {text}", file=sys.stderr, flush=True)


class Bridge:
    """The relay, the truth-to-mocap publisher and the fault switch of one PX4 instance."""

    def __init__(self, args: argparse.Namespace) -> None:
        i = args.instance
        self.args = args
        self.px4_offboard = (HOST, 14580 + i)
        self.px4_gcs_link = (HOST, 18570 + i)
        self.gcs = (HOST, args.gcs_port)
        self.relay = self._socket((HOST, 14540 + i))
        self.truth_sock = self._socket((HOST, TRUTH_PORT_BASE + i))
        self.sysid = i + 1  # MAV_SYS_ID of SITL instance i, until PX4's own datagrams tell
        self.truth = Truth(frame=args.frame, ref=args.ref)
        self.impair = Impairment(args.noise_m, args.noise_deg, args.delay_s, args.dropout,
                                 args.burst, args.seed)  # fmt: skip
        self.decoder = TruthDecoder()
        self.faults = BridgeFaults()
        self.control: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self.stopping = False
        self.counts = dict(px4_to_gcs=0, gcs_to_px4=0, truth=0, published=0)
        self._last_request = self._last_truth = self._last_px4 = -1e9
        self.px4_silent = False
        self.ready = False

    @staticmethod
    def _socket(addr: tuple[str, int]) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(addr)
        except OSError as exc:
            s.close()
            raise SystemExit(f"sitl bridge: cannot bind UDP {addr[0]}:{addr[1]}: {exc}") from None
        s.setblocking(False)
        return s

    def open(self) -> None:
        zenoh.init_log_from_env_or("error")
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([self.args.zenoh_listen]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.pub = self.session.declare_publisher(
            self.args.key, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self.sub = self.session.declare_subscriber(
            control_key(self.args.key), lambda s: self.control.put(s.payload.to_bytes())
        )

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.session.close()
        self.relay.close()
        self.truth_sock.close()
        _log(" ".join(f"{k}={v}" for k, v in self.counts.items()))

    # -- the datagrams ------------------------------------------------------------------------
    def _send(self, sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        with contextlib.suppress(OSError):  # nobody listening yet (ICMP refused), a full buffer
            sock.sendto(data, addr)

    def _on_relay(self, now: float) -> None:
        while True:
            try:
                data, src = self.relay.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # an ICMP "refused" of an earlier send
                continue
            outage = self.faults.active("mavlink_outage", now)
            if src == self.px4_offboard:
                if not self.counts["px4_to_gcs"]:
                    self.sysid = source_system(data) or self.sysid
                self._last_px4 = now
                if self.px4_silent:
                    self.px4_silent = False
                    print("sitl px4 back", flush=True)
                if not outage:
                    self.counts["px4_to_gcs"] += 1
                    self._send(self.relay, data, self.gcs)
                continue
            if outage:
                continue
            if self.faults.active("setpoint_loss", now):
                data = without_setpoints(data)
            if data:
                self.counts["gcs_to_px4"] += 1
                self._send(self.relay, data, self.px4_offboard)

    def _on_truth(self, now: float) -> None:
        while True:
            try:
                data, _ = self.truth_sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            t = time.monotonic()
            for m in self.decoder.decode(data):
                self.counts["truth"] += 1
                self._last_truth = t
                self.impair.push(self.truth.pose(t, m.lat, m.lon, m.alt, m.attitude_quaternion))

    def _publish_due(self, now: float) -> None:
        for pose in self.impair.pop_due(now):
            if self.faults.active("mocap_dropout", now):
                continue
            self.pub.put(encode_compact(round(pose.t * 1e9), pose.pos, pose.q))
            self.counts["published"] += 1

    def _housekeeping(self, now: float) -> None:
        while True:
            try:
                payload = self.control.get_nowait()
            except queue.Empty:
                break
            try:
                _log(f"control: {self.faults.command(payload, now)}")
            except ValueError as exc:
                _log(str(exc))
        stale = now - self._last_truth > STALE_S
        if now - self._last_request > (STALE_S if stale else REQUEST_EVERY_S):
            request = interval_request(self.args.rate, self.sysid)
            self._send(self.truth_sock, request, self.px4_gcs_link)
            self._last_request = now
        if self.ready and not self.px4_silent and now - self._last_px4 > SILENT_S:
            self.px4_silent = True
            print("sitl px4 silent", flush=True)
        if not self.ready and self.counts["published"] and self.counts["px4_to_gcs"]:
            self.ready = True
            print(f"sitl ready mavlink=udpin://{HOST}:{self.args.gcs_port} "
                  f"zenoh={self.args.zenoh_listen} key={self.args.key}", flush=True)  # fmt: skip

    def run(self) -> None:
        """Serve until stopped (SIGINT/SIGTERM, the parent gone)."""
        sel = selectors.DefaultSelector()
        sel.register(self.relay, selectors.EVENT_READ, self._on_relay)
        sel.register(self.truth_sock, selectors.EVENT_READ, self._on_truth)
        parent, next_parent_check = os.getppid(), 0.0
        while not self.stopping:
            now = time.monotonic()
            due = self.impair.next_due()
            timeout = 0.05 if due is None else min(0.05, max(0.0, due - now))
            for key, _ in sel.select(timeout):
                key.data(time.monotonic())
            now = time.monotonic()
            self._publish_due(now)
            self._housekeeping(now)
            if self.args.exit_with_parent and now >= next_parent_check:
                next_parent_check = now + 0.5
                if os.getppid() != parent:
                    _log(f"parent process {parent} ended: stopping")
                    break
        sel.close()


def _ref(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT, got {text!r}") from None
    return lat, lon, alt


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m gcs.sitl.bridge", description=__doc__)
    p.add_argument("--instance", type=int, default=0, help="PX4 instance i (ports + i)")
    p.add_argument("--gcs-port", type=int, required=True, help="the GCS's udpin port")
    p.add_argument("--zenoh-listen", required=True, help="e.g. tcp/127.0.0.1:7447")
    p.add_argument("--key", default="mocap/vehicle/pose", help="mocap key (compact poses)")
    p.add_argument("--frame", default="ned", choices=("ned", "enu"), help="published frame")
    p.add_argument("--rate", type=float, default=100.0, help="HIL_STATE_QUATERNION rate [Hz]")
    p.add_argument("--ref", type=_ref, help="lab origin LAT,LON [deg],ALT [m] (default: "
                   "where the vehicle is at the first sample)")  # fmt: skip
    p.add_argument("--noise-m", type=float, default=0.0, help="position noise, 1 sigma [m]")
    p.add_argument("--noise-deg", type=float, default=0.0, help="attitude noise, 1 sigma [deg]")
    p.add_argument("--delay-s", type=float, default=0.0, help="latency [s]")
    p.add_argument("--dropout", type=float, default=0.0, help="loss probability per sample")
    p.add_argument("--burst", type=float, default=1.0, help="mean loss burst [samples]")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and dropouts")
    p.add_argument("--exit-with-parent", action="store_true", help="end with the parent")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        bridge = Bridge(args)
    except ValueError as exc:  # an impairment out of range
        print(f"sitl bridge: error: {exc}", file=sys.stderr)
        return 2

    def stop(*_: object) -> None:
        bridge.stopping = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    try:
        bridge.open()
        bridge.run()
    finally:
        bridge.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
