"""PX4 SITL as the GCS's second vehicle (gcs.sitl): PX4 started from KILC_PX4_SITL, mocap made
from SIH's ground truth reaching the GCS's own mocap client, MAVLink relayed, faults on the
control key, nothing left running. Marked px4sitl (skipped without a build)."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from pymavlink import mavutil

from gcs.mocap.client import MocapClient
from gcs.sitl.ports import instance_free
from gcs.sitl.process import SitlProcess

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(__file__))))


class LocalPosition:
    """The newest LOCAL_POSITION_NED PX4 sends through the relay (a pymavlink thread)."""

    def __init__(self, url: str) -> None:
        port = int(url.rsplit(":", 1)[1])
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=246)
        self.latest = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            msg = self.conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.2)
            if msg is not None:
                self.latest = (time.monotonic(), np.array([msg.x, msg.y, msg.z]))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.conn.close()


def _put(endpoint: str, key: str, obj: dict) -> None:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        session.put(key, json.dumps(obj))


@pytest.mark.px4sitl
async def test_px4_sitl_serves_mocap_and_mavlink_and_leaves_nothing_running() -> None:
    sitl = SitlProcess({"instance": -1})
    ep = await sitl.start()
    pid, instance = sitl._px4.pid, sitl.instance
    try:
        assert ep.mocap_format == "compact" and ep.mocap_frame == "ned"
        assert ep.config_overrides()["mocap"]["format"] == "compact"
        assert sitl.start_s < 30.0
        mocap = MocapClient([ep.zenoh_endpoint], ep.mocap_key, fmt="compact", frame="ned")
        await mocap.start()
        lpos = LocalPosition(ep.mavlink_url)
        try:
            await asyncio.sleep(3.0)
            assert mocap.rate_hz >= 80.0, mocap.rate_hz
            gaps = []
            for _ in range(5):  # at rest on the ground
                await asyncio.sleep(1.0)
                assert lpos.latest is not None, "no LOCAL_POSITION_NED through the relay"
                gaps.append(lpos.latest[1] - mocap.latest.pos)
            gap = np.mean(gaps, axis=0)
            print(f"rate {mocap.rate_hz:.1f} Hz, truth - estimate {np.round(-gap, 3)} m, "
                  f"PX4 start to first pose {sitl.start_s:.2f} s")  # fmt: skip
            # PX4's defaults fuse SIH's simulated GPS and barometer (not the mocap, which no GCS
            # forwards here): its estimate wanders some decimetres from the truth at rest
            assert np.linalg.norm(gap) < 0.6, gap
            assert np.allclose(mocap.latest.q, [1, 0, 0, 0], atol=0.02)  # SIH starts north
            # the control key: no poses while mocap_dropout lasts, then they come back
            await asyncio.to_thread(_put, ep.zenoh_endpoint, ep.control_key,
                                    {"fault": "mocap_dropout", "duration": 1.5})  # fmt: skip
            await asyncio.sleep(0.3)
            n0 = mocap.stats.decoded
            await asyncio.sleep(0.8)
            assert mocap.stats.decoded == n0
            await asyncio.sleep(1.2)
            assert mocap.stats.decoded > n0 + 50
        finally:
            lpos.close()
            await mocap.stop()
    finally:
        await sitl.stop()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert instance_free(instance)


@pytest.mark.px4sitl
def test_gcs_px4_check_sitl_prints_px4s_table_and_is_not_ready_on_defaults() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gcs", "px4", "check", "--sitl"], cwd=REPO, capture_output=True,
        text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 4, done.stderr
    assert "EKF2_HGT_REF" in done.stdout and "NOT READY" in done.stdout
    assert "mocap rate at the GCS" in done.stdout


def test_sitl_without_a_build_or_a_running_px4_is_a_clear_error() -> None:
    env = {k: v for k, v in os.environ.items() if k != "KILC_PX4_SITL"}
    done = subprocess.run(
        [sys.executable, "-m", "gcs", "px4", "check", "--sitl", "--set", "sitl.instance=9"],
        cwd=REPO, capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "sitl.px4_build_dir" in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_sim_and_sitl_are_mutually_exclusive() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gcs", "fly", "--sim", "--sitl"], cwd=REPO, capture_output=True,
        text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert "not allowed with argument" in done.stderr


def _param(conn, name: str, value: float | None = None) -> float:
    """Set (when ``value``) or read PX4 parameter ``name`` (REAL32) over ``conn``."""
    target = conn.target_system or 1
    for _ in range(20):
        if value is None:
            conn.mav.param_request_read_send(target, 1, name.encode(), -1)
        else:
            conn.mav.param_set_send(target, 1, name.encode(), value, 9)
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if msg is not None and msg.param_id == name:
            return msg.param_value
    raise AssertionError(f"no PARAM_VALUE {name}")


@pytest.mark.px4sitl
async def test_restart_keeps_the_saved_parameters(tmp_path) -> None:
    sitl = SitlProcess({"work_dir": str(tmp_path / "px4")})
    ep = await sitl.start()
    try:
        port = int(ep.mavlink_url.rsplit(":", 1)[1])
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=246)
        try:
            await asyncio.to_thread(conn.wait_heartbeat, timeout=10)
            assert await asyncio.to_thread(_param, conn, "MPC_XY_P") != pytest.approx(0.77)
            assert await asyncio.to_thread(_param, conn, "MPC_XY_P", 0.77) == pytest.approx(0.77)
            await asyncio.sleep(1.0)  # PX4 saves its parameters shortly after a change
            pid = sitl._px4.pid
            await sitl.restart()
            assert sitl._px4.pid != pid
            assert await asyncio.to_thread(_param, conn, "MPC_XY_P") == pytest.approx(0.77)
        finally:
            conn.close()
    finally:
        await sitl.stop()
    assert (tmp_path / "px4").is_dir()  # a configured work dir is kept


@pytest.mark.px4sitl
async def test_set_up_px4_fuses_the_mocap_and_agrees_with_it_within_cm(tmp_path) -> None:
    """`gcs px4 setup --sitl --apply` writes the lab parameters in a kept work dir (PX4 SITL
    refuses to reboot: the next `--sitl` start is the restart); then the GCS's own campaign
    forwards the mocap and PX4's estimate at rest matches it within a few centimetres on
    average."""
    from gcs.runner import FlyOptions, open_campaign

    work = tmp_path / "px4"
    setup = subprocess.run(
        [sys.executable, "-m", "gcs", "px4", "setup", "--sitl", "--apply", "--yes", "--wait", "1",
         "--backup", str(tmp_path / "backup.json"),
         "--set", f"sitl.work_dir={json.dumps(str(work))}"],
        cwd=REPO, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert setup.returncode == 0, setup.stdout + setup.stderr
    assert "restart PX4 SITL" in setup.stdout
    options = FlyOptions(sitl=True, record=False, trials=1,
                         overrides={"sitl.work_dir": str(work)})  # fmt: skip
    async with open_campaign(options) as campaign:
        await campaign.connect()
        gaps = []
        for _ in range(60):
            await asyncio.sleep(0.25)
            st, m = campaign.vehicle.status, campaign.mocap.latest
            if m is not None and st.t_position == st.t_position:
                gaps.append(np.subtract(st.position, m.pos))
        assert len(gaps) > 20
        g = np.array(gaps[-40:])  # the last 10 s: EKF2 has taken the mocap as its reference
        mean, rms = g.mean(axis=0), np.sqrt((g**2).mean(axis=0))
        print(f"set up: estimate - truth mean {np.round(mean, 3)} m, rms {np.round(rms, 3)} m")
        assert np.abs(mean).max() < 0.03, (mean, rms)  # within a few cm on average
        assert rms.max() < 0.12, (mean, rms)  # EKF2 wanders some cm around it at rest
