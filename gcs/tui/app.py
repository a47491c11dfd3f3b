"""The operator console app: small widgets composed on one screen, fed by the campaign engine.

State flows one way: a timer (and every engine event) takes `Campaign.state` and
`Campaign.plot_data()` into the `view` reactive; its watcher hands the snapshot to each widget,
which renders it. Keys call the engine's commands in workers; the engine decides what is
allowed (`CampaignState.commands`), the footer greys out what is not and the status line says
why. The console adds no flight logic: quitting while armed lands through `Campaign.land`, and
whatever is still flying when the app ends is landed by the engine's shutdown.

`ConsoleApp(campaign)` runs live on a `gcs.campaign.Campaign` (connecting on start);
`ConsoleApp(view=ConsoleView(...), events=[...])` renders one fixed snapshot (screenshots,
snapshot tests).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from collections.abc import Awaitable, Callable, Iterable
from typing import Any, ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.reactive import reactive
from textual.widgets import Footer, Header

from gcs.events import Event
from gcs.tui.screens import EDITABLE_LEARNER_KEYS, ConfirmScreen, EditLearnerScreen
from gcs.tui.widgets import (
    COMMANDS,
    CommandStatus,
    ConsoleView,
    EventLog,
    GatePanel,
    LearningCurve,
    LinkPanel,
    MissionPanel,
    MocapPanel,
    PathPlot,
    TrialTable,
)

__all__ = ["ConsoleApp", "run_console"]

log = logging.getLogger(__name__)

_KEY_TO_COMMAND = {key: name for name, (key, _) in COMMANDS.items()}


class ConsoleApp(App[int]):
    """The console. `campaign`: a live `Campaign` (None with a fixed `view`); `connect`:
    connect to the vehicle on start when not connected; `refresh_hz` / `plot_hz`: how often the
    panels / the N-E plot follow the engine."""

    CSS_PATH = "console.tcss"
    TITLE = "kilc-gcs"
    SUB_TITLE = "operator console"
    HORIZONTAL_BREAKPOINTS: ClassVar = [(0, "-narrow"), (110, "-wide")]
    VERTICAL_BREAKPOINTS: ClassVar = [(0, "-short"), (36, "-tall")]
    BINDINGS: ClassVar = [
        *(Binding(key, name, label) for name, (key, label) in COMMANDS.items()),
        Binding("q", "quit", "quit"),
        Binding("ctrl+c", "quit", "quit", show=False, priority=True),
    ]

    view: reactive[ConsoleView | None] = reactive(None, init=False, always_update=True)

    def __init__(
        self,
        campaign=None,
        *,
        view: ConsoleView | None = None,
        events: Iterable[Event] = (),
        connect: bool = True,
        refresh_hz: float = 10.0,
        plot_hz: float = 4.0,
    ):
        super().__init__()
        if campaign is None and view is None:
            raise ValueError("campaign: give a Campaign, or a fixed view")
        self.campaign = campaign
        self._fixed_view = view
        self._fixed_events = list(events)
        self._connect = connect
        self._refresh_s = 1.0 / refresh_hz
        self._plot_every = max(1, round(refresh_hz / plot_hz))
        self._ticks = 0
        self._plot: dict = {}
        self._commands: dict[str, str | None] = {}
        self._poll_pending = False
        self._queue: asyncio.Queue | None = None
        self.quitting = False

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        yield Header(show_clock=False)
        with Horizontal(id="top"):
            yield LinkPanel(classes="panel", id="link")
            yield MocapPanel(classes="panel", id="mocap")
            yield MissionPanel(classes="panel", id="mission")
            yield GatePanel(classes="panel", id="gate")
        with Horizontal(id="middle"):
            yield PathPlot(id="path")
            with Vertical(id="right"):
                yield LearningCurve(id="curve")
                yield TrialTable(id="trials")
        yield EventLog(id="events", wrap=False, markup=False, max_lines=500)
        yield CommandStatus(id="status")
        yield Footer()

    def on_mount(self) -> None:
        events = self.query_one(EventLog)
        if self.campaign is None:
            for ev in self._fixed_events:
                events.add(ev)
            self.view = self._fixed_view
            return
        c = self.campaign
        if c.session is not None:
            self.sub_title = f"session {c.session.path}"
        for ev in list(c.events.history):
            events.add(ev)
        self._queue = c.events.subscribe()
        self.run_worker(self._follow_events(self._queue), name="events", group="view")
        self._poll(plot=True)
        self.set_interval(self._refresh_s, self._tick, name="poll")
        if self._connect and not c.state.vehicle.connected:
            self._run("connect", c.connect)

    def on_unmount(self) -> None:
        if self.campaign is not None and self._queue is not None:
            self.campaign.events.unsubscribe(self._queue)

    # ------------------------------------------------------------------ engine -> view
    async def _follow_events(self, queue: asyncio.Queue) -> None:
        log_widget = self.query_one(EventLog)
        while True:
            ev = await queue.get()
            log_widget.add(ev)
            self._poll_soon()

    def _poll_soon(self) -> None:
        """Follow the engine now (an event or a key changed something), once per burst."""
        if not self._poll_pending:
            self._poll_pending = True
            self.call_later(self._poll)

    def _tick(self) -> None:
        self._ticks += 1
        self._poll(plot=self._ticks % self._plot_every == 0)

    def _poll(self, plot: bool = False) -> None:
        self._poll_pending = False
        c = self.campaign
        if c is None:
            return
        if plot or not self._plot:
            self._plot = c.plot_data()
        self.view = ConsoleView(c.state, self._plot, time.monotonic())

    def watch_view(self, view: ConsoleView | None) -> None:
        if view is None:
            return
        for panel in (LinkPanel, MocapPanel, MissionPanel, GatePanel):
            self.query_one(panel).view = view
        self.query_one(CommandStatus).view = view
        self.query_one(TrialTable).show(view.state.results)
        self.query_one(LearningCurve).show(view.state.results)
        if view.plot:
            self.query_one(PathPlot).show(view.plot)
        if view.state.commands != self._commands:
            self._commands = dict(view.state.commands)
            self.refresh_bindings()

    # ------------------------------------------------------------------ commands
    def unavailable(self, name: str) -> str | None:
        """Why engine command `name` cannot run now (None: it can)."""
        if (
            name == "edit"
            and self.campaign is not None
            and not hasattr(self.campaign, "edit_learner")
        ):
            return "not supported by this engine"
        view = self.view
        if view is None:
            return "starting"
        return view.state.commands.get(name, "unknown command")

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action in COMMANDS:
            return True if self.unavailable(action) is None else None
        return True

    def say(self, message: str | Text, error: bool = False) -> None:
        """Show an operator message on the status line (errors red)."""
        if isinstance(message, str):
            message = Text(message, style="bold red" if error else "")
        self.query_one(CommandStatus).message = message

    def on_key(self, event) -> None:
        name = _KEY_TO_COMMAND.get(event.key)
        if name is not None:
            why = self.unavailable(name)
            if why is not None:
                key, label = COMMANDS[name]
                self.say(Text.assemble((f"{key} {label}", "bold"), f": {why}"))
                event.stop()

    def _run(self, what: str, command: Callable[[], Awaitable[Any]]) -> None:
        """Run an engine command in a worker; its failure is reported, never fatal."""

        async def job() -> None:
            from gcs.campaign import CampaignError
            from gcs.vehicle import VehicleError
            from mission.config import ConfigError

            try:
                await command()
            except (CampaignError, VehicleError, ConfigError, ValueError) as exc:
                self.say(f"{what}: {exc}", error=True)
            except Exception as exc:  # keep the console up while the vehicle flies
                log.exception("%s failed", what)
                self.say(f"{what}: unexpected error: {exc!r}", error=True)
            finally:
                self._poll_soon()

        self.run_worker(job(), name=what, group="commands")
        self._poll_soon()

    def _command(self, name: str) -> None:
        why = self.unavailable(name)
        key, label = COMMANDS[name]
        if why is not None:  # a key raced the footer: the engine would refuse it anyway
            self.say(Text.assemble((f"{key} {label}", "bold"), f": {why}"))
            return
        self.say(Text.assemble((f"{key} {label}", "bold"), ""))
        c = self.campaign
        run = {
            "takeoff": c.takeoff,
            "trial": c.run_trial,
            "auto": c.run,
            "hold": c.hold,
            "land": c.land,
            "kill": c.kill,
        }[name]
        self._run(label, run)

    def action_takeoff(self) -> None:
        self._command("takeoff")

    def action_trial(self) -> None:
        self._command("trial")

    def action_auto(self) -> None:
        self._command("auto")

    def action_pause(self) -> None:
        if self.unavailable("pause") is None:
            self.campaign.pause()
            self.say("p pause: the campaign stops after the current trial")
            self._poll_soon()

    def action_hold(self) -> None:
        self._command("hold")

    def action_land(self) -> None:
        self._command("land")

    def action_kill(self) -> None:
        if self.unavailable("kill") is not None:
            return

        def answered(yes: bool | None) -> None:
            if yes:
                self._command("kill")
            else:
                self.say("kill cancelled")

        self.push_screen(
            ConfirmScreen(
                "KILL the motors now? The vehicle falls out of the air.",
                yes="Kill",
                no="Cancel",
                danger=True,
            ),
            answered,
        )

    def action_edit(self) -> None:
        if self.unavailable("edit") is not None:
            return
        c = self.campaign
        values = {k: getattr(c.cfg.learner, k) for k in EDITABLE_LEARNER_KEYS}

        async def apply(changes: dict) -> None:
            c.set_learner_params(changes)  # validates (ConfigError naming the key), records

        def done(changes: dict | None) -> None:
            if changes:
                text = ", ".join(f"{k}={v}" for k, v in changes.items())
                self.say(f"learner parameters changed: {text}")
            self._poll_soon()

        self.push_screen(EditLearnerScreen(values, apply), done)

    async def action_quit(self) -> None:
        """Quit; while armed ask first, then land and disarm before leaving."""
        if self.campaign is None:
            self.exit(0)
            return
        if self.quitting:
            return
        st = self.campaign.state
        if not st.vehicle.armed:
            self.exit(0)
            return
        if st.pilot_control:
            question = "A pilot has control of the armed vehicle. Quit without commanding it?"
        else:
            question = "The vehicle is armed. Land and disarm, then quit?"

        def answered(yes: bool | None) -> None:
            if not yes:
                self.say("quit cancelled")
                return
            if st.pilot_control:
                self.exit(0)
                return
            self.quitting = True
            self.say("quitting: landing first")

            async def land_then_exit() -> None:
                await self.campaign.land()
                self.exit(0)

            async def guarded() -> None:
                try:
                    await land_then_exit()
                finally:
                    self.quitting = False

            self._run("quit", guarded)

        self.push_screen(ConfirmScreen(question, yes="Land and quit", no="Stay"), answered)


@contextlib.contextmanager
def _no_terminal_logging():
    """While the console owns the terminal, log lines to the terminal would tear the screen:
    detach the root logger's stream handlers (the events stay in the console and the session)."""
    root = logging.getLogger()
    detached = [h for h in root.handlers if isinstance(h, logging.StreamHandler)
                and not isinstance(h, logging.FileHandler)]  # fmt: skip
    for h in detached:
        root.removeHandler(h)
    try:
        yield
    finally:
        for h in detached:
            root.addHandler(h)


async def run_console(options) -> int:
    """`gcs tui`: open the campaign of `options` (a `gcs.runner.FlyOptions`), run the console
    until the operator quits, land and shut down, print the final table. Exit codes as
    `gcs fly`: 0, 1 error, 3 some trial aborted."""
    from gcs.campaign import final_table
    from gcs.runner import open_campaign

    with _no_terminal_logging():
        async with open_campaign(options) as campaign:
            app = ConsoleApp(campaign)
            loop = asyncio.get_running_loop()

            def terminate() -> None:  # SIGTERM: stop the trial; shutdown lands
                campaign.request_stop()
                app.exit(0)

            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(signal.SIGTERM, terminate)
            await app.run_async()
            print("landing and closing the session ...", flush=True)
    if campaign.session is not None:
        print(f"session: {campaign.session.path}")
    if campaign.results:
        print(final_table(campaign.results))
    if any(not r.ok for r in campaign.results):
        return 3
    return int(app.return_code or 0)
