"""Conformance flights: the same campaign on the simulated PX4 and on PX4 SITL, from a vehicle
`gcs px4 setup` has configured (the mock in its ``lab`` profile, which is what setup leaves;
PX4 SITL set up once per session from its defaults, without GPS, then started from those saved
parameters for every scenario). Each scenario runs `gcs fly` as a user does and injects its
fault through the vehicle's control key (`tests/conformance/conftest.py`): take-off, hover, the
gate, learned trials, Land and the ULog download; mocap lost in flight; a telemetry outage;
an offboard (setpoint) loss. Where PX4 chooses (Hold needs a global position, which PX4
release/1.14 never has without GPS), the scenario says which choice it expects of which
vehicle and what the GCS must then do.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import sys
import tomllib
from pathlib import Path

import pytest
from vehicles import REPO, Vehicle, running

from gcs.sitl.process import SitlProcess
from tests.gcs.live.mcapread import read_mcap

SHORT = {"trajectory.scale": 0.8, "trajectory.omega": 1.2, "trajectory.spline_time": 1.5}
"""A short figure-eight (the suite's usual on the mock): about 12 s a trial. PX4 SITL flies the
shipped defaults, the campaign a lab would fly first."""
ULOG_MAGIC = b"ULog\x01\x12\x35"


@pytest.fixture(scope="session")
def sitl_configured(tmp_path_factory) -> Path:
    """A PX4 SITL working folder holding the parameters `gcs px4 setup --apply` wrote on a
    fresh PX4 (its defaults, no GPS), made once per session."""
    work = tmp_path_factory.mktemp("px4-configured")

    async def configure() -> None:
        proc = SitlProcess({"work_dir": str(work)})
        ep = await proc.start()
        try:
            v = Vehicle("px4sitl", ep, proc)
            done = await v.gcs("px4", "setup", "--apply", "--yes", "--wait", "1",
                               "--backup", str(work / "backup.json"))  # fmt: skip
            assert done.returncode == 0, (done.stdout, done.stderr)
        finally:
            await proc.stop()

    with concurrent.futures.ThreadPoolExecutor(1) as pool:  # its own loop: fixtures run in one
        pool.submit(asyncio.run, configure()).result()
    return work


@pytest.fixture(params=["mockpx4", pytest.param("px4sitl", marks=pytest.mark.px4sitl)])
async def ready(request, tmp_path):
    """A configured vehicle (`Vehicle`), stopped afterwards."""
    saved = request.getfixturevalue("sitl_configured") if request.param == "px4sitl" else None
    async with running(request.param, tmp_path, lab=True, saved=saved) as v:
        yield v


async def fly(vehicle: Vehicle, root: Path, trials: int, on_line=None, timeout: float = 420.0):
    """`gcs fly --trials N` against `vehicle`, its stdout read line by line (`on_line(line)`
    may inject a fault); (exit code, stdout, stderr, the session folder)."""
    args = [sys.executable, "-m", "gcs", "--verbose", "fly", "--trials", str(trials),
            "--out", str(root)]  # fmt: skip
    for key, value in SHORT.items() if vehicle.name == "mockpx4" else ():
        args += ["--set", f"{key}={json.dumps(value)}"]
    proc = await asyncio.create_subprocess_exec(
        *args, *vehicle.set_args(), cwd=REPO, stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    out: list[str] = []
    err: list[str] = []

    async def read(stream, lines: list[str]) -> None:  # results on stdout, events on stderr
        while raw := await stream.readline():
            line = raw.decode(errors="replace").rstrip()
            lines.append(line)
            if on_line is not None:
                on_line(line)

    await asyncio.wait_for(asyncio.gather(read(proc.stdout, out), read(proc.stderr, err)), timeout)
    code = await proc.wait()
    sessions = [p for p in root.iterdir() if p.is_dir()] if root.exists() else []
    assert len(sessions) == 1, (sessions, err[-20:])
    return code, "\n".join(out), "\n".join(err), sessions[0]


def events(session: Path) -> list[dict]:
    return [json.loads(x) for x in (session / "events.jsonl").read_text().splitlines() if x]


def phases(session: Path) -> list[str]:
    return [e["data"]["phase"] for e in events(session) if e["kind"] == "phase"]


def trials(session: Path) -> list[tuple[int, str]]:
    doc = json.loads((session / "summary.json").read_text())
    return [(t["j"], t["status"]) for t in doc["trials"]]


async def fly_with_fault(
    vehicle: Vehicle, root: Path, trials: int, j: int, delay_s: float, fault: dict
) -> tuple[int, str, str, Path]:
    """`fly` with `fault` put on the vehicle's control key `delay_s` after trial `j` starts
    streaming (the phase `gcs fly --verbose` prints); the flight ended without a traceback and
    the fault was injected."""
    fired: list[bool] = []
    loop = asyncio.get_running_loop()

    def on_line(line: str) -> None:
        if not fired and f"trial {j}: streaming" in line:
            fired.append(True)
            loop.call_later(delay_s, vehicle.put, fault)

    code, out, err, session = await fly(vehicle, root, trials, on_line)
    no_traceback(err)
    assert fired, out[-2000:]
    return code, out, err, session


def hold_available(vehicle: Vehicle, session: Path) -> bool:
    """PX4 had a global position (an EKF origin), so its Hold runs: the mock (PX4 main's
    behaviour) and PX4 main take SET_GPS_GLOBAL_ORIGIN; PX4 release/1.14 without GPS never has
    one (`ekf2/EKF/gps_checks.cpp`), and the GCS said so when it armed in Offboard."""
    said = [e["message"] for e in events(session) if e["kind"] == "takeoff"]
    return not any("no global position" in m for m in said)


def no_traceback(err: str) -> None:
    assert "Traceback" not in err, err


async def test_take_off_hover_gate_learned_trials_land_and_the_log(ready, tmp_path) -> None:
    code, out, err, session = await fly(ready, tmp_path / "s", 2)
    no_traceback(err)
    assert code == 0, (ready.name, out[-3000:], err[-3000:])
    assert trials(session) == [(0, "ok"), (1, "ok")], out[-2000:]
    ph = phases(session)
    for step in ("takeoff", "hover", "gate", "trial", "land", "landed"):
        assert step in ph, (ready.name, step, ph)
    gates = [e for e in events(session) if e["kind"] == "gate" and "passed" in e["message"]]
    assert len(gates) >= 2, gates  # one per flight of a trial
    # the gate fitted once to the hover measured before the first trial (gcs.engine.hover):
    # never narrower than configured, within gate.max_radius
    fits = [e["data"] for e in events(session) if e["kind"] == "gate" and "radius" in e["data"]]
    gate_cfg = tomllib.loads((session / "config.toml").read_text())["gate"]
    assert len(fits) == 1, fits
    assert gate_cfg["radius"] <= fits[0]["radius"] <= gate_cfg["max_radius"], (fits, gate_cfg)
    logs = sorted((session / "px4").glob("*.ulg"))
    assert logs and logs[-1].read_bytes()[:7] == ULOG_MAGIC, (ready.name, logs)
    assert "terminat" not in (session / "events.jsonl").read_text().lower()


async def test_mocap_lost_in_flight_lands_and_disarms_keeping_the_trials(ready, tmp_path) -> None:
    fault = {"fault": "mocap_dropout", "duration": 60.0}
    code, out, _, session = await fly_with_fault(ready, tmp_path / "s", 2, 1, 3.0, fault)
    assert code == 3, (ready.name, code, out[-2000:])  # NOT_LEARNED: trial 1 never learned
    rows = trials(session)
    assert rows[0] == (0, "ok") and rows[1][1].startswith("aborted: mocap lost"), rows
    assert (session / "trial_000").is_dir()
    ph = phases(session)
    after = ph[ph.index("trial") :]
    assert "land" in after and "landed" in after[after.index("land") :], ph
    text = (session / "events.jsonl").read_text()
    assert "disarmed" in text and "terminat" not in text.lower(), ready.name


async def test_a_telemetry_outage_in_a_trial_is_met_as_px4_chooses(ready, tmp_path) -> None:
    fault = {"fault": "mavlink_outage", "duration": 1.5}
    code, _, _, session = await fly_with_fault(ready, tmp_path / "s", 1, 0, 2.0, fault)
    rows = trials(session)
    aborts = [e["message"] for e in events(session) if e["kind"] == "abort"]
    assert any("trial 0 aborted: link lost" in a for a in aborts), (ready.name, aborts)
    back = [e["data"].get("mode") for e in events(session)
            if e["kind"] == "link" and "telemetry flowing" in e["message"]]  # fmt: skip
    assert back, aborts
    if hold_available(ready, session):  # PX4's offboard loss: its Hold
        assert back[0] == "HOLD", (ready.name, back)
    if back[0] == "LAND":  # PX4's failsafe chose Land (no Hold without a global position)
        assert code == 3 and "landed" in phases(session), (ready.name, rows)
    else:  # still holding (its Hold, or before its failsafe acted): the trial again
        assert code == 0 and rows == [(0, "ok")], (ready.name, back, rows)


async def test_an_offboard_loss_is_px4s_failsafe_and_never_fought(ready, tmp_path) -> None:
    fault = {"fault": "setpoint_loss", "duration": 4.0}
    code, _, err, session = await fly_with_fault(ready, tmp_path / "s", 1, 0, 2.0, fault)
    ev = events(session)
    modes = [e["data"].get("mode") for e in ev if e["kind"] == "vehicle" and "mode" in e["data"]]
    left = modes[modes.index("OFFBOARD") + 1 :] if "OFFBOARD" in modes else []
    expected = "HOLD" if hold_available(ready, session) else "LAND"
    assert expected in left, (ready.name, modes)  # PX4's COM_OBL_RC_ACT, or its fallback
    rows = trials(session)
    assert rows and rows[0][1].startswith("aborted"), rows  # the GCS did not fly on
    assert code in (1, 3), (code, rows)
    # PX4's failsafe told as PX4's event (`commander/failsafe/framework.cpp`, notifyUser: one of
    # commander_failsafe_enter*), shown as it happened and kept in the MCAP's /rosout
    told = [e["message"] for e in ev if str(e["data"].get("event", "")).startswith(
        "commander_failsafe_enter")]  # fmt: skip
    assert told, (ready.name, [e["message"] for e in ev if e["kind"] == "vehicle"])
    assert any(t in err for t in told), err[-2000:]
    mcap_path = tmp_path / "flight.mcap"
    done = await ready.gcs("export", str(session), "--mcap", str(mcap_path), on_vehicle=False)
    assert done.returncode == 0, done.stderr
    _, mcap = read_mcap(mcap_path)
    assert set(told) <= {log["message"] for _, log in mcap["/rosout"]}
