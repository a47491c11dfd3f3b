"""The console against a real `mockpx4` process: real UDP MAVLink through MAVSDK 4 and real
Zenoh mocap on loopback; keys pressed through Textual's Pilot. Slow: about 10-30 s each."""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from console_helpers import SHORT, shown, wait_until

from gcs.runner import FlyOptions
from gcs.tui.app import ConsoleApp
from gcs.tui.link import EngineLink
from gcs.tui.screens import ConfirmScreen
from gcs.tui.widgets import (
    CommandStatus,
    GatePanel,
    LearningCurve,
    LinkPanel,
    MissionPanel,
    TrialTable,
)

pytestmark = pytest.mark.integration


def options(tmp_path, trials: int, resume: str | None = None) -> FlyOptions:
    return FlyOptions(
        sim=True,
        trials=trials,
        out=str(tmp_path / "sessions"),
        resume=resume,
        overrides=dict(SHORT),
        sim_log=str(tmp_path / "mockpx4.log"),
    )


@contextlib.asynccontextmanager
async def console(tmp_path, trials: int, resume: str | None = None):
    """The campaign in its engine process (as `gcs tui` runs it) and the console on it."""
    link = EngineLink(options(tmp_path, trials, resume))
    await asyncio.to_thread(link.start)
    try:
        yield ConsoleApp(link)
    finally:
        await asyncio.to_thread(link.stop)


def state(app):
    """The engine's state as the console last showed it."""
    return app.view.state


async def connected(app, pilot) -> None:
    await wait_until(pilot, lambda: state(app).phase == "ready", 30, "the console to connect")
    await wait_until(
        pilot, lambda: "CONNECTED" in shown(app.query_one(LinkPanel)), 2, "the link panel"
    )


async def take_off(app, pilot) -> None:
    await pilot.press("t")
    await wait_until(pilot, lambda: state(app).phase == "hover", 60, "take-off to the hover point")
    await wait_until(pilot, lambda: "ARMED" in shown(app.query_one(LinkPanel)), 2, "ARMED shown")
    # the take-off ends after the hover measured at the start point (gate.fit_s, 5 s): until
    # then the next trial is refused ("busy: takeoff")
    await wait_until(
        pilot,
        lambda: app.check_action("trial", ()) is True,
        30,
        "the take-off (and the hover measurement) to end",
    )


@pytest.mark.timeout(200)
async def test_take_off_fly_a_trial_and_land_from_the_keyboard_then_resume(tmp_path):
    async with console(tmp_path, 2) as app, app.run_test(size=(120, 40)) as pilot:
        await connected(app, pilot)
        # on the ground: land makes no sense, the footer greys it and the status says why
        assert app.check_action("land", ()) is None
        await pilot.press("l")
        status = shown(app.query_one(CommandStatus))
        assert "l land: not flying" in status and "l not flying" in status
        assert state(app).phase == "ready"

        await take_off(app, pilot)
        assert app.check_action("takeoff", ()) is None  # already flying
        assert app.check_action("land", ()) is True

        gate_texts, mission_texts = [], []

        def watching() -> bool:
            gate_texts.append(shown(app.query_one(GatePanel)))
            mission_texts.append(shown(app.query_one(MissionPanel)))
            return len(state(app).results) == 1 and app.query_one(TrialTable).row_count == 1

        await pilot.press("n")
        await wait_until(pilot, watching, 60, "trial 0 to run and its row to appear")
        assert any("WAIT" in t for t in gate_texts) or any("PASS" in t for t in gate_texts)
        assert any("PASS" in t for t in gate_texts), "the gate panel never showed PASS"
        assert any("TRIAL" in t for t in mission_texts), "the phase never showed TRIAL"
        r0 = state(app).results[0]
        assert r0.ok, r0.status
        table = app.query_one(TrialTable)
        row = [str(x) for x in table.get_row_at(0)]
        assert row[0] == "0" and row[1] == f"{r0.e_pos:.4f}" and row[5] == "ok"
        curve = app.query_one(LearningCurve)
        await wait_until(pilot, lambda: curve._key == ((0, 1.0),), 2, "the learning curve")
        # the N-E plot now shows the flown trial as the previous path
        await wait_until(pilot, lambda: len(app.view.plot["previous"]) > 100, 2, "the N-E plot")

        await pilot.press("l")
        await wait_until(
            pilot,
            lambda: state(app).phase == "landed" and not state(app).vehicle.armed,
            60,
            "the vehicle to land and disarm",
        )
        await wait_until(
            pilot, lambda: "LANDED" in shown(app.query_one(MissionPanel)), 2, "LANDED shown"
        )
        assert "disarmed" in shown(app.query_one(LinkPanel))
        assert app.check_action("land", ()) is None
        assert app.check_action("trial", ()) is True  # one trial left: it takes off first
        session_dir = state(app).session_dir
    assert session_dir is not None

    # `gcs tui --resume`: the console shows the recorded trial and goes on with the next one
    async with (
        console(tmp_path, 2, resume=session_dir) as app,
        app.run_test(size=(120, 40)) as pilot,
    ):
        await connected(app, pilot)
        st = state(app)
        assert st.session_dir == session_dir
        assert (st.completed, st.j, st.n_trials) == (1, 1, 2)
        assert [r.j for r in st.results] == [0] and st.results[0].e_pos == r0.e_pos
        await wait_until(pilot, lambda: app.query_one(TrialTable).row_count == 1, 2, "the row")
        row = [str(x) for x in app.query_one(TrialTable).get_row_at(0)]
        assert row[0] == "0" and row[1] == f"{r0.e_pos:.4f}"
        mission = shown(app.query_one(MissionPanel))
        assert "2 of 2 (j=1)" in mission and "done     1 of 2" in mission, mission
        assert any("resuming" in e.message for e in app.campaign.events.history)
        assert app.check_action("trial", ()) is True


@pytest.mark.timeout(150)
async def test_kill_asks_and_quitting_while_armed_lands_first(tmp_path):
    async with console(tmp_path, 1) as app:
        c = app.campaign
        async with app.run_test(size=(100, 30)) as pilot:
            await connected(app, pilot)
            await take_off(app, pilot)

            await pilot.press("k")  # kill asks; "n" keeps the motors running
            await wait_until(
                pilot, lambda: isinstance(app.screen, ConfirmScreen), 2, "the kill question"
            )
            await pilot.press("n")
            await pilot.pause(0.3)
            assert state(app).vehicle.armed and state(app).phase == "hover"

            await pilot.press("q")  # armed: asks first; "n" stays
            await wait_until(
                pilot, lambda: isinstance(app.screen, ConfirmScreen), 2, "the quit question"
            )
            await pilot.press("n")
            await pilot.pause(0.3)
            assert app.is_running and state(app).vehicle.armed

            await pilot.press("q")
            await wait_until(
                pilot, lambda: isinstance(app.screen, ConfirmScreen), 2, "the quit question"
            )
            await pilot.press("y")
            await wait_until(pilot, lambda: not app.is_running, 60, "the console to land and quit")
        # the app has ended and the engine has not shut down yet: it landed before quitting
        st, _ = await app.link.snapshot(False)
        assert not st.vehicle.armed and st.vehicle.on_ground
        phases = [e.data["phase"] for e in c.events.history if e.kind == "phase"]
        assert phases[-2:] == ["land", "landed"], phases
        assert app.return_code == 0


_CRASHING_CONSOLE = """
import asyncio, json, os, signal, sys
from gcs.runner import FlyOptions
from gcs.tui.link import EngineLink

async def main():
    link = EngineLink(FlyOptions(**json.loads(sys.argv[1])))
    c = await asyncio.to_thread(link.start)
    await link.call(c.connect)
    await link.call(c.takeoff)
    st, _ = await link.snapshot(False)
    print(json.dumps({"session": st.session_dir, "armed": st.vehicle.armed,
                      "engine": link.process.pid}), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)  # the console dies without a word

asyncio.run(main())
"""


@pytest.mark.timeout(150)
def test_a_dead_console_leaves_the_engine_landing_the_vehicle(tmp_path):
    """SIGKILL the console process while the vehicle hovers: the engine process sees its
    command pipe close, lands, disarms, closes the session and ends."""
    import json
    import subprocess
    import sys
    import time
    from pathlib import Path

    opts = options(tmp_path, 2)
    spec = {k: getattr(opts, k) for k in ("sim", "trials", "out", "overrides", "sim_log")}
    out = subprocess.run(
        [sys.executable, "-c", _CRASHING_CONSOLE, json.dumps(spec)],
        capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parents[3],
    )  # fmt: skip
    assert out.returncode == -9, out.stderr[-2000:]
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert info["armed"], info
    events = Path(info["session"]) / "events.jsonl"

    def phases() -> list[str]:
        lines = events.read_text().splitlines() if events.exists() else []
        rows = [json.loads(x) for x in lines if x.strip()]
        return [e["data"]["phase"] for e in rows if e["kind"] == "phase"], rows

    deadline = time.monotonic() + 90
    while "done" not in phases()[0]:
        assert time.monotonic() < deadline, phases()[0]
        time.sleep(0.5)
    seen, rows = phases()
    assert seen[-3:] == ["land", "landed", "done"], seen
    assert any("console has gone" in e["message"] for e in rows)

    def running(pid: int) -> bool:  # an orphan that has ended may linger as a zombie
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return False
        return stat.rsplit(")", 1)[1].split()[0] != "Z"

    deadline = time.monotonic() + 20  # and the engine process ends
    while running(info["engine"]):
        assert time.monotonic() < deadline, "the engine process is still running"
        time.sleep(0.2)
