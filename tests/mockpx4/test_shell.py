"""The mock's MAVLink shell over real UDP with a pymavlink GCS: nsh answers an unknown command
as NuttX does, and `uorb top -1` reports the vision samples the vehicle received at the rate
they were sent (ODOMETRY VISION 40 Hz, ODOMETRY MOCAP 10 Hz). About 10 s."""

from __future__ import annotations

import math
import re
import threading
import time

import pytest

from tools.mockpx4.link import mavlink

from .harness import start_mock, stop_mock
from .test_protocol import Gcs

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

VISION_HZ, MOCAP_HZ = 40.0, 10.0


def send_odometry(gcs: Gcs, stop: threading.Event) -> None:
    """ODOMETRY (LOCAL_FRD) on absolute deadlines: estimator VISION at VISION_HZ, MOCAP at
    MOCAP_HZ."""
    nan21 = [math.nan] * 21
    period, k, t0 = 1.0 / VISION_HZ, 0, time.monotonic()
    while not stop.is_set():
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))
        kinds = [mavlink.MAV_ESTIMATOR_TYPE_VISION]
        if k % round(VISION_HZ / MOCAP_HZ) == 0:
            kinds.append(mavlink.MAV_ESTIMATOR_TYPE_MOCAP)
        for est in kinds:
            gcs.send(gcs.mav.odometry_encode(
                0, 20, 12, 0.0, 0.0, -0.1, [1.0, 0.0, 0.0, 0.0], *[math.nan] * 6, nan21, nan21,
                0, est, 0,
            ))  # fmt: skip
        k += 1


def shell(gcs: Gcs, line: str, timeout: float = 5.0) -> str:
    """Send `line` (SERIAL_CONTROL, device 10, RESPOND) and gather the replies until the prompt
    is back after the echo; every reply is flagged REPLY, device 10, <= 70 bytes."""
    t = time.monotonic()
    data = list(line.encode())
    flags = mavlink.SERIAL_CONTROL_FLAG_RESPOND | mavlink.SERIAL_CONTROL_FLAG_EXCLUSIVE
    gcs.send(
        gcs.mav.serial_control_encode(10, flags, 0, 0, len(data), data + [0] * (70 - len(data)))
    )
    out = ""
    while time.monotonic() < t + timeout:
        with gcs.lock:
            replies = [m for tr, m in gcs.msgs["SERIAL_CONTROL"] if tr >= t]
        assert all(m.flags == mavlink.SERIAL_CONTROL_FLAG_REPLY and m.device == 10 for m in replies)
        assert all(0 < m.count <= 70 for m in replies)
        out = "".join(bytes(m.data[: m.count]).decode() for m in replies)
        echo = out.find(line)
        if echo >= 0 and out.endswith("nsh> ") and len(out) > echo + len(line):
            return out
        time.sleep(0.02)
    raise AssertionError(f"no prompt after {line!r}: {out!r}")


def top_rows(out: str) -> dict[str, list[str]]:
    """Topic -> its row (name INST #SUB RATE #Q SIZE) of `uorb top`, screen codes removed."""
    lines = re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", out).splitlines()
    assert any(ln.split()[2:] == ["INST", "#SUB", "RATE", "#Q", "SIZE"] for ln in lines if ln)
    return {f[0]: f for f in (ln.split() for ln in lines) if len(f) == 6 and f[1].isdigit()}


def test_nsh_and_uorb_top_count_the_vision_received(tmp_path):
    mp = start_mock(tmp_path)
    gcs = Gcs(mp.udp_port)
    stop = threading.Event()
    sender = threading.Thread(target=send_odometry, args=(gcs, stop), daemon=True)
    try:
        assert gcs.wait("HEARTBEAT", timeout=10) is not None
        out = shell(gcs, "foo\n")  # the first message starts the shell: greeting, prompt
        assert out.startswith("\nNuttShell (NSH)") and "nsh> foo\n" in out, out
        assert out.endswith("foo\nnsh: foo: command not found\nnsh> "), out

        sender.start()
        time.sleep(0.5)
        rows = top_rows(shell(gcs, "uorb top -1 odometry\n"))
        assert set(rows) == {"vehicle_visual_odometry", "vehicle_mocap_odometry"}, rows
        assert abs(int(rows["vehicle_visual_odometry"][3]) - VISION_HZ) <= 2, rows
        assert abs(int(rows["vehicle_mocap_odometry"][3]) - MOCAP_HZ) <= 1, rows
        assert rows["vehicle_mocap_odometry"][2] == "0"  # EKF2 does not read it

        rows = top_rows(shell(gcs, "uorb top -1\n"))  # only topics publishing, subscribed
        assert "vehicle_mocap_odometry" not in rows and "vehicle_local_position" in rows, rows
        assert abs(int(rows["vehicle_visual_odometry"][3]) - VISION_HZ) <= 2, rows
        assert abs(int(rows["vehicle_local_position"][3]) - 250) <= 25, rows  # each 4 ms tick
    finally:
        stop.set()
        if sender.is_alive():
            sender.join(1.0)
        gcs.close()
        stop_mock(mp)
