"""Campaign events: what happened, when, for every view (CLI lines, TUI log, session file).

An `EventBus` keeps the history, calls synchronous listeners and feeds any number of asyncio
queues, so a view that renders slowly can never stall the flight loop (its queue is bounded;
the oldest events are dropped for that view only, never from the history).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

log = logging.getLogger(__name__)

__all__ = ["Event", "EventBus", "Level"]

Level = Literal["info", "warning", "error"]


@dataclass(frozen=True)
class Event:
    """One campaign event.

    `t` monotonic s (the GCS clock every recorded sample uses), `wall` Unix time s, `kind` a
    short machine-readable tag (phase, command, gate, trial_start, trial_result, abort,
    failsafe, link, vehicle, mocap, learner, warning, error, campaign), `level` for highlighting,
    `j` the trial it belongs to (None outside trials), `data` JSON-serialisable details.
    """

    t: float
    wall: float
    kind: str
    message: str
    level: Level = "info"
    j: int | None = None
    data: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class EventBus:
    """History + listeners + per-view queues."""

    def __init__(self, maxlen_queue: int = 1000):
        self.history: list[Event] = []
        self._listeners: list[Callable[[Event], None]] = []
        self._queues: list[asyncio.Queue[Event]] = []
        self._maxlen = maxlen_queue

    def add_listener(self, cb: Callable[[Event], None]) -> None:
        """`cb(event)` is called synchronously on the event loop for every new event."""
        self._listeners.append(cb)

    def remove_listener(self, cb: Callable[[Event], None]) -> None:
        with contextlib.suppress(ValueError):
            self._listeners.remove(cb)

    def subscribe(self) -> asyncio.Queue[Event]:
        """A bounded queue receiving every later event (drop-oldest when full)."""
        q: asyncio.Queue[Event] = asyncio.Queue(self._maxlen)
        self._queues.append(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[Event]) -> None:
        with contextlib.suppress(ValueError):
            self._queues.remove(q)

    def emit(
        self,
        kind: str,
        message: str,
        level: Level = "info",
        j: int | None = None,
        **data: Any,
    ) -> Event:
        event = Event(time.monotonic(), time.time(), kind, message, level, j, data)
        self.history.append(event)
        getattr(log, "info" if level == "info" else level)("%s: %s", kind, message)
        for cb in list(self._listeners):
            try:
                cb(event)
            except Exception:
                log.exception("event listener failed")
        for q in list(self._queues):
            if q.full():
                with contextlib.suppress(asyncio.QueueEmpty):
                    q.get_nowait()
            q.put_nowait(event)
        return event
