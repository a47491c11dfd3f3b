"""`gcs mocap echo` as an operator runs it, against a cyclonedds publisher in another process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
from fly_helpers import REPO, gcs_cmd, run_gcs

from gcs.mocap.sources import LOOPBACK_CYCLONEDDS
from gcs.simproc import free_dds_domain

TOPIC = "/vrpn_mocap/cf1/pose"


def test_echo_prints_ned_poses_as_json_lines_then_exits(monkeypatch):
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_CYCLONEDDS)
    domain = free_dds_domain(11)
    pub = subprocess.Popen(
        [sys.executable, "-m", "tools.dds_mocap", "publish", "--topic", TOPIC, "--domain",
         str(domain), "--rate", "100", "--count", "3000"],
        stdout=subprocess.DEVNULL, cwd=REPO,
    )  # fmt: skip
    try:
        args = ["--set", "mocap.source='ros2'", "--set", f"mocap.topic='{TOPIC}'",
                "--set", f"mocap.domain_id={domain}"]  # fmt: skip
        proc = run_gcs("mocap", "echo", *args, "--count", "5", "--json", timeout=60)
        assert proc.returncode == 0, proc.stderr
        rows = [json.loads(line) for line in proc.stdout.splitlines()]
        assert len(rows) == 5
        assert all(set(r) == {"t", "n", "e", "d", "qw", "qx", "qy", "qz"} for r in rows)
        for r in rows:  # the publisher's ENU circle, 1.5 m up: NED radius 1, d = -1.5
            assert abs(np.hypot(r["n"], r["e"]) - 1.0) < 1e-9
            assert abs(r["d"] + 1.5) < 1e-9
            assert abs(np.linalg.norm([r["qw"], r["qx"], r["qy"], r["qz"]]) - 1) < 1e-9
        proc = run_gcs("mocap", "echo", *args, "--count", "3", timeout=60)
        assert proc.returncode == 0, proc.stderr
        lines = proc.stdout.splitlines()
        assert len(lines) == 3 and all(" ned " in s and " Hz " in s and " ms" in s for s in lines)
    finally:
        pub.kill()
        pub.wait()


def test_echo_exits_1_naming_the_source_when_nothing_arrives():
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK_CYCLONEDDS)
    proc = subprocess.run(
        gcs_cmd("mocap", "echo", "--set", "mocap.source='ros2'", "--set",
                f"mocap.domain_id={free_dds_domain(13)}", "--timeout", "1.5"),
        capture_output=True, text=True, timeout=60, cwd=REPO, env=env,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "no pose from DDS topic 'rt/vrpn_mocap/vehicle/pose'" in proc.stderr
    assert "within 1.5 s" in proc.stderr


def test_echo_rejects_a_bad_key_with_status_2():
    proc = run_gcs("mocap", "echo", "--set", "mocap.source='ros3'", timeout=60)
    assert proc.returncode == 2 and "mocap.source" in proc.stderr
