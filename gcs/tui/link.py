"""The campaign engine on its own thread and event loop, and the console's handle on it.

Drawing a terminal screen costs tens of milliseconds of Python; on the engine's event loop
that would delay the offboard setpoint stream by as much. So the console runs the engine
(`gcs.runner.open_campaign`, the same as `gcs fly`) on a dedicated thread with its own asyncio
loop and reaches it only through this handle: commands and state snapshots are submitted to
the engine loop (`asyncio.run_coroutine_threadsafe`) and awaited from the console's loop,
events are handed over with `call_soon_threadsafe`. The engine never waits for the console.
While the console runs, `low_latency_runtime` keeps the interpreter itself (GIL hand-over,
garbage collection) from stalling the engine thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import gc
import inspect
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any

from gcs.events import Event
from gcs.state import CampaignState

__all__ = ["EngineLink", "collect_full", "low_latency_runtime"]


class EngineLink:
    """`open_campaign(options)` on an engine thread (or `opener()`, any async context manager
    yielding a Campaign: benchmarks).

    `start()` opens the campaign (raising what opening raised: ConfigError, SimError, ...),
    `stop()` leaves it (the engine's shutdown lands, disarms and writes the summary) and joins
    the thread. `campaign` is for reading its fixed configuration (`cfg`, `n_trials`,
    `session`); everything live goes through `call`, `snapshot` and `listen`."""

    def __init__(self, options=None, *, opener=None):
        if (options is None) == (opener is None):
            raise ValueError("options: give FlyOptions or an opener, not both")
        self.options = options
        self._opener = opener
        self.campaign = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.shutdown_error: BaseException | None = None

    # ------------------------------------------------------------------ lifetime
    def start(self, timeout: float = 60.0):
        """Open the campaign on the engine thread; returns it once it is ready."""
        self._thread = threading.Thread(target=self._main, name="gcs-engine", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"the campaign did not open within {timeout:.0f} s")
        if self._error is not None:
            self._thread.join(5.0)
            raise self._error
        return self.campaign

    def stop(self, timeout: float = 120.0) -> None:
        """Shut the campaign down (land, disarm, summary, close) and end the thread."""
        if self._thread is None:
            return
        if self.loop is not None and self._stop is not None and self._thread.is_alive():
            self.loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise TimeoutError(f"the campaign did not shut down within {timeout:.0f} s")

    def _main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # reported by start() / kept for the caller
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                self.shutdown_error = exc

    async def _serve(self) -> None:
        from gcs.runner import open_campaign

        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        opened = open_campaign(self.options) if self._opener is None else self._opener()
        async with opened as campaign:
            self.campaign = campaign
            self._ready.set()
            await self._stop.wait()

    # ------------------------------------------------------------------ calls
    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run `fn(*args)` on the engine loop (awaiting it there if it returns an awaitable)
        and return its result to the calling loop; exceptions propagate."""

        async def run() -> Any:
            out = fn(*args)
            if inspect.isawaitable(out):
                out = await out
            return out

        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(run(), self.loop))

    def call_soon(self, fn: Callable[..., Any], *args: Any) -> None:
        """Fire and forget `fn(*args)` on the engine loop (thread-safe, also from signals)."""
        if self.loop is not None and not self.loop.is_closed():
            self.loop.call_soon_threadsafe(fn, *args)

    async def snapshot(self, plot: bool) -> tuple[CampaignState, dict | None]:
        """The engine's state now and, when `plot`, its N-E plot arrays (built on the engine
        loop, so they are consistent with the engine's own view)."""
        c = self.campaign
        return await self.call(lambda: (c.state, c.plot_data() if plot else None))

    async def listen(self, callback: Callable[[Event], None]) -> list[Event]:
        """Have `callback(event)` called on the calling loop for every later event; returns
        the history so far (no event is missed or repeated between the two)."""
        loop = asyncio.get_running_loop()
        context = contextvars.copy_context()  # e.g. Textual's active app

        def forward(event: Event) -> None:
            with contextlib.suppress(RuntimeError):  # the console's loop has closed
                loop.call_soon_threadsafe(callback, event, context=context)

        def subscribe() -> list[Event]:
            self.campaign.events.add_listener(forward)
            return list(self.campaign.events.history)

        self._forward = forward
        return await self.call(subscribe)

    async def unlisten(self) -> None:
        forward = getattr(self, "_forward", None)
        if forward is not None and self.loop is not None and not self.loop.is_closed():
            self.call_soon(self.campaign.events.remove_listener, forward)


@contextlib.contextmanager
def low_latency_runtime(switch_interval_s: float = 0.0005) -> Iterator[None]:
    """Keep the interpreter from stalling the engine thread while the console draws.

    Two stalls matter: the GIL switch interval (a thread woken by the network waits up to
    5 ms by default behind a thread that is drawing; shortened here) and the cyclic garbage
    collector, whose full passes scan the whole heap (Textual, MAVSDK, Zenoh, numpy) and hold
    the GIL for 100-400 ms on a loaded machine, longer than the autopilot's vision timeout
    allows. Inside this context the heap alive now is frozen (`gc.freeze`) and only the young
    generations are collected automatically (well under a millisecond each); the caller runs
    `collect_full()` while nothing flies."""
    old_interval = sys.getswitchinterval()
    old_threshold = gc.get_threshold()
    gc.collect()
    gc.freeze()
    gc.set_threshold(old_threshold[0] or 700, old_threshold[1] or 10, 1_000_000)
    sys.setswitchinterval(switch_interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(old_interval)
        gc.set_threshold(*old_threshold)
        gc.unfreeze()


def collect_full() -> None:
    """A full collection, then freeze what survived (only while the vehicle is not flying)."""
    gc.collect()
    gc.freeze()
