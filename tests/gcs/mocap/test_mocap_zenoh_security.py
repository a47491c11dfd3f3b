"""Mocap over real Zenoh sessions on loopback (free ports, multicast off): a TLS session with a
generated certificate (`mocap.zenoh_config`), a plain client refused, a spoofing second
publisher detected, publishers told apart by Zenoh source info."""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import time

import numpy as np
import pytest
import zenoh
from test_mocap_client import free_port
from test_mocap_formats import posestamped_cdr

from gcs.mocap.client import MocapClient, MocapError

pytestmark = pytest.mark.timeout(60)
KEY = "mocap/vehicle/pose"
Q = (1.0, 0.0, 0.0, 0.0)


def pose(k: int, dx: float = 0.0) -> bytes:
    """Sample k of a 100 Hz hover at ENU (dx, 0.001 k, 1) m, stamped 1000 s + k / 100 s."""
    return posestamped_cdr((dx, 0.001 * k, 1.0), Q, stamp=(1000 + k // 100, (k % 100) * 10**7))


def open_peer(listen: str, extra: dict | None = None):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in (extra or {}).items():
        conf.insert_json5(key, json.dumps(value))
    return zenoh.open(conf)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    """A CA and a server certificate for localhost / 127.0.0.1 (openssl, EC P-256)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed")
    d = tmp_path_factory.mktemp("tls")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]

    def run(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=ca")
    run("req", *ec, "-keyout", "srv.key", "-out", "srv.csr", "-subj", "/CN=localhost")
    (d / "ext").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "extendedKeyUsage=serverAuth\n"
    )
    run("x509", "-req", "-in", "srv.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "srv.pem", "-days", "2", "-extfile", "ext")  # fmt: skip
    return d


async def publish_until(pub, cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    k = 0
    while not cond():
        assert time.monotonic() < deadline, "no sample arrived"
        pub.put(pose(k))
        k += 1
        await asyncio.sleep(0.01)
    return k


async def test_tls_session_works_and_a_plain_client_is_refused(certs, tmp_path) -> None:
    port = free_port()
    server = open_peer(
        f"tls/localhost:{port}",
        {
            "transport/link/tls/listen_private_key": str(certs / "srv.key"),
            "transport/link/tls/listen_certificate": str(certs / "srv.pem"),
        },
    )
    try:
        cfg = tmp_path / "zenoh.json5"
        cfg.write_text(  # as a user writes it (JSON5: comments, unquoted keys)
            "{\n  // the lab's CA\n  transport: { link: { tls: { root_ca_certificate: "
            + json.dumps(str(certs / "ca.pem"))
            + " } } },\n}\n"
        )
        pub = server.declare_publisher(KEY)
        async with MocapClient([f"tls/localhost:{port}"], KEY, zenoh_config=str(cfg)) as mc:
            await publish_until(pub, lambda: mc.latest is not None)
            np.testing.assert_allclose(mc.latest.pos[2], -1.0)
        plain = MocapClient([f"tcp/127.0.0.1:{port}"], KEY, connect_timeout_s=0.3)
        with pytest.raises(MocapError, match="cannot reach Zenoh"):
            await plain.start()
        no_ca = MocapClient([f"tls/localhost:{port}"], KEY, connect_timeout_s=0.3)
        with pytest.raises(MocapError, match="cannot reach Zenoh"):
            await no_ca.start()  # the self-made CA is not trusted without the file
    finally:
        server.close()


async def test_zenoh_config_errors_name_the_key_not_the_content(tmp_path) -> None:
    bad = tmp_path / "zenoh.json5"
    bad.write_text("{ secret_password: 'hunter2', ")
    for path, why in ((bad, "not a valid Zenoh configuration"), (tmp_path / "nope", "cannot")):
        mc = MocapClient(["tcp/127.0.0.1:1"], KEY, zenoh_config=str(path))
        with pytest.raises(MocapError, match=r"mocap\.zenoh_config") as info:
            await mc.start()
        assert why in str(info.value) and "hunter2" not in str(info.value)


async def test_a_spoofer_republishing_03_m_off_is_detected_and_never_recorded() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    real, spoof = open_peer(endpoint), None
    try:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        spoof = zenoh.open(conf)
        pub, fake = real.declare_publisher(KEY), spoof.declare_publisher(KEY)
        async with MocapClient([endpoint], KEY) as mc:
            k = await publish_until(pub, lambda: mc.latest is not None)
            rec = mc.record()
            for i in range(k, k + 50):  # 0.5 s: each real pose republished 0.3 m off
                pub.put(pose(i))
                await asyncio.sleep(0.002)
                fake.put(pose(i, dx=0.3))
                await asyncio.sleep(0.008)
            await asyncio.sleep(0.2)
            trace = rec.stop()
            assert mc.alarm is not None
            assert mc.stats.duplicate + mc.stats.rejected >= 40
            assert len(trace) >= 40 and np.allclose(trace.pos[:, 1], 0.0)  # east = x_enu = 0
    finally:
        real.close()
        if spoof is not None:
            spoof.close()


async def test_publishers_with_source_info_are_told_apart_and_one_can_be_pinned() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_peer(endpoint)
    try:
        a, b = session.declare_publisher(KEY), session.declare_publisher(KEY)

        def put(pub, k, sn):
            pub.put(pose(k), source_info=zenoh.SourceInfo(pub.id, sn))

        pinned = f"{a.id.zid}/{a.id.eid}"
        async with (
            MocapClient([endpoint], KEY) as open_mc,
            MocapClient([endpoint], KEY, limits=_pin(pinned)) as pinned_mc,
        ):
            deadline = time.monotonic() + 5.0
            k = 0
            while open_mc.latest is None or pinned_mc.latest is None:
                assert time.monotonic() < deadline
                put(a, k, k)
                k += 1
                await asyncio.sleep(0.01)
            assert open_mc.alarm is None
            for i in range(k, k + 5):
                put(a, i, i)
                put(b, i + 1000, i)  # another publisher, plausible poses of its own clock
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.2)
            assert "more than one publisher" in open_mc.alarm
            assert pinned_mc.alarm is None and pinned_mc.stats.rejected == 5
            assert pinned in pinned_mc.plausibility.publishers
    finally:
        session.close()


def _pin(publisher: str):
    from gcs.mocap.checks import Limits

    return Limits(publisher=publisher)


@pytest.mark.integration
@pytest.mark.timeout(150)
async def test_a_03_m_spoof_during_a_trial_aborts_it_and_lands(tmp_path) -> None:
    """The red team's case in flight: a second publisher on the simulator's Zenoh republishes
    every pose 0.3 m off. The trial is aborted (mocap implausible), the vehicle lands, and no
    spoofed pose was recorded or used."""
    from fly_helpers import flying

    async with flying(tmp_path, 2) as c:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([c.sim.endpoints.zenoh_endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        spoofer = zenoh.open(conf)
        fake = spoofer.declare_publisher(c.cfg.mocap.key)
        spoofed = []

        def spoof(sample) -> None:  # after every real pose: the same pose 0.3 m north
            if c.phase == "trial":
                p = sample.pos  # NED; published as ENU (x = e, y = n, z = -d)
                fake.put(posestamped_cdr((p[1], p[0] + 0.3, -p[2]), Q, stamp=(0, 0)))
                spoofed.append(sample.t)

        c.mocap.add_listener(spoof)
        try:
            results = await c.run()
        finally:
            spoofer.close()
        assert spoofed, "the spoofer never ran"
        assert len(results) == 1
        assert results[0].status.startswith("aborted: mocap implausible: "), results[0].status
        assert c.mocap.stats.rejected >= 5 and c.mocap.alarm is not None
        assert c.phase == "landed"
        recorded = [f / "mocap.npz" for f in [*c.session.interrupted(), c.session.trial_dir(0)]]
        recorded = [f for f in recorded if f.is_file()]
        assert recorded
        for f in recorded:  # the aborted trial's recording: only real poses, no 0.3 m jumps
            jumps = np.linalg.norm(np.diff(np.load(f)["pos"], axis=0), axis=1)
            assert jumps.max() < 0.1, f"a spoofed pose was recorded in {f}"
