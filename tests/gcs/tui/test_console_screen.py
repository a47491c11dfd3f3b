"""The console's screen from fixed states (no flight): snapshots of the main screen in two
states, the disabled-command reasons, the kill question and the learner editor. Fast."""

from __future__ import annotations

import pytest
from console_helpers import shown
from fixed_states import finished_view, streaming_view
from textual.app import App
from textual.widgets import Input

from gcs.tui.app import ConsoleApp
from gcs.tui.screens import ConfirmScreen, EditLearnerScreen
from gcs.tui.widgets import CommandStatus, GatePanel, MissionPanel, TrialTable


def fixed(make) -> ConsoleApp:
    view, events = make()
    return ConsoleApp(view=view, events=events)


def test_snapshot_trial_streaming_at_120x40(snap_compare):
    assert snap_compare(fixed(streaming_view), terminal_size=(120, 40))


def test_snapshot_finished_campaign_at_100x30(snap_compare):
    assert snap_compare(fixed(finished_view), terminal_size=(100, 30))


async def test_disabled_commands_say_why():
    app = fixed(finished_view)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        assert app.check_action("land", ()) is None  # greyed out in the footer
        assert app.check_action("takeoff", ()) is True
        await pilot.press("l")
        status = shown(app.query_one(CommandStatus))
        assert status.splitlines()[0] == "l land: not flying"
        assert "n all trials flown" in status and "k not armed" in status
        await pilot.press("k")  # not armed: no kill question
        assert not isinstance(app.screen, ConfirmScreen)
        assert "k kill: not armed" in shown(app.query_one(CommandStatus))


async def test_streaming_state_is_shown():
    app = fixed(streaming_view)
    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.pause()
        mission = shown(app.query_one(MissionPanel))
        assert "TRIAL" in mission and "2 of 3 (j=1)" in mission and "4.2 s" in mission
        gate = shown(app.query_one(GatePanel))
        assert "PASS" in gate and "1.2/5.0 cm" in gate and "1.8/5.0 cm/s" in gate
        assert app.query_one(TrialTable).row_count == 1
        assert app.check_action("trial", ()) is None and app.check_action("kill", ()) is True


class _Host(App):
    def __init__(self, screen):
        super().__init__()
        self.dialog = screen
        self.result = "pending"

    def on_mount(self) -> None:
        self.push_screen(self.dialog, lambda r: setattr(self, "result", r))


async def test_kill_question_defaults_to_no():
    host = _Host(ConfirmScreen("KILL?", yes="Kill", no="Cancel", danger=True))
    async with host.run_test() as pilot:
        await pilot.press("enter")  # the focused button is Cancel
        assert host.result is False
    host = _Host(ConfirmScreen("KILL?", yes="Kill", no="Cancel", danger=True))
    async with host.run_test() as pilot:
        await pilot.press("y")
        assert host.result is True


@pytest.fixture(scope="module")
def campaign():
    """A real campaign engine, not connected (editing needs no vehicle)."""
    from gcs.engine.campaign import Campaign
    from mission.config import load_config
    from mission.plan import build_plan

    return Campaign(build_plan(load_config(None, {"trajectory.omega": 1.2})), n_trials=2)


async def test_learner_editor_is_validated_by_the_engine(campaign):
    keys = ("sigma", "w_du")
    values = {k: getattr(campaign.cfg.learner, k) for k in keys}

    async def apply(changes):
        campaign.set_learner_params(changes)

    host = _Host(EditLearnerScreen(values, apply))
    async with host.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        field = host.screen.query_one("#f-sigma", Input)
        field.value = "-1"
        await pilot.press("enter")  # submit from the focused field
        await pilot.pause()
        error = str(host.screen.query_one("#error").content)
        assert "refused" in error and "learner.sigma" in error, error
        assert host.result == "pending"
        field.value = "0.25"
        host.screen.query_one("#f-w_du", Input).focus()
        await pilot.press("enter")
        await pilot.pause()
    assert host.result == {"sigma": 0.25}
    assert campaign.cfg.learner.sigma == 0.25
    assert any(e.kind == "learner" and "sigma" in e.message for e in campaign.events.history)
