"""The operator console app: small widgets composed on one screen, fed by the campaign engine.

State flows one way: a timer (and every engine event) takes `Campaign.state` and
`Campaign.plot_data()` into the `view` reactive; its watcher hands the snapshot to each widget,
which renders it. Keys call the engine's commands in workers; the engine decides what is
allowed (`CampaignState.commands`), the footer greys out what is not and the status line says
why. The console adds no flight logic: quitting while armed lands through `Campaign.land`, and
whatever is still flying when the app ends is landed by the engine's shutdown.

`ConsoleApp(link)` runs live on a campaign in its engine process (`gcs.tui.link.EngineLink`,
connecting on start): drawing never shares an interpreter with the loop that streams the
setpoints;
`ConsoleApp(view=ConsoleView(...), events=[...])` renders one fixed snapshot (screenshots,
snapshot tests).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import time
from collections.abc import Iterable
from typing import ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.reactive import reactive
from textual.widgets import Footer, Header

from gcs.engine.events import Event
from gcs.tui.link import EngineGone, EngineLink, RemoteCommand, lower_console_priority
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
    """The console. `link`: the `EngineLink` of a started campaign (`campaign` is then its
    `EngineProxy`; both None with a fixed `view`); `connect`: connect to the vehicle on start
    when not connected; `refresh_hz` / `plot_hz`: how often the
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
        Binding("ctrl+l", "redraw", "redraw", show=False, priority=True),
    ]

    view: reactive[ConsoleView | None] = reactive(
        None, init=False, always_update=True, repaint=False
    )

    def __init__(
        self,
        link: EngineLink | None = None,
        *,
        view: ConsoleView | None = None,
        events: Iterable[Event] = (),
        connect: bool = True,
        refresh_hz: float = 5.0,
        plot_hz: float = 2.5,
    ):
        super().__init__()
        if link is None and view is None:
            raise ValueError("link: give an EngineLink, or a fixed view")
        self.link = link
        self.campaign = link.campaign if link is not None else None
        self._fixed_view = view
        self._fixed_events = list(events)
        self._connect = connect
        self._refresh_s = 1.0 / refresh_hz
        self._plot_every = max(1, round(refresh_hz / plot_hz))
        self._ticks = 0
        self._plot: dict = {}
        self._commands: dict[str, str | None] = {}
        self._polling = False
        self._poll_again = False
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

    async def on_mount(self) -> None:
        events = self.query_one(EventLog)
        if self.link is None:
            for ev in self._fixed_events:
                events.add(ev)
            self.view = self._fixed_view
            return
        c = self.campaign
        if c.session is not None:
            self.sub_title = f"session {c.session.path}"
        for ev in await self.link.listen(self._on_event):
            events.add(ev)
        await self._poll(plot=True)
        self.set_interval(self._refresh_s, self._tick, name="poll")
        if self._connect and not self.view.state.vehicle.connected:
            self._run("connect", c.connect)

    async def on_unmount(self) -> None:
        if self.link is not None:
            await self.link.unlisten()

    # ------------------------------------------------------------------ engine -> view
    def _on_event(self, event: Event) -> None:
        """An engine event (handed over to this loop): log it and follow the engine now."""
        with contextlib.suppress(Exception):  # the app may be closing
            self.query_one(EventLog).add(event)
            self._poll_soon()

    def _poll_soon(self) -> None:
        """Follow the engine now (an event or a key changed something)."""
        if self.link is not None:
            self.run_worker(self._poll(), group="poll")

    async def _tick(self) -> None:
        self._ticks += 1
        await self._poll(plot=self._ticks % self._plot_every == 0)

    async def _poll(self, plot: bool = False) -> None:
        """Take a snapshot from the engine into `view`; one at a time (a request arriving
        meanwhile is served right after)."""
        if self._polling:
            self._poll_again = True
            return
        self._polling = True
        try:
            while True:
                self._poll_again = False
                state, arrays = await self.link.snapshot(plot or not self._plot)
                if arrays is not None:
                    self._plot = arrays
                self.view = ConsoleView(state, self._plot, time.monotonic())
                plot = False
                if not self._poll_again:
                    break
        finally:
            self._polling = False

    def watch_view(self, view: ConsoleView | None) -> None:
        if view is None or not self.screen.is_attached:
            return
        with contextlib.suppress(NoMatches):  # a snapshot arriving while the app closes
            self._show(view)

    def _show(self, view: ConsoleView) -> None:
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
        view = self.view
        if view is None:
            return "starting"
        return view.state.commands.get(name, "unknown command")

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if (action in COMMANDS or action == "quit") and self.screen.is_modal:
            return None  # a dialog is open: it answers first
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
        if name is not None and not self.screen.is_modal:
            why = self.unavailable(name)
            if why is not None:
                key, label = COMMANDS[name]
                self.say(Text.assemble((f"{key} {label}", "bold"), f": {why}"))
                event.stop()

    def _run(self, what: str, command: RemoteCommand) -> None:
        """Run engine command `command()` on the engine loop from a worker; its failure is
        reported on the status line, never fatal."""

        async def job() -> None:
            from gcs.engine.campaign import CampaignError
            from gcs.link.vehicle import VehicleError
            from mission.config import ConfigError

            try:
                await self.link.call(command)
            except (CampaignError, VehicleError, ConfigError, ValueError, EngineGone) as exc:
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
            self._run("pause", self.campaign.pause)
            self.say("p pause: the campaign stops after the current trial")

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
            # validated by the engine (ConfigError naming the key) and recorded as an event
            await self.link.call(c.set_learner_params, changes)

        def done(changes: dict | None) -> None:
            if changes:
                text = ", ".join(f"{k}={v}" for k, v in changes.items())
                self.say(f"learner parameters changed: {text}")
            self._poll_soon()

        self.push_screen(EditLearnerScreen(values, apply), done)

    def action_redraw(self) -> None:
        """Ctrl+L: repaint the whole screen (a terminal that lost it; a browser joining a
        served console, `gcs.tui.screen_share`)."""
        self.screen.refresh()

    async def action_quit(self) -> None:
        """Quit; while armed ask first, then land and disarm before leaving."""
        if self.link is None or self.view is None:
            self.exit(0)
            return
        if self.quitting:
            return
        st = self.view.state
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

            c = self.campaign

            async def land_then_exit() -> None:
                try:
                    await self.link.call(c.land)
                except Exception as exc:
                    self.say(f"quit: landing failed, staying: {exc}", error=True)
                    return
                finally:
                    self.quitting = False
                self.exit(0)

            self.run_worker(land_then_exit(), group="commands")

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


def _stop_engine(link: EngineLink) -> bool:
    """`link.stop()`; True when Ctrl-C ended the wait (the engine process lands regardless)."""
    try:
        link.stop()
    except KeyboardInterrupt:
        pid = link.process.pid if link.process is not None else "?"
        print(f"interrupted: the engine (process {pid}) goes on landing", flush=True)
        return True
    return False


def run_console(options) -> int:
    """`gcs tui`: open the campaign of `options` (a `gcs.runner.FlyOptions`) in the engine
    process, run the console until the operator quits, then shut the campaign down (land,
    disarm, summary) and print the final table. Exit codes as `gcs fly`: 0, 3 some trial
    aborted, 130 interrupted while the engine was still landing (it lands regardless)."""
    from gcs.engine.campaign import final_table

    with _no_terminal_logging():
        link = EngineLink(options)
        campaign = link.start()
        lower_console_priority()  # the drawing yields the CPU to the engine
        app = ConsoleApp(link)

        def terminate(signum, frame) -> None:  # SIGTERM: stop the trial; shutdown lands
            link.call_soon(campaign.request_stop)
            app.exit(0)

        previous = signal.signal(signal.SIGTERM, terminate)
        try:
            app.run()
        finally:
            signal.signal(signal.SIGTERM, previous)
            print("landing (if needed) and closing the session ...", flush=True)
            interrupted = _stop_engine(link)
    if interrupted:
        return 130
    if campaign.session is not None:
        print(f"session: {campaign.session.path}")
    if campaign.results:
        print(final_table(campaign.results))
    if any(not r.ok and not r.flown_again for r in campaign.results):
        return 3  # an aborted attempt that was flown again is not a failure
    return int(app.return_code or 0)
