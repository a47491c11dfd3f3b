"""PX4's events and health-and-arming-check reports, read through MAVSDK's Events plugin.

PX4 (release 1.14 on) sends most of its reasons - why arming or a mode was refused, which
failsafe triggered - as MAVLink EVENT messages: an event id, a sequence number and binary
arguments, no text (``src/lib/events``, ``src/modules/mavlink/mavlink_events.cpp``). The text
comes from the vehicle's event metadata (libevents JSON), which MAVSDK downloads itself on
connect: COMMAND_LONG REQUEST_MESSAGE(COMPONENT_METADATA) -> the general metadata file by
MAVLink FTP -> its ``type 4`` (events) file by MAVLink FTP. Until that metadata is in, MAVSDK
queues the events (up to 50); without it no event is ever decoded. MAVSDK re-requests missed
sequence numbers itself (REQUEST_EVENT, libevents ``protocol/receive.h``).

The health and arming checks (``src/modules/commander/HealthAndArmingChecks/``) are events of
the groups ``arming_check`` and ``health``: MAVSDK keeps them out of ``subscribe_events`` and
assembles them into a report (the current mode's can-arm and problems) instead. A refused arm
in PX4 1.14 sends no event of its own (``ArmStateMachine.cpp`` relies on that report), so the
reason of a refused arm is the report's problems; a refused mode switch and a failsafe are
``default`` events (``commander_modeswitch_not_avail``, ``commander_failsafe_enter_generic``)
whose text MAVSDK completes with the report's problems.

Times are `time.monotonic` seconds of arrival at the GCS.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from gcs.link.status import TelemetryMixin

log = logging.getLogger("gcs.link.events")

# MAVSDK Events.LogLevel (= PX4 events::Log, external level): lower is more severe.
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = range(8)

#: PX4 events (namespace px4) that say a command was refused; their text is the reason.
REFUSAL_EVENTS = (
    "commander_arm_denied",  # prefix: _throttle_center, _throttle_high, _not_manual, ...
    "commander_transition_denied",
    "commander_disarming_denied",
    "commander_modeswitch_not_avail",
    "commander_takeoff_denied",
    "commander_mission_start_denied",
    "commander_unsupported_auto_mode",
)


@dataclass(frozen=True)
class PX4Event:
    """One decoded PX4 event: `level` 0 (emergency) .. 7 (debug), `message` the one-line text
    (MAVSDK has already filled in its arguments), `description` the longer help text ("" when
    none), `namespace`/`name` the event's identity (e.g. "px4"/"commander_armed_by")."""

    t: float
    level: int
    message: str
    description: str = ""
    namespace: str = ""
    name: str = ""

    @property
    def text(self) -> str:
        """`message` on one line (MAVSDK appends a mode's problems on new lines)."""
        return one_line(self.message)

    @property
    def is_refusal(self) -> bool:
        return any(self.name.startswith(n) for n in REFUSAL_EVENTS)


@dataclass(frozen=True)
class Problem:
    """One failing health or arming check: `message` PX4's text, `level` as in PX4Event,
    `component` PX4's health component ("local_position_estimate", "" when none)."""

    message: str
    description: str = ""
    level: int = ERROR
    component: str = ""


@dataclass(frozen=True)
class Readiness:
    """PX4's latest health-and-arming-check report, received at `t`.

    `mode` is the mode the report is for (the pilot's intended mode, e.g. "Hold"); `can_arm`
    maps mode names to whether arming in them is allowed (disarmed) or they can run (armed) -
    MAVSDK reports the current mode only. `problems` are the checks that concern `mode`,
    `all_problems` every failing check; `errors` the health components in error.
    """

    t: float
    mode: str
    can_arm: dict[str, bool]
    problems: tuple[Problem, ...] = ()
    all_problems: tuple[Problem, ...] = ()
    errors: tuple[str, ...] = ()

    @property
    def ready(self) -> bool:
        """Arming (or, armed, running) the current mode is allowed."""
        return bool(self.can_arm.get(self.mode, False))

    def reasons(self) -> list[str]:
        """What stops the current mode: every problem, most severe first (stable in PX4's
        order). PX4's level is not whether a check blocks: PX4 SITL 1.14 reports the check
        that refuses the arm, "No valid mission available" (COM_ARM_MIS_REQ = 1), at INFO
        beside a non-blocking "No manual control input" at WARNING."""
        ordered = sorted(self.problems, key=lambda p: p.level)
        return list(dict.fromkeys(p.message for p in ordered))


def one_line(text: str) -> str:
    """MAVSDK's multi-line event text ("X\\n- a\\n- b\\n") as "X: a; b"."""
    lines = [ln.strip().removeprefix("- ").strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if len(lines) <= 1:
        return lines[0] if lines else ""
    return f"{lines[0]}: " + "; ".join(lines[1:])


def event_from_mavsdk(ev: Any, t: float) -> PX4Event:
    """A MAVSDK ``events.Event`` received at `t` as a PX4Event."""
    return PX4Event(
        t=t,
        level=int(ev.log_level),
        message=str(ev.message),
        description=str(ev.description),
        namespace=str(ev.event_namespace),
        name=str(ev.event_name),
    )


def _problem(p: Any) -> Problem:
    return Problem(str(p.message), str(p.description), int(p.log_level), str(p.health_component))


def readiness_from_mavsdk(report: Any, t: float) -> Readiness:
    """A MAVSDK ``events.HealthAndArmingCheckReport`` received at `t` as a Readiness."""
    cur = report.current_mode_intention
    return Readiness(
        t=t,
        mode=str(cur.mode_name),
        can_arm={str(cur.mode_name): bool(cur.can_arm_or_run)},
        problems=tuple(_problem(p) for p in cur.problems),
        all_problems=tuple(_problem(p) for p in report.all_problems),
        errors=tuple(str(c.name) for c in report.health_components if c.has_error),
    )


def refusal_texts(
    events: Iterable[PX4Event], since_t: float, readiness: Readiness | None = None
) -> list[str]:
    """Why the autopilot refused a command sent at `since_t` (monotonic s), [] when unknown.

    The texts of the refusal events received since `since_t` (``REFUSAL_EVENTS``, else any
    event of level CRITICAL or worse), then the problems of the latest `readiness` report if
    it says the current mode cannot arm: PX4 1.14's only answer to a refused arm, and what
    PX4 main's "Arming denied: Resolve system health failures first" leaves unsaid.
    """
    recent = [e for e in events if e.t >= since_t]
    texts = [e.text for e in recent if e.is_refusal] or [
        e.text for e in recent if e.level <= CRITICAL
    ]
    if readiness is not None and not readiness.ready:
        texts += readiness.reasons()
    return list(dict.fromkeys(t for t in texts if t))


def refusal_reason(
    events: Iterable[PX4Event], since_t: float, readiness: Readiness | None = None
) -> str:
    """`refusal_texts` joined with "; " ("" when unknown)."""
    return "; ".join(refusal_texts(events, since_t, readiness))


def combine_reasons(statustexts: Iterable[str], event_texts: Iterable[str]) -> str:
    """One reason from the STATUSTEXTs received since a command and the events' texts
    (`refusal_texts`), "; "-joined, without an event text a STATUSTEXT already holds (PX4
    and the mock send "Preflight Fail: <event text>" beside some events)."""
    parts = list(dict.fromkeys(t for t in statustexts if t))
    parts += [t for t in event_texts if t and not any(t in p for p in parts)]
    return "; ".join(dict.fromkeys(parts))


class EventsHandle:
    """The running subscriptions of `start_events`: `tasks`, and `close()` to stop them."""

    def __init__(self, plugin: Any, tasks: Sequence[asyncio.Task]) -> None:
        self.plugin = plugin
        self.tasks = list(tasks)

    async def close(self) -> None:
        """Cancel the subscriptions and release the plugin (safe to call twice)."""
        for task in self.tasks:
            task.cancel()
        for task in self.tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self.tasks.clear()
        if self.plugin is not None:
            with contextlib.suppress(Exception):
                self.plugin.destroy()
            self.plugin = None


def start_events(
    system: Any,
    on_event: Callable[[PX4Event], None],
    on_report: Callable[[Readiness], None],
) -> EventsHandle:
    """Subscribe to the PX4 events and health reports of a MAVSDK ``System``; call
    `on_event(PX4Event)` and `on_report(Readiness)` on the event loop for each. A callback
    that raises is logged, never stops the stream. Needs a running event loop."""
    from mavsdk.asyncio.plugins.events import EventsAsync

    plugin = EventsAsync(system)

    def pump(subscribe: Callable[[], Any], convert: Callable, handle: Callable):
        """The telemetry streams' pump (`TelemetryMixin._pump_stream`: errors logged, never
        stopping the stream), each message converted and stamped on arrival."""
        return TelemetryMixin._pump_stream(
            subscribe, lambda msg: handle(convert(msg, time.monotonic()))
        )

    tasks = [
        asyncio.create_task(pump(plugin.subscribe_events, event_from_mavsdk, on_event)),
        asyncio.create_task(
            pump(plugin.subscribe_health_and_arming_checks, readiness_from_mavsdk, on_report)
        ),
    ]
    return EventsHandle(plugin, tasks)


class EventsMixin:
    """The vehicle's PX4 events (`px4_events`, the last 100) and latest `readiness` report,
    kept by `start_events`; `events_reasons(since)` is `refusal_texts` over them."""

    def __init__(self) -> None:
        self.px4_events: list[PX4Event] = []
        self.readiness: Readiness | None = None
        self._events: EventsHandle | None = None

    def _start_px4_events(self, system: Any) -> None:
        self._events = start_events(system, self._on_px4_event, self._on_readiness)

    async def _stop_px4_events(self) -> None:
        if self._events is not None:
            await self._events.close()
            self._events = None

    def _on_px4_event(self, ev: PX4Event) -> None:
        self.px4_events.append(ev)
        del self.px4_events[:-100]
        log.info("PX4 event %s: %s", ev.name, ev.text)
        notify = getattr(self, "_notify", None)  # the Vehicle's listeners (gcs.link.status)
        if notify is not None:
            notify("px4_event", ev)

    def _on_readiness(self, r: Readiness) -> None:
        self.readiness = r

    def events_reasons(self, since: float, report: bool = True) -> list[str]:
        """`refusal_texts` of the events since `since` (monotonic s), and of the latest
        health report when `report` (a refused arm or mode change: the report is about
        those)."""
        return refusal_texts(self.px4_events, since, self.readiness if report else None)
