"""The ros2 and motioncapture mocap sources against real peers in other processes: a
cyclonedds publisher (ROS 2 names, types and sensor-data QoS) on loopback with multicast off,
and a fake OptiTrack NatNet server (unicast, loopback) that the motioncapture bindings'
OptiTrack backend connects to. Both feed MocapClient.feed -> ingest like Zenoh."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from fly_helpers import run_gcs

from gcs.mocap.client import MocapError
from gcs.mocap.sources import LOOPBACK_CYCLONEDDS, make_client
from gcs.simproc import free_dds_domain
from mission.config import ConfigError, load_config
from tests.tools.natnet_server import circle_frames, circle_pose

REPO_ARGS = {"cwd": str(__import__("pathlib").Path(__file__).resolve().parents[3])}
TOPIC = "/vrpn_mocap/cf1/pose"


@pytest.fixture
def dds_domain(monkeypatch) -> int:
    """A free DDS domain, DDS kept on loopback (unicast peers) for this process and children."""
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_CYCLONEDDS)
    return free_dds_domain(7)


def publisher(domain: int, count: int, rate: float = 240.0, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.dds_mocap", "publish", "--topic", TOPIC, "--domain",
         str(domain), "--rate", str(rate), "--count", str(count), "--wait-reader", "15", *extra],
        stdout=subprocess.PIPE, text=True, **REPO_ARGS,
    )  # fmt: skip


def circle_ned(t_source: np.ndarray) -> np.ndarray:
    """The publisher's ENU circle (a = 0.5 (t - 1)) in NED: (sin a, cos a, -1.5)."""
    a = 0.5 * (t_source - 1.0)
    return np.column_stack([np.sin(a), np.cos(a), np.full_like(a, -1.5)])


async def test_ros2_source_receives_every_pose_of_a_dds_publisher_at_240_hz(dds_domain):
    cfg = load_config(
        "", {"mocap.source": "ros2", "mocap.topic": TOPIC, "mocap.domain_id": dds_domain}
    )
    client = make_client(cfg.mocap)
    await client.start()
    try:
        rec = client.record()
        proc = publisher(dds_domain, 480)
        out, _ = await asyncio.to_thread(proc.communicate, timeout=60)
        assert "dds_mocap published 480" in out
        await asyncio.sleep(0.2)
        trace = rec.stop()
    finally:
        await client.stop()
    assert len(trace) == 480 and client.stats.bad == 0
    np.testing.assert_allclose(np.diff(trace.t_source), 1 / 240, atol=1e-6)
    np.testing.assert_allclose(trace.pos, circle_ned(trace.t_source), atol=1e-9)
    # yaw a about ENU up is NED yaw 90 deg - a: q = (cos, 0, 0, sin) of (pi/2 - a) / 2
    half = (math.pi / 2 - 0.5 * (trace.t_source - 1.0)) / 2
    np.testing.assert_allclose(trace.q[:, 0], np.cos(half), atol=1e-9)
    np.testing.assert_allclose(trace.q[:, 3], np.sin(half), atol=1e-9)
    assert client.latest is not None and client.latest.key == "rt/vrpn_mocap/cf1/pose"


async def test_ros2_source_counts_bad_poses_and_keeps_going(dds_domain):
    cfg = load_config(
        "", {"mocap.source": "ros2", "mocap.topic": TOPIC, "mocap.domain_id": dds_domain}
    )
    client = make_client(cfg.mocap)
    await client.start()
    try:
        rec = client.record()
        proc = publisher(dds_domain, 100, 100.0, "--bad-every", "10")
        out, _ = await asyncio.to_thread(proc.communicate, timeout=60)
        await asyncio.sleep(0.2)
        trace = rec.stop()
    finally:
        await client.stop()
    assert "dds_mocap published 100" in out
    assert (client.stats.received, client.stats.bad, len(trace)) == (100, 10, 90)
    assert "non-finite" in (client.last_error or "")
    assert np.isfinite(trace.pos).all()


def test_ros2_config_names_the_bad_key():
    with pytest.raises(ConfigError, match=r"mocap\.format"):
        load_config("", {"mocap.source": "ros2", "mocap.format": "compact"})
    with pytest.raises(ConfigError, match=r"mocap\.domain_id"):
        load_config("", {"mocap.source": "ros2", "mocap.domain_id": 300})
    with pytest.raises(ConfigError, match=r"mocap\.hostname"):
        load_config("", {"mocap.source": "motioncapture", "mocap.rigid_body": "cf1"})


def mc_client(system: str, hostname: str):
    """A motioncapture-source MocapClient for rigid body cf1 of `system` at `hostname`."""
    cfg = load_config("", {
        "mocap.source": "motioncapture", "mocap.system": system,
        "mocap.hostname": hostname, "mocap.rigid_body": "cf1",
    })  # fmt: skip
    return make_client(cfg.mocap)


def natnet_server(*args: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.tools.natnet_server", *args],
        stdout=subprocess.PIPE, text=True, **REPO_ARGS,
    )  # fmt: skip
    line = proc.stdout.readline()
    assert line.startswith("natnet ready"), line
    return proc, int(line.split()[2].split("=")[1])


async def test_motioncapture_source_reads_an_optitrack_natnet_server():
    proc, port = natnet_server("--body", "cf1", "--rate", "120", "--count", "240",
                               "--drop-every", "60")  # fmt: skip
    try:
        client = mc_client("optitrack", f"127.0.0.1:{port}")
        await client.start()
        rec = client.record()
        out, _ = await asyncio.to_thread(proc.communicate, timeout=60)
        await asyncio.sleep(0.2)
        trace = rec.stop()
        await client.stop()
    finally:
        proc.kill()
    assert "natnet sent 240" in out
    # 4 frames without the tracked body: counted as bad, never fatal; libmotioncapture keeps
    # only the newest of frames that queue up, so a reader descheduled by a loaded computer
    # for more than a period skips one: allow a few
    assert 1 <= client.stats.bad <= 4, client.stats
    assert len(trace) >= 200, (len(trace), client.stats)
    # every pose is one the server sent (Z-up world as ENU -> NED), float32 on the wire, each
    # once and in order, stamped by the reader process on the GCS's clock
    k = circle_frames(trace.pos[:, 1], trace.pos[:, 0], 120.0)
    assert np.all(np.diff(k) > 0) and k[0] >= 0 and k[-1] < 240
    expect = np.array([circle_pose(int(i), 120.0)[0] for i in k])
    np.testing.assert_allclose(trace.pos, expect[:, [1, 0, 2]] * [1, 1, -1], atol=1e-6)
    assert set(range(59, 240, 60)).isdisjoint(k), "untracked frames must not become poses"
    assert np.all((trace.t_source <= trace.t) & (trace.t - trace.t_source < 1.0))


async def test_motioncapture_source_fails_clearly_without_a_server():
    client = mc_client("optitrack", "127.0.0.1:9")
    with pytest.raises(MocapError, match=r"no OptiTrack NatNet server answered at 127\.0\.0\.1:9"):
        await client.start()


CTRL_C = """
import asyncio, os, signal, sys
from mission.config import load_config
from gcs.mocap.sources import make_client

async def main():
    cfg = load_config("", {"mocap.source": "motioncapture", "mocap.system": "optitrack",
                           "mocap.hostname": sys.argv[1], "mocap.rigid_body": "cf1"})
    client = make_client(cfg.mocap)
    await client.start()
    got = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGINT, got.set)  # as gcs fly does
    os.killpg(os.getpgid(0), signal.SIGINT)  # a Ctrl-C at the terminal: the whole group
    await asyncio.wait_for(got.wait(), 5)
    await asyncio.sleep(0.3)
    n = client.stats.received
    await asyncio.sleep(0.5)
    print("poses after Ctrl-C:", client.stats.received - n, "bad:", client.stats.bad)
    await client.stop()

asyncio.run(main())
"""


async def test_motioncapture_reader_outlives_a_ctrl_c_so_a_landing_keeps_mocap():
    proc, port = natnet_server("--rate", "120", "--count", "1200")
    try:
        out = await asyncio.to_thread(
            subprocess.run, [sys.executable, "-c", CTRL_C, f"127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60, start_new_session=True, **REPO_ARGS,
        )  # fmt: skip
    finally:
        proc.kill()
        proc.wait()
    assert out.returncode == 0, out.stderr
    words = out.stdout.split()
    assert int(words[3]) >= 30 and words[5] == "0", out.stdout  # 0.5 s at 120 Hz: ~60


async def test_motioncapture_source_names_the_library_error_of_a_failed_connect():
    client = mc_client("qualisys", "127.0.0.1:9")
    with pytest.raises(MocapError, match=r"cannot connect to qualisys .* Error connecting QTM"):
        await client.start()
    assert not client.running


def test_the_readme_mocap_configs_load_and_build_their_source():
    import shlex

    from gcs.commands.mocap_echo import EXAMPLES
    from gcs.mocap.sources.motioncapture import MotionCaptureSource
    from gcs.mocap.sources.ros2 import Ros2Source
    from gcs.runner import parse_overrides

    readme = (__import__("pathlib").Path(__file__).resolve().parents[3] / "README.md").read_text()
    section = readme[readme.index("### Mocap") : readme.index("### Flight data out")]
    blocks = [b.split("```")[0] for b in section.split("```toml\n")[1:]]
    assert len(blocks) == 3
    kinds = []
    for text, (source, example) in zip(blocks, EXAMPLES.items(), strict=True):
        cfg = load_config(text)
        client = make_client(cfg.mocap)
        kinds.append(type(client.source).__name__ if client.source else "zenoh")
        if isinstance(client.source, Ros2Source):
            assert client.source.topic == "rt/vrpn_mocap/cf1/pose"
        if isinstance(client.source, MotionCaptureSource):
            assert client.source.connect_args() == {"hostname": "192.168.1.20",
                                                    "port_command": "1510"}  # fmt: skip
        # gcs mocap echo --help: the same configuration as --set keys, copy-paste for a shell
        words = shlex.split(example)
        sets = [words[i + 1] for i, w in enumerate(words) if w == "--set"]
        assert load_config("", parse_overrides(sets)).mocap == cfg.mocap, source
    assert kinds == ["zenoh", "Ros2Source", "MotionCaptureSource"]


async def test_echo_prints_the_poses_of_an_optitrack_server():
    """``gcs mocap echo`` through the motioncapture source, as an operator runs it."""
    proc, port = natnet_server("--rate", "120", "--count", "1200")
    try:
        out = await asyncio.to_thread(
            run_gcs, "mocap", "echo", "--set", "mocap.source=motioncapture", "--set",
            "mocap.system=optitrack", "--set", f"mocap.hostname=127.0.0.1:{port}", "--set",
            "mocap.rigid_body=cf1", "--count", "5", "--json", timeout=60,
        )  # fmt: skip
    finally:
        proc.kill()
        proc.wait()
    assert out.returncode == 0, out.stderr
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(rows) == 5
    for r in rows:  # the server's Z-up circle, 1.5 m up: NED radius 1, d = -1.5 (float32)
        assert abs(np.hypot(r["n"], r["e"]) - 1.0) < 1e-6 and abs(r["d"] + 1.5) < 1e-6
