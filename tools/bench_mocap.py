"""Benchmark: mocap ingest per source on loopback (target: 240 Hz without loss).

A publisher process (this script with ``--publish``) sends ``geometry_msgs/PoseStamped`` CDR
samples at a fixed rate on absolute deadlines, stamped with its ``time.monotonic()`` (the same
system-wide clock as the receiver's on Linux). In this process, for each rate:

- baseline: a bare Zenoh subscriber callback that only reads the stamp (transport alone);
- client: ``gcs.mocap.MocapClient`` with a recorder and an asyncio listener (decode, ENU->NED,
  state, recording, hand-over to the event loop).

Printed per run: samples sent / received / lost, latency p50 / p99 from the source stamp to
the receive callback and (client) to the asyncio listener, and the client/baseline ratio.
Then the decode cost per sample (medians over repeats) against rosbags' deserialisation alone.

The other sources, through the same ``MocapClient`` (``gcs.mocap_sources``):

- ``ros2``: ``tools.dds_mocap publish`` in another process (cyclonedds, ROS 2 names, sensor-data
  QoS, DDS kept on loopback, unicast), stamped with its ``time.monotonic()``: sent / received
  / lost and latency from the stamp;
- ``motioncapture``: the tests' fake OptiTrack NatNet server in another process, read by the
  motioncapture bindings: sent / received / lost (the bindings expose no source stamp, so no
  latency; libmotioncapture keeps only the newest of frames that queue up, so a stalled
  reader skips frames rather than falling behind).

    python -m tools.bench_mocap [--rates 240 500] [--duration 10]
        [--sources zenoh ros2 motioncapture]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

KEY = "bench/mocap/pose"


def _pose_cdr(ts, t_ns: int, x: float) -> bytes:
    T = ts.types
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
            frame_id="world",
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=0.5, z=1.5),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    return bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def publish(endpoint: str) -> None:
    """Publisher process: listen on ``endpoint``; for each stdin line ``RATE COUNT`` wait for a
    subscriber, publish COUNT samples at RATE Hz, print ``done SENT``."""
    import zenoh
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        pub = session.declare_publisher(KEY)
        _pose_cdr(ts, 0, 0.0)  # rosbags generates its serialiser on first use (~0.2 s)
        print("ready", flush=True)
        for line in sys.stdin:
            rate, count = float(line.split()[0]), int(line.split()[1])
            deadline = time.monotonic() + 5.0
            while not pub.matching_status and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.2)
            t0 = time.monotonic()
            for k in range(count):
                target = t0 + k / rate
                while (now := time.monotonic()) < target:
                    time.sleep(min(0.001, target - now))
                pub.put(_pose_cdr(ts, time.monotonic_ns(), float(k)))
            print(f"done {count}", flush=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def _ms(values: list[float], q: float) -> str:
    return f"{_pct(values, q):.3f}ms" if values else "-"


class Publisher:
    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--publish", self.endpoint],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"publisher did not start: {line!r}")

    async def run(self, rate: float, count: int) -> int:
        self.proc.stdin.write(f"{rate} {count}\n")
        self.proc.stdin.flush()
        line = await asyncio.to_thread(self.proc.stdout.readline)
        return int(line.split()[1])

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.terminate()
        self.proc.wait(5)


async def run_baseline(pub: Publisher, rate: float, count: int) -> dict:
    import zenoh

    from gcs.mocap import zenoh_config

    lat: list[float] = []

    def cb(sample) -> None:
        t = time.monotonic_ns()
        sec, nsec = struct.unpack_from("<iI", sample.payload.to_bytes(), 4)
        lat.append((t - (sec * 10**9 + nsec)) * 1e-6)

    session = await asyncio.to_thread(zenoh.open, zenoh_config([pub.endpoint], False))
    sub = session.declare_subscriber(KEY, cb)
    sent = await pub.run(rate, count)
    await asyncio.sleep(0.5)
    sub.undeclare()
    session.close()
    return {"sent": sent, "received": len(lat), "recv_ms": lat, "listener_ms": []}


async def run_client(pub: Publisher, rate: float, count: int) -> dict:
    from gcs.mocap import MocapClient

    listener_ms: list[float] = []

    def on_sample(s) -> None:
        listener_ms.append((time.monotonic() - s.t_source) * 1e3)

    async with MocapClient([pub.endpoint], KEY, "ros2-posestamped", "enu", 0.1) as mc:
        mc.add_listener(on_sample)
        rec = mc.record()
        sent = await pub.run(rate, count)
        await asyncio.sleep(0.5)
        trace = rec.stop()
        stats = mc.stats
    x = trace.pos[:, 1]  # x_enu = k -> e_ned
    in_order = bool(np.all(np.diff(x) > 0))
    return {
        "sent": sent,
        "received": len(trace),
        "recv_ms": list((trace.t - trace.t_source) * 1e3),
        "listener_ms": listener_ms,
        "bad": stats.bad,
        "in_order": in_order,
    }


def _decode_convert(mf, payload: bytes):
    raw = mf.decode("ros2-posestamped", KEY, payload)
    return mf.enu_to_ned(raw.pos, raw.q)


def decode_cost(repeats: int = 7, n: int = 3000) -> dict[str, float]:
    """Median cost per sample [us]: rosbags deserialisation alone, decode + ENU->NED, and the
    client's full ingest (decode, convert, state, one recorder)."""
    from gcs import mocap_formats as mf
    from gcs.mocap import MocapClient

    payload = _pose_cdr(mf.typestore(), 123_456_789, 1.0)
    ts = mf.typestore()
    mc = MocapClient(["tcp/127.0.0.1:1"], KEY)
    rec = mc.record()

    def bench(fn) -> float:
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            runs.append((time.perf_counter() - t0) / n * 1e6)
        return statistics.median(runs)

    out = {
        "rosbags_deserialize_us": bench(
            lambda: ts.deserialize_cdr(payload, "geometry_msgs/msg/PoseStamped")
        ),
        "decode_enu_to_ned_us": bench(lambda: _decode_convert(mf, payload)),
        "ingest_us": bench(lambda: mc.ingest(KEY, payload, None, 0.0)),
    }
    rec.stop()
    return out


async def run_ros2(rate: float, count: int) -> dict:
    """``count`` poses at ``rate`` from a DDS publisher process through the ros2 source."""
    import os
    import types

    from gcs.mocap_sources import LOOPBACK_CYCLONEDDS, make_client
    from gcs.simproc import free_dds_domain

    os.environ.setdefault("CYCLONEDDS_URI", LOOPBACK_CYCLONEDDS)
    domain = free_dds_domain(int(rate))
    topic = "/bench/mocap/pose"
    mc = types.SimpleNamespace(source="ros2", topic=topic, domain_id=domain,
                               format="ros2-posestamped", frame="enu", max_age_s=0.1)  # fmt: skip
    client = make_client(mc)
    await client.start()
    try:
        rec = client.record()
        proc = subprocess.Popen(
            [sys.executable, "-m", "tools.dds_mocap", "publish", "--topic", topic, "--domain",
             str(domain), "--rate", str(rate), "--count", str(count), "--wait-reader", "10",
             "--clock", "monotonic"],
            stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1],
        )  # fmt: skip
        out, _ = await asyncio.to_thread(proc.communicate)
        await asyncio.sleep(0.5)
        trace = rec.stop()
    finally:
        await client.stop()
    sent = int(out.split()[-1]) if "published" in out else 0
    return {
        "sent": sent,
        "received": len(trace),
        "recv_ms": list((trace.t - trace.t_source) * 1e3),
        "bad": client.stats.bad,
        "in_order": bool(np.all(np.diff(trace.t_source) > 0)),
    }


async def run_motioncapture(rate: float, count: int) -> dict:
    """``count`` NatNet frames at ``rate`` from the fake OptiTrack server through the
    motioncapture source."""
    import types

    from gcs.mocap_sources import make_client

    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.tools.natnet_server", "--rate", str(rate), "--count",
         str(count)],
        stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1],
    )  # fmt: skip
    port = int(proc.stdout.readline().split()[2].split("=")[1])
    mc = types.SimpleNamespace(
        source="motioncapture", system="optitrack", rigid_body="cf1",
        hostname=f"127.0.0.1:{port}", frame="enu", max_age_s=0.1,
    )  # fmt: skip
    client = make_client(mc)
    await client.start()
    try:
        rec = client.record()
        out, _ = await asyncio.to_thread(proc.communicate)
        await asyncio.sleep(0.5)
        trace = rec.stop()
    finally:
        await client.stop()
    words = out.split()
    sent = int(words[words.index("sent") + 1]) if "sent" in words else 0
    late = int(words[words.index("late") + 1]) if "late" in words else 0
    a = np.unwrap(np.arctan2(trace.pos[:, 0], trace.pos[:, 1]))
    return {"sent": sent, "received": len(trace), "recv_ms": [], "bad": client.stats.bad,
            "in_order": bool(np.all(np.diff(a) > 0)), "server_late": late}  # fmt: skip


async def other_sources(sources: list[str], rates: list[float], duration: float) -> bool:
    """Print a row per source and rate; True when 240 Hz (and below) lost nothing."""
    ok = True
    runs = {"ros2": run_ros2, "motioncapture": run_motioncapture}
    for source in (s for s in sources if s in runs):
        for rate in rates:
            r = await runs[source](rate, int(rate * duration))
            lost = r["sent"] - r["received"]
            lat = (f"{_pct(r['recv_ms'], 50):7.3f}ms {_pct(r['recv_ms'], 99):5.2f}ms"
                   if r["recv_ms"] else f"{'-':>9} {'-':>7}")  # fmt: skip
            late = f", server late {r['server_late']}" if "server_late" in r else ""
            print(f"{rate:6.0f} {source:>13} {r['sent']:6d} {r['received']:6d} {lost:5d} {lat}"
                  f"  in order {r['in_order']}, bad {r['bad']}{late}")  # fmt: skip
            if rate <= 240 and lost:
                ok = False
    return ok


async def main_async(rates: list[float], duration: float, sources: list[str]) -> int:
    ok = True
    if set(sources) - {"zenoh"}:
        print(f"mocap ingest per source, {duration:g} s per run")
        print(f"{'rate':>6} {'source':>13} {'sent':>6} {'recv':>6} {'lost':>5} "
              f"{'recv p50':>9} {'p99':>7}")  # fmt: skip
        ok = await other_sources(sources, rates, duration)
    if "zenoh" not in sources:
        print("target 240 Hz without loss:", "MET" if ok else "MISSED")
        return 0 if ok else 1
    pub = Publisher()
    try:
        print(f"mocap ingest over Zenoh loopback, {duration:g} s per run, PoseStamped CDR")
        hdr = (
            f"{'rate':>6} {'run':>8} {'sent':>6} {'recv':>6} {'lost':>5} "
            f"{'recv p50':>9} {'p99':>7} {'listen p50':>10} {'p99':>7} {'p50 ratio':>9}"
        )
        print(hdr)
        for rate in rates:
            count = int(rate * duration)
            base = await run_baseline(pub, rate, count)
            cli = await run_client(pub, rate, count)
            for name, r in (("baseline", base), ("client", cli)):
                lost = r["sent"] - r["received"]
                ratio = _pct(r["recv_ms"], 50) / _pct(base["recv_ms"], 50)
                print(
                    f"{rate:6.0f} {name:>8} {r['sent']:6d} {r['received']:6d} {lost:5d} "
                    f"{_pct(r['recv_ms'], 50):7.3f}ms {_pct(r['recv_ms'], 99):5.2f}ms "
                    f"{_ms(r['listener_ms'], 50):>10} {_ms(r['listener_ms'], 99):>7} "
                    f"{ratio:9.2f}"
                )
            if not cli["in_order"] or cli.get("bad"):
                print(f"  client: in order {cli['in_order']}, bad payloads {cli.get('bad')}")
            if rate <= 240 and cli["received"] != cli["sent"]:
                ok = False
        cost = decode_cost()
        base_us = cost["rosbags_deserialize_us"]
        print("decode cost per sample (median of 7 x 3000):")
        for k, v in cost.items():
            print(f"  {k:24s} {v:7.2f} us  ({v / base_us:4.2f}x rosbags alone)")
    finally:
        pub.close()
    print("target 240 Hz without loss:", "MET" if ok else "MISSED")
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", type=float, nargs="+", default=[240.0, 500.0])
    p.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    p.add_argument(
        "--sources", nargs="+", default=["zenoh", "ros2", "motioncapture"],
        choices=["zenoh", "ros2", "motioncapture"], help="mocap sources to measure",
    )  # fmt: skip
    p.add_argument("--publish", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.publish:
        publish(args.publish)
        return 0
    return asyncio.run(main_async(args.rates, args.duration, args.sources))


if __name__ == "__main__":
    raise SystemExit(main())
