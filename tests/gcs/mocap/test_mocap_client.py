"""MocapClient against a real Zenoh publisher session on loopback (free TCP port, multicast
scouting off). Each test takes about 0.3-1.5 s."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest
import zenoh
from test_mocap_formats import odometry_cdr, posestamped_cdr, yaw_pitch_roll_deg

from gcs.mocap.client import MocapClient, MocapError
from gcs.mocap.formats import encode_compact

pytestmark = pytest.mark.timeout(60)


UNSTAMPED = (0, 0)
"""A header stamp of zero: the pose carries no source time (repeated payloads stay plausible)."""
STEP = 0.01
"""Metres per sample of the streamed test path (a plausible 2.4 m/s at 240 Hz)."""


def stream_pose(k: int) -> bytes:
    """Sample k of a 240 Hz stream: x_enu = k * STEP, stamped 12 s + (k + 1) * 4 ms."""
    return posestamped_cdr(
        (k * STEP, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), stamp=(12, (k + 1) * 4_000_000)
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def publisher():
    """A Zenoh peer listening on a free loopback port: yields (endpoint, session)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    yield endpoint, session
    session.close()


async def publish_until(pub, payload, cond, attachment=None, timeout=5.0, period=0.01):
    """Put ``payload`` every ``period`` s until ``cond()`` (subscriptions take a moment to
    propagate)."""
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "no sample arrived"
        pub.put(payload, attachment=attachment)
        await asyncio.sleep(period)


async def test_posestamped_decoded_and_converted_to_ned(publisher) -> None:
    endpoint, session = publisher
    pub = session.declare_publisher("mocap/cf1/pose")
    async with MocapClient([endpoint], "mocap/*/pose", "ros2-posestamped", "enu", 0.2) as mc:
        t_before = time.monotonic()
        payload = posestamped_cdr((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), stamp=(7, 500_000_000))
        await publish_until(pub, payload, lambda: mc.latest is not None)
        s = mc.latest
        assert t_before <= s.t <= time.monotonic()
        np.testing.assert_allclose(s.pos, (2.0, 1.0, -3.0))
        np.testing.assert_allclose(yaw_pitch_roll_deg(s.q), (90.0, 0.0, 0.0), atol=1e-9)
        assert s.t_source == pytest.approx(7.5)
        assert s.key == "mocap/cf1/pose"
        with pytest.raises(ValueError, match="read-only"):
            s.pos[0] = 0.0  # shared by every listener and recorder
        assert mc.stats.bad == 0
        assert await mc.wait_for_sample(1.0) is mc.latest


async def test_rate_and_age(publisher) -> None:
    endpoint, session = publisher
    pub = session.declare_publisher("mocap/vehicle/pose")
    payload = posestamped_cdr((0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), stamp=UNSTAMPED)
    async with MocapClient(
        [endpoint], "mocap/vehicle/pose", max_age_s=0.1, rate_window_s=1.0
    ) as mc:
        assert mc.age_s() == math.inf and not mc.is_fresh() and mc.rate_hz == 0.0
        await publish_until(pub, payload, lambda: mc.latest is not None)
        # 100 Hz for 1.2 s on absolute deadlines
        t0 = time.monotonic()
        for k in range(120):
            pub.put(payload)
            await asyncio.sleep(max(0.0, t0 + (k + 1) * 0.01 - time.monotonic()))
        assert 80.0 <= mc.rate_hz <= 120.0
        assert mc.age_s() < 0.1 and mc.is_fresh()
        await asyncio.sleep(0.3)
        assert mc.age_s() >= 0.3 and not mc.is_fresh()
        assert mc.age_s(now=mc.latest.t + 0.05) == pytest.approx(0.05)
        await asyncio.sleep(1.1)
        assert mc.rate_hz == 0.0  # the window holds no sample any more


async def test_rmw_zenoh_key_form_attachment_and_seq_gaps(publisher) -> None:
    endpoint, session = publisher
    key = "0/vrpn_mocap/cf1/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_5d8c4a"
    pub = session.declare_publisher(key)
    other = session.declare_publisher("0/vrpn_mocap/cf1/pose/twist/x/y")  # must not match
    gid = bytes(range(16))

    def att(seq: int) -> bytes:
        return struct.pack("<qqB", seq, time.time_ns(), 16) + gid

    async with MocapClient([endpoint], "0/vrpn_mocap/cf1/pose", "rmw-zenoh", "enu", 0.2) as mc:
        assert mc.sub_key == "0/vrpn_mocap/cf1/pose/*/*"
        payload = posestamped_cdr((0.5, -1.0, 2.0), (1.0, 0.0, 0.0, 0.0), stamp=UNSTAMPED)
        await publish_until(pub, payload, lambda: mc.latest is not None, attachment=att(1))
        base = mc.latest.seq
        assert base == 1
        n0 = mc.stats.decoded
        for seq in (2, 3, 6, 7):  # 4 and 5 lost
            pub.put(payload, attachment=att(seq))
            other.put(b"not a pose")
        await asyncio.sleep(0.3)
        assert mc.stats.decoded == n0 + 4
        assert mc.stats.seq_gaps == 2
        assert mc.stats.bad == 0
        np.testing.assert_allclose(mc.latest.pos, (-1.0, 0.5, -2.0))
        assert mc.latest.seq == 7


async def test_rmw_zenoh_odometry(publisher) -> None:
    endpoint, session = publisher
    pub = session.declare_publisher("3/odom/nav_msgs::msg::dds_::Odometry_/TypeHashNotSupported")
    async with MocapClient([endpoint], "3/odom", "rmw-zenoh", "enu", 0.2) as mc:
        await publish_until(
            pub, odometry_cdr((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0)), lambda: mc.latest is not None
        )
        np.testing.assert_allclose(mc.latest.pos, (2.0, 1.0, -3.0))
        assert mc.latest.seq is None  # no attachment: still decoded


async def test_compact_format_in_ned(publisher) -> None:
    endpoint, session = publisher
    pub = session.declare_publisher("lab/drone/pose")
    s = math.sqrt(0.5)
    async with MocapClient([endpoint], "lab/drone/pose", "compact", "ned", 0.2) as mc:
        payload = encode_compact(2_000_000_001, (1.0, 2.0, -1.5), (s, 0.0, 0.0, s))
        await publish_until(pub, payload, lambda: mc.latest is not None)
        np.testing.assert_allclose(mc.latest.pos, (1.0, 2.0, -1.5))  # taken as is
        np.testing.assert_allclose(mc.latest.q, (s, 0.0, 0.0, s))
        assert mc.latest.t_source == pytest.approx(2.000000001)


async def test_malformed_payloads_are_counted_not_fatal(publisher) -> None:
    endpoint, session = publisher
    pub = session.declare_publisher("mocap/vehicle/pose")
    good = posestamped_cdr((1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), stamp=UNSTAMPED)
    bad = [
        b"",
        b"garbage",
        good[:30],
        posestamped_cdr((math.nan, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        encode_compact(0, (0, 0, 0), (1, 0, 0, 0)),
    ]
    async with MocapClient([endpoint], "mocap/vehicle/pose") as mc:
        calls = []

        def broken_listener(sample) -> None:
            calls.append(sample)
            raise RuntimeError("listener bug")

        mc.add_listener(broken_listener)
        await publish_until(pub, good, lambda: mc.latest is not None)
        n_good = mc.stats.decoded
        for b in bad:
            pub.put(b)
            pub.put(good)
        pub.delete()  # a DELETE sample is not a pose and not an error
        await asyncio.sleep(0.3)
        assert mc.stats.bad == len(bad)
        assert mc.stats.decoded == n_good + len(bad)
        assert mc.stats.received == mc.stats.decoded + mc.stats.bad
        assert mc.last_error
        assert len(calls) == mc.stats.decoded == mc.stats.listener_errors
        np.testing.assert_allclose(mc.latest.pos, (0.0, 1.0, 0.0))


async def test_listeners_on_loop_and_recording_lossless(publisher) -> None:
    endpoint, session = publisher
    pub = session.declare_publisher(
        "mocap/vehicle/pose", congestion_control=zenoh.CongestionControl.BLOCK
    )
    async with MocapClient([endpoint], "mocap/vehicle/pose") as mc:
        await publish_until(pub, stream_pose(-1), lambda: mc.latest is not None)
        seen: list[tuple[int, float]] = []
        loop_thread = threading.get_ident()
        remove = mc.add_listener(lambda s: seen.append((threading.get_ident(), s.pos[1])))
        rec = mc.record()
        n = 240
        t0 = time.monotonic()
        for k in range(n):  # 240 Hz for 1 s; x_enu = k cm is e_ned = k cm
            pub.put(stream_pose(k))
            await asyncio.sleep(max(0.0, t0 + (k + 1) / 240 - time.monotonic()))
        deadline = time.monotonic() + 3.0
        while len(rec) < n and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        trace = rec.stop()
        assert len(trace) == n
        np.testing.assert_array_equal(trace.pos[:, 1], STEP * np.arange(n))
        assert np.all(np.diff(trace.t) >= 0)
        assert trace.q.shape == (n, 4) and np.isfinite(trace.t_source).all()
        await asyncio.sleep(0.1)
        assert [v for _, v in seen] == list(STEP * np.arange(n))
        assert {tid for tid, _ in seen} == {loop_thread}
        remove()
        pub.put(posestamped_cdr((-1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
        await asyncio.sleep(0.2)
        assert len(seen) == n and len(trace) == n


async def test_recording_lossless_while_the_event_loop_is_blocked(publisher) -> None:
    endpoint, session = publisher
    pub = session.declare_publisher(
        "mocap/vehicle/pose", congestion_control=zenoh.CongestionControl.BLOCK
    )
    async with MocapClient([endpoint], "mocap/vehicle/pose") as mc:
        await publish_until(pub, stream_pose(-1), lambda: mc.latest is not None)
        seen: list[float] = []
        mc.add_listener(lambda s: seen.append(s.pos[1]))
        rec = mc.record()
        n = 240
        payloads = [stream_pose(k) for k in range(n)]

        def stream() -> None:  # 240 Hz for 1 s from another thread
            t0 = time.monotonic()
            for k, p in enumerate(payloads):
                pub.put(p)
                time.sleep(max(0.0, t0 + (k + 1) / 240 - time.monotonic()))

        th = threading.Thread(target=stream)
        th.start()
        time.sleep(1.2)  # the event loop is blocked (a slow step) for the whole stream
        assert len(rec) >= n // 2  # recorded on the Zenoh thread meanwhile
        assert seen == []  # listeners run on the loop: none yet
        th.join()
        deadline = time.monotonic() + 3.0
        while len(seen) < n and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        trace = rec.stop()
        assert len(trace) == n
        np.testing.assert_array_equal(trace.pos[:, 1], STEP * np.arange(n))
        assert seen == list(STEP * np.arange(n))  # delivered late, in order, none lost


async def test_unreachable_endpoint_and_timeout() -> None:
    port = free_port()
    mc = MocapClient([f"tcp/127.0.0.1:{port}"], "mocap/x", connect_timeout_s=0.5)
    with pytest.raises(MocapError, match="cannot reach Zenoh"):
        await mc.start()


async def test_wait_for_sample_times_out_with_key(publisher) -> None:
    endpoint, _ = publisher
    async with MocapClient([endpoint], "mocap/nobody/pose") as mc:
        with pytest.raises(MocapError, match="mocap/nobody/pose"):
            await mc.wait_for_sample(0.3)


def test_constructor_validates_arguments() -> None:
    with pytest.raises(ValueError, match="fmt"):
        MocapClient(["tcp/127.0.0.1:1"], "k", fmt="json")
    with pytest.raises(ValueError, match="frame"):
        MocapClient(["tcp/127.0.0.1:1"], "k", frame="nwu")
    with pytest.raises(ValueError, match="max_age_s"):
        MocapClient(["tcp/127.0.0.1:1"], "k", max_age_s=0)
    with pytest.raises(ValueError, match="endpoints"):
        MocapClient([], "k")
