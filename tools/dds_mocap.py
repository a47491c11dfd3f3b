"""Mocap poses on ROS 2 DDS, as a ROS 2 mocap driver (vrpn_mocap) publishes them, for the
simulator, the tests and the benchmarks.

``python -m tools.dds_mocap relay --zenoh tcp/127.0.0.1:7447 --key mocap/vehicle/pose
--topic /vrpn_mocap/vehicle/pose [--domain 0]`` republishes the simulator's Zenoh poses (CDR
``geometry_msgs/msg/PoseStamped``, as zenoh-bridge-ros2dds carries them) on DDS, as
zenoh-bridge-ros2dds does in the other direction; ``python -m tools.dds_mocap publish --topic T
--rate 240 --count N [--domain 0] [--clock sample|monotonic]`` publishes a synthetic circle
(ENU, 1 m radius, 1.5 m up, yawing with it, a = 0.5 k / rate rad), stamped 1 s + k / rate or,
for latency measurements, with its ``time.monotonic()``.

Both print ``dds_mocap ready`` on stdout once the writer exists. The writer uses ROS 2's
sensor-data QoS (best effort, volatile, keep last 5), vrpn_mocap's default, type
``geometry_msgs::msg::dds_::PoseStamped_`` on ``rt/<topic>``. cyclonedds reads
``CYCLONEDDS_URI``. This file defines the message types itself (tools/ shares no code with
the GCS).
"""

import argparse
import contextlib
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


def pose_writer(topic: str, domain: int) -> DataWriter:
    """A PoseStamped writer on ``rt/<topic>`` with ROS 2's sensor-data QoS."""
    dp = DomainParticipant(domain)
    name = "rt/" + topic.strip("/")
    qos = Qos(
        Policy.Reliability.BestEffort,
        Policy.Durability.Volatile,
        Policy.History.KeepLast(5),
    )
    return DataWriter(dp, Topic(dp, name, PoseStamped), qos=qos)


def stamped(t: float, pos, q_wxyz, frame_id: str = "world") -> PoseStamped:
    """A PoseStamped at ``t`` [s] with ``pos`` (3,) [m] and ``q_wxyz`` (4,)."""
    sec = math.floor(t)
    msg = PoseStamped()
    msg.header.stamp.sec = int(sec)
    msg.header.stamp.nanosec = min(round((t - sec) * 1e9), 999_999_999)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos)
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = (float(v) for v in q_wxyz)
    return msg


def wait_matched(writer: DataWriter, timeout_s: float) -> bool:
    """Wait until a reader has matched ``writer`` (True) or ``timeout_s`` passed (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if writer.get_matched_subscriptions():
            return True
        time.sleep(0.02)
    return False


def publish(args: argparse.Namespace, stop: threading.Event) -> None:
    writer = pose_writer(args.topic, args.domain)
    print("dds_mocap ready", flush=True)
    if args.wait_reader > 0:
        if not wait_matched(writer, args.wait_reader):
            print("dds_mocap: no reader matched", file=sys.stderr, flush=True)
        time.sleep(0.5)  # the reader matches the writer a moment after the writer matches it
    period = 1.0 / args.rate
    t0 = time.monotonic()
    i = 0
    while not stop.is_set() and (args.count <= 0 or i < args.count):
        target = t0 + i * period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        a = 0.5 * i * period
        pos = (math.cos(a), math.sin(a), 1.5)
        q = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))  # yaw a about ENU z
        stamp = time.monotonic() if args.clock == "monotonic" else i * period + 1.0
        if args.bad_every and i % args.bad_every == args.bad_every - 1:
            pos = (math.nan, 0.0, 1.5)  # a pose the GCS must count as bad, not fly on
        writer.write(stamped(stamp, pos, q))
        i += 1
    time.sleep(0.2)  # let the last samples leave before the participant goes
    print(f"dds_mocap published {i}", flush=True)


def relay(args: argparse.Namespace, stop: threading.Event) -> None:
    import json

    import zenoh

    writer = pose_writer(args.topic, args.domain)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([args.zenoh]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + 30.0
    while True:
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)

    def on_sample(sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            return
        try:  # the bridged payload is the DDS sample's CDR, exactly
            writer.write(PoseStamped.deserialize(sample.payload.to_bytes()))
        except Exception as exc:
            print(f"dds_mocap: dropped a sample: {exc}", file=sys.stderr, flush=True)

    sub = session.declare_subscriber(args.key, on_sample)
    print("dds_mocap ready", flush=True)
    stop.wait()
    sub.undeclare()
    session.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.dds_mocap", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("relay", help="republish Zenoh poses on DDS")
    r.add_argument("--zenoh", required=True, help="Zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    r.add_argument("--key", required=True, help="Zenoh key of the CDR PoseStamped poses")
    p = sub.add_parser("publish", help="publish a synthetic circle")
    p.add_argument("--rate", type=float, default=240.0, help="Hz")
    p.add_argument("--count", type=int, default=0, help="samples (0: until stopped)")
    p.add_argument("--wait-reader", type=float, default=0.0, help="s to wait for a reader")
    p.add_argument("--bad-every", type=int, default=0, help="every K-th pose NaN (0: none)")
    p.add_argument(
        "--clock", choices=("sample", "monotonic"), default="sample",
        help="stamps: 1 s + k / rate (sample) or time.monotonic() at sending (monotonic)",
    )  # fmt: skip
    for q in (r, p):
        q.add_argument("--topic", required=True, help="ROS 2 topic, e.g. /vrpn_mocap/cf1/pose")
        q.add_argument("--domain", type=int, default=0, help="DDS domain id")
        q.add_argument("--exit-with-parent", action="store_true", help="end with the parent")
    args = ap.parse_args(argv)
    if args.exit_with_parent:
        _exit_with_parent()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    (publish if args.cmd == "publish" else relay)(args, stop)
    return 0


def _exit_with_parent() -> None:
    """Ask Linux to SIGTERM this process when its parent ends (prctl PR_SET_PDEATHSIG)."""
    import ctypes

    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


if __name__ == "__main__":
    sys.exit(main())
