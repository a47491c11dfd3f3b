"""Benchmark: mocap ingest per source on loopback (target: 240 Hz without loss).

Every publisher numbers its samples (frame ``k`` = 0 .. N-1, carried in the pose itself), and
a sample counts as received only if its number arrived: lost = N - distinct numbers received,
so a duplicate never hides a loss.

Per source, through the same ``gcs.mocap.client.MocapClient`` (decode, frame change, state, one
recorder, an asyncio listener), with the GCS's interpreter idle and then ``busy`` (its event
loop holds the interpreter 10 ms in every 1/30 s, so every other thread of the GCS waits):

- ``zenoh``: the publisher process below (this script with ``--publish``) sends
  ``geometry_msgs/PoseStamped`` CDR on absolute deadlines, stamped with its
  ``time.monotonic()`` (the same system-wide clock as the receiver's on Linux);
- ``ros2``: ``tools.dds_mocap publish`` in another process (cyclonedds, ROS 2 names, sensor-data
  QoS, DDS kept on loopback, unicast), stamped with its ``time.monotonic()``;
- ``motioncapture``: the tests' fake OptiTrack NatNet server in another process (timed sends
  as a Motive server's, never two back-to-back), read by the motioncapture bindings in the
  source's reader process; latency is from that process's receive (no source stamp). The
  baseline ``mc-thread``: the bindings read by a thread of this process, as a reader inside
  the GCS would (not part of the target).

Every publisher sends the same circle (ENU, 1 m radius, 1.5 m up, a = 0.5 k / rate rad).

Printed per run: sent / received / lost, latency p50 / p99 from the stamp to the recorder.
Then, for Zenoh alone: a bare Zenoh subscriber callback that only reads the stamp (transport
alone) against the client (and its asyncio listener), with the client/baseline latency ratio,
and the decode cost per sample (medians over repeats) against rosbags' deserialisation alone.

    python -m tools.bench_mocap [--rates 240 500] [--duration 10]
        [--sources zenoh ros2 motioncapture]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import socket
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

KEY = "bench/mocap/pose"
LOADS = ("idle", "busy")


def _pose_cdr(ts, t_ns: int, k: int, rate: float) -> bytes:
    """Sample ``k`` of the circle every publisher here sends (ENU, 1 m radius, 1.5 m up,
    a = 0.5 k / rate rad: a plausible motion, so the client's checks accept every sample)."""
    a = 0.5 * k / rate
    T = ts.types
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
            frame_id="world",
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=math.cos(a), y=math.sin(a), z=1.5),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    return bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def _x_offset() -> int:
    """Where ``pose.position.x`` (then ``y``) sits in :func:`_pose_cdr`'s bytes."""
    from rosbags.typesys import Stores, get_typestore

    return _pose_cdr(get_typestore(Stores.ROS2_JAZZY), 0, 0, 1.0).index(struct.pack("<d", 1.0))


def circle_frames(x: np.ndarray, y: np.ndarray, rate: float) -> np.ndarray:
    """Frame numbers of the publishers' circle from ENU ``x, y`` (shape (n,))."""
    from tests.tools.natnet_server import circle_frames  # not in the publisher process

    return circle_frames(x, y, rate)


def _circle_frames(trace, rate: float) -> np.ndarray:
    """Frame numbers of the publishers' circle (ENU x = cos a, y = sin a, a = 0.5 k / rate),
    read from the NED trace (n = y, e = x)."""
    return circle_frames(trace.pos[:, 1], trace.pos[:, 0], rate)


def tally(k: np.ndarray, sent: int) -> dict:
    """Received / lost / duplicated / in order, from the frame numbers ``k`` (shape (n,), in
    arrival order) of ``sent`` samples numbered 0 .. sent-1."""
    k = np.asarray(k, dtype=int)
    got = np.unique(k[(k >= 0) & (k < sent)])
    dup = len(k) - len(np.unique(k))
    in_order = bool(np.all(np.diff(k) > 0))
    return {"sent": sent, "received": len(k), "lost": sent - len(got), "dup": dup,
            "in_order": in_order}  # fmt: skip


@contextlib.asynccontextmanager
async def load(kind: str):
    """``busy``: while the block runs, the event loop holds this process's interpreter for
    10 ms in every 1/30 s (work that keeps the GIL, such as a solver call or a redraw);
    ``idle``: nothing. The hold is libc's ``usleep`` called through ``ctypes.PyDLL``, which
    keeps the GIL: it stalls this process's other threads as pure Python would, without
    taking a CPU from the publishers' processes, whose timing is not what is measured."""
    import ctypes

    hold = ctypes.PyDLL(None).usleep
    stop = asyncio.Event()

    async def spin() -> None:
        t = time.perf_counter()
        while not stop.is_set():
            hold(10_000)
            t += 1 / 30
            await asyncio.sleep(max(0.0, t - time.perf_counter()))

    task = asyncio.create_task(spin()) if kind == "busy" else None
    try:
        yield
    finally:
        stop.set()
        if task is not None:
            await task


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
        _pose_cdr(ts, 0, 0, 1.0)  # rosbags generates its serialiser on first use (~0.2 s)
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
                pub.put(_pose_cdr(ts, time.monotonic_ns(), k, rate))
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

    from gcs.mocap.client import zenoh_config

    lat: list[float] = []
    xy: list[tuple[float, float]] = []
    x_at = _x_offset()

    def cb(sample) -> None:
        t = time.monotonic_ns()
        payload = sample.payload.to_bytes()
        sec, nsec = struct.unpack_from("<iI", payload, 4)
        lat.append((t - (sec * 10**9 + nsec)) * 1e-6)
        xy.append(struct.unpack_from("<2d", payload, x_at))

    session = await asyncio.to_thread(zenoh.open, zenoh_config([pub.endpoint], False))
    sub = session.declare_subscriber(KEY, cb)
    sent = await pub.run(rate, count)
    await asyncio.sleep(0.5)
    sub.undeclare()
    session.close()
    x, y = np.array(xy).reshape(-1, 2).T
    return {**tally(circle_frames(x, y, rate), sent), "recv_ms": lat, "listener_ms": []}


async def run_client(pub: Publisher, rate: float, count: int, kind: str = "idle") -> dict:
    from gcs.mocap.client import MocapClient

    listener_ms: list[float] = []

    def on_sample(s) -> None:
        listener_ms.append((time.monotonic() - s.t_source) * 1e3)

    async with MocapClient([pub.endpoint], KEY, "ros2-posestamped", "enu", 0.1) as mc:
        mc.add_listener(on_sample)
        rec = mc.record()
        async with load(kind):
            sent = await pub.run(rate, count)
        await asyncio.sleep(0.5)
        trace = rec.stop()
        stats = mc.stats
    return {
        **tally(_circle_frames(trace, rate), sent),
        "recv_ms": list((trace.t - trace.t_source) * 1e3),
        "listener_ms": listener_ms,
        "bad": stats.bad,
    }


def _decode_convert(mf, payload: bytes):
    raw = mf.decode("ros2-posestamped", KEY, payload)
    return mf.enu_to_ned(raw.pos, raw.q)


def decode_cost(repeats: int = 7, n: int = 3000) -> dict[str, float]:
    """Median cost per sample [us]: rosbags deserialisation alone, decode + ENU->NED, and the
    client's full ingest (decode, convert, checks, state, one recorder) of a 240 Hz stream the
    checks accept."""
    from gcs.mocap import formats as mf
    from gcs.mocap.client import MocapClient

    ts = mf.typestore()
    payload = _pose_cdr(ts, 123_456_789, 1, 240.0)
    stream = iter([(_pose_cdr(ts, i * 10**9 // 240, i, 240.0), i / 240 + 0.001)
                   for i in range(repeats * n)])  # fmt: skip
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
        "ingest_us": bench(lambda: mc.ingest(KEY, (it := next(stream))[0], None, it[1])),
    }
    rec.stop()
    return out


async def run_ros2(rate: float, count: int, kind: str) -> dict:
    """``count`` poses at ``rate`` from a DDS publisher process through the ros2 source."""
    import os
    import types

    from gcs.mocap.sources import LOOPBACK_CYCLONEDDS, make_client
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
        async with load(kind):
            out, _ = await asyncio.to_thread(proc.communicate)
        await asyncio.sleep(0.5)
        trace = rec.stop()
    finally:
        await client.stop()
    sent = int(out.split()[-1]) if "published" in out else 0
    return {**tally(_circle_frames(trace, rate), sent), "bad": client.stats.bad,
            "recv_ms": list((trace.t - trace.t_source) * 1e3)}  # fmt: skip


def natnet_server(rate: float, count: int) -> tuple[subprocess.Popen, int]:
    """The fake OptiTrack server process (``count`` frames at ``rate``) and its command port."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.tools.natnet_server", "--rate", str(rate), "--count",
         str(count)],
        stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1],
    )  # fmt: skip
    return proc, int(proc.stdout.readline().split()[2].split("=")[1])


def _server_summary(out: str) -> tuple[int, str]:
    """Frames sent and a note (late frames, closest sends) from the server's last line."""
    words = out.split()
    if "sent" not in words:
        return 0, ", server said nothing"
    late, closest = words[words.index("late") + 1], float(words[words.index("closest") + 1])
    return int(words[words.index("sent") + 1]), f", server late {late}, closest {closest:.2f} ms"


async def run_motioncapture(rate: float, count: int, kind: str) -> dict:
    """``count`` NatNet frames at ``rate`` from the fake OptiTrack server through the
    motioncapture source (its reader process)."""
    import types

    from gcs.mocap.sources import make_client

    proc, port = natnet_server(rate, count)
    mc = types.SimpleNamespace(
        source="motioncapture", system="optitrack", rigid_body="cf1",
        hostname=f"127.0.0.1:{port}", frame="enu", max_age_s=0.1,
    )  # fmt: skip
    client = make_client(mc)
    await client.start()
    try:
        rec = client.record()
        async with load(kind):
            out, _ = await asyncio.to_thread(proc.communicate)
        await asyncio.sleep(0.5)
        trace = rec.stop()
    finally:
        await client.stop()
    sent, note = _server_summary(out)
    return {**tally(_circle_frames(trace, rate), sent), "bad": client.stats.bad,
            "recv_ms": list((trace.t - trace.t_source) * 1e3), "note": note}  # fmt: skip


async def run_bindings_thread(rate: float, count: int, kind: str) -> dict:
    """Baseline for ``motioncapture``: the bindings read by a thread of this process (frame
    number of each pose only, no client), as a reader inside the GCS would."""
    import threading

    import motioncapture

    proc, port = natnet_server(rate, count)
    mc = await asyncio.to_thread(
        motioncapture.connect, "optitrack", {"hostname": "127.0.0.1", "port_command": str(port)}
    )
    xy: list[tuple[float, float]] = []
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            mc.waitForNextFrame()
            p = mc.rigidBodies["cf1"].position
            xy.append((p[0], p[1]))

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    async with load(kind):
        out, _ = await asyncio.to_thread(proc.communicate)
    await asyncio.sleep(0.5)
    stop.set()  # the thread stays in waitForNextFrame: a daemon, left behind
    sent, note = _server_summary(out)
    x, y = np.array(xy).reshape(-1, 2).T
    return {**tally(circle_frames(x, y, rate), sent), "bad": 0, "recv_ms": [], "note": note}


async def per_source(sources: list[str], rates: list[float], duration: float) -> bool:
    """Print a row per source, rate and load; True when 240 Hz (and below) lost nothing."""
    print(f"mocap ingest per source, {duration:g} s per run, lost counted by frame number")
    print(f"{'rate':>6} {'source':>13} {'load':>5} {'sent':>6} {'recv':>6} {'lost':>5} "
          f"{'recv p50':>9} {'p99':>7}")  # fmt: skip
    ok = True
    pub = Publisher() if "zenoh" in sources else None
    runs = {"zenoh": lambda *a: run_client(pub, *a), "ros2": run_ros2,
            "motioncapture": run_motioncapture, "mc-thread": run_bindings_thread}  # fmt: skip
    if "motioncapture" in sources:
        sources = [*sources, "mc-thread"]
    try:
        for source in (s for s in runs if s in sources):
            for rate in rates:
                for kind in LOADS:
                    r = await runs[source](rate, int(rate * duration), kind)
                    lat = f"{_ms(r['recv_ms'], 50):>9} {_ms(r['recv_ms'], 99):>7}"
                    print(f"{rate:6.0f} {source:>13} {kind:>5} {r['sent']:6d} {r['received']:6d} "
                          f"{r['lost']:5d} {lat}  in order {r['in_order']}, dup {r['dup']}, "
                          f"bad {r['bad']}{r.get('note', '')}")  # fmt: skip
                    if source != "mc-thread":  # the baseline
                        ok &= not (rate <= 240 and (r["lost"] or r["sent"] != int(rate * duration)))
    finally:
        if pub is not None:
            pub.close()
    return ok


async def zenoh_transport(rates: list[float], duration: float) -> bool:
    """The Zenoh client against a bare subscriber; True when 240 Hz (and below) lost nothing."""
    ok = True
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
                ratio = _pct(r["recv_ms"], 50) / _pct(base["recv_ms"], 50)
                print(
                    f"{rate:6.0f} {name:>8} {r['sent']:6d} {r['received']:6d} {r['lost']:5d} "
                    f"{_pct(r['recv_ms'], 50):7.3f}ms {_pct(r['recv_ms'], 99):5.2f}ms "
                    f"{_ms(r['listener_ms'], 50):>10} {_ms(r['listener_ms'], 99):>7} "
                    f"{ratio:9.2f}"
                )
            if not cli["in_order"] or cli.get("bad") or cli["dup"]:
                print(f"  client: in order {cli['in_order']}, dup {cli['dup']}, bad {cli['bad']}")
            ok &= not (rate <= 240 and cli["lost"])
    finally:
        pub.close()
    cost = decode_cost()
    base_us = cost["rosbags_deserialize_us"]
    print("decode cost per sample (median of 7 x 3000):")
    for k, v in cost.items():
        print(f"  {k:24s} {v:7.2f} us  ({v / base_us:4.2f}x rosbags alone)")
    return ok


async def main_async(rates: list[float], duration: float, sources: list[str]) -> int:
    ok = await per_source(sources, rates, duration)
    if "zenoh" in sources:
        ok &= await zenoh_transport(rates, duration)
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
