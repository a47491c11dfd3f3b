"""PX4 events through MAVSDK (`gcs.link.events`) against the mock's events protocol
(`tools/mockpx4/events.py`) over real UDP MAVLink, and against PX4 SITL when KILC_PX4_SITL
names a build."""

from __future__ import annotations

import asyncio
import os
import subprocess
import time
from pathlib import Path

import pytest

from gcs.link.events import (
    CRITICAL,
    INFO,
    Problem,
    PX4Event,
    Readiness,
    combine_reasons,
    one_line,
    refusal_reason,
    start_events,
)
from tests.gcs.fly_helpers import MavlinkRelay
from tools.mockpx4 import events as mock_events
from tools.mockpx4.requirements import ARM_REASONS

HOLD_PROBLEMS = (Problem("No valid local position estimate", level=3),)


def _readiness(ready: bool, problems=HOLD_PROBLEMS) -> Readiness:
    return Readiness(t=0.0, mode="Hold", can_arm={"Hold": ready}, problems=problems)


# --- pure parts -------------------------------------------------------------------------
def test_one_line_joins_appended_checks():
    assert one_line(
        "Switching to mode 'Offboard' is currently not possible\nNo offboard signal"
    ) == ("Switching to mode 'Offboard' is currently not possible: No offboard signal")
    assert one_line("Failsafe activated\n- a\n- b\n") == "Failsafe activated: a; b"
    assert one_line("Armed by external command") == "Armed by external command"


def test_refusal_reason_is_the_refusal_events_since_the_command_then_the_report():
    old = PX4Event(1.0, CRITICAL, "Arming denied: high throttle", name="commander_arm_denied_x")
    info = PX4Event(5.0, INFO, "Armed by external command", name="commander_armed_by")
    deny = PX4Event(5.1, CRITICAL, "Switching to mode 'Hold' is currently not possible\nX",
                    name="commander_modeswitch_not_avail")  # fmt: skip
    assert refusal_reason([old, info, deny], 5.0, _readiness(True)) == (
        "Switching to mode 'Hold' is currently not possible: X"
    )
    # a refusal that names no check ("Resolve system health failures first") and the report's
    assert refusal_reason([deny], 5.0, _readiness(False)).startswith(
        "Switching to mode 'Hold' is currently not possible: X; "
    )
    assert refusal_reason([old, info], 5.0) == ""


def test_refusal_reason_falls_back_on_the_report():
    problems = (Problem("A", level=6), Problem("B", level=3), Problem("B", level=3))
    assert refusal_reason([], 0.0, _readiness(False, problems)) == "B; A"
    assert refusal_reason([], 0.0, _readiness(False, (Problem("A", level=6),))) == "A"
    assert refusal_reason([], 0.0, _readiness(True)) == ""


def test_combine_reasons_drops_what_statustext_already_says():
    st = ["Preflight Fail: heading estimate not stable"]
    ev = ["heading estimate not stable", "No valid local position estimate"]
    assert combine_reasons(st, ev) == f"{st[0]}; No valid local position estimate"
    assert combine_reasons([], ev) == "; ".join(ev)
    assert combine_reasons(st + st, []) == st[0]


def test_mock_event_ids_and_frames_are_px4s():
    # PX4 1.14's all_events.json: commander_arming_check_summary is sub id 11047904.
    assert mock_events.event_id("commander_arming_check_summary") == (1 << 24) | 11047904
    assert mock_events.event_id("check_rc_dl_no_dllink") == (1 << 24) | 6801787

    class Mav:
        seq, srcSystem, srcComponent = 7, 1, 1

    raw = mock_events.Frame(412, 5, 6, 1, 1).pack(Mav())
    assert mock_events.parse_frame(raw) == (412, 1, 1, (5, 6, 1, 1))
    assert mock_events.parse_frame(raw[:-1] + bytes([raw[-1] ^ 1])) is None  # bad CRC


def test_mock_metadata_holds_every_refusal_reason():
    meta = mock_events.events_metadata()["components"]["1"]
    texts = {e["message"] for e in meta["event_groups"]["arming_check"]["events"].values()}
    assert {text for _name, text, _legacy in ARM_REASONS.values()} <= texts
    assert meta["navigation_mode_groups"]["groups"]["4"] == [4 << 16 | 3 << 24]  # Hold


# --- against the mock, real MAVSDK over UDP ----------------------------------------------
async def _connect(url: str):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(url)
    system = await m.first_autopilot(timeout_s=15)
    assert system is not None, f"no autopilot on {url}"
    return m, system


async def _wait(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(0.05)


async def _refused_arm(url: str, timeout_s: float = 20.0):
    """Connect, wait for a report, arm (expect a refusal): (events, reports, t_arm)."""
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError

    m, system = await _connect(url)
    events: list[PX4Event] = []
    reports: list[Readiness] = []
    handle = start_events(system, events.append, reports.append)
    try:
        await _wait(lambda: reports, timeout_s, "a health and arming check report")
        t_arm = time.monotonic()
        with pytest.raises(ActionError):
            await ActionAsync(system).arm()
        await asyncio.sleep(0.5)
        return events, reports, t_arm
    finally:
        await handle.close()
        m.destroy()


async def test_mock_arm_refusal_reason_arrives_as_events(tmp_path):
    from gcs.simproc import SimProcess

    async with SimProcess({}, log_path=tmp_path / "mock.log") as ep:
        events, reports, t_arm = await _refused_arm(ep.mavlink_url)
    ready = reports[-1]
    assert ready.mode == "Hold" and not ready.ready
    local = ARM_REASONS["local_position"][1]
    assert local in [p.message for p in ready.problems]
    reason = refusal_reason(events, t_arm, ready)
    assert local in reason.split("; ")


async def test_mock_dropped_event_is_requested_again(tmp_path):
    from gcs.simproc import SimProcess, free_udp_port

    async with SimProcess({}, log_path=tmp_path / "mock.log") as ep:
        gcs_port = free_udp_port()
        relay = MavlinkRelay(int(ep.mavlink_url.rsplit(":", 1)[1]), gcs_port)
        seen: dict[int, int] = {}  # EVENT sequence -> times it passed the relay
        dropped: list[int] = []
        primed: list[int] = []  # events protocol messages passed on once the GCS was heard

        def lose_one_the_gcs_can_miss(data: bytes) -> bytes:
            # The autopilot sends from boot, before the GCS listens; those events are lost for
            # good (the GCS cannot miss what it never knew of). Libevents' ReceiveProtocol
            # (libs/cpp/protocol/receive.h) requests a gap only once it holds a sequence, from
            # an EVENT or CURRENT_EVENT_SEQUENCE: drop the first EVENT after one has passed.
            frame = mock_events.parse_frame(data)
            if frame is None or frame[0] not in (410, 411):
                return data
            if frame[0] == 411 or not relay.arrivals or not primed or dropped:
                if relay.arrivals:
                    primed.append(frame[0])
                if frame[0] == 410:
                    seen[frame[3][2]] = seen.get(frame[3][2], 0) + 1
                return data
            dropped.append(frame[3][2])
            return b""

        relay.rewrite = lose_one_the_gcs_can_miss
        await relay.start()
        try:
            _events, reports, _ = await _refused_arm(f"udpin://127.0.0.1:{gcs_port}")
        finally:
            relay.close()
    assert dropped, "no EVENT was dropped"
    assert seen.get(dropped[0], 0) >= 1, "the dropped EVENT was never sent again"
    problems = [p.message for p in reports[-1].problems]
    assert len(problems) == len(set(problems)) and problems, problems


# --- against PX4 SITL ---------------------------------------------------------------------
@pytest.mark.skipif(
    not os.environ.get("KILC_PX4_SITL"),
    reason="needs KILC_PX4_SITL = a PX4 SITL build directory (build/px4_sitl_default)",
)
async def test_px4_sitl_refused_arm_reason_from_px4_events(tmp_path):
    """PX4 SITL 1.14 (SIH quad, instance 4) with COM_ARM_MIS_REQ = 1: the refused arm's reason
    is PX4's own check text. The working dir gets ``.etc -> etc``: 1.14 SITL's MAVLink FTP
    root is "." and its metadata URI "mftp://etc/...", so it looks for ".etc/..."."""
    build = Path(os.environ["KILC_PX4_SITL"])
    inst = 4
    (tmp_path / ".etc").symlink_to(build / "etc")
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx")
    cmd = [str(build / "bin/px4"), str(build / "etc"), "-w", str(tmp_path), "-s",
           "etc/init.d-posix/rcS", "-i", str(inst), "-d"]  # fmt: skip
    with open(tmp_path / "px4.log", "wb") as out:
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=out, stderr=out)
    px4 = [str(build / "bin/px4-param"), "--instance", str(inst)]
    try:
        await asyncio.sleep(8)
        subprocess.run([*px4, "set", "COM_ARM_MIS_REQ", "1"], cwd=tmp_path, check=True)
        events, reports, t_arm = await _refused_arm(f"udpin://0.0.0.0:{14540 + inst}", 30)
        reason = refusal_reason(events, t_arm, reports[-1])
        assert "No valid mission available" in reason, (reason, reports[-1])
    finally:
        subprocess.run([str(build / "bin/px4-shutdown"), "--instance", str(inst)], cwd=tmp_path)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_a_statustext_px4_also_sends_as_an_event_is_told_once():
    """PX4 ends with a tab a STATUSTEXT it also sends as an event (Commander.cpp: "Takeoff
    detected\\t"): with PX4's events read, the text is kept for the reasons, not told twice."""
    from types import SimpleNamespace

    from gcs.link.vehicle import Vehicle

    v = Vehicle("udpin://127.0.0.1:14540")
    told: list[str] = []
    v.add_listener(lambda kind, value: told.append(value) if kind == "status_text" else None)
    v._on_status_text(SimpleNamespace(text="Takeoff detected\t"))  # no events read yet
    v._on_px4_event(PX4Event(t=0.0, level=6, message="Landing detected", name="x"))
    v._on_status_text(SimpleNamespace(text="Landing detected\t"))  # the event told it
    v._on_status_text(SimpleNamespace(text="Preflight Fail: heading estimate not stable"))
    assert told == ["Takeoff detected", "Preflight Fail: heading estimate not stable"]
    assert [t for _, t in v.status_texts][1] == "Landing detected"
