"""The console's handle on the campaign engine, which runs in a process of its own.

`EngineLink` starts `gcs.tui.engine_proc.engine_main` in a child process ('spawn': a fresh
interpreter sharing no GIL, no garbage collector and no imported state with the console), so
drawing the screen can never delay the offboard setpoint stream. Commands go by name
(`EngineProxy.takeoff` is a `RemoteCommand`, `await link.call(proxy.takeoff)` runs it on the
engine loop and returns its result or raises its exception); state snapshots and plot arrays
are answered on request; events and log records are streamed back as they happen. A sender
thread on each side owns the pipe it writes, so neither loop ever waits on a pipe, and a
receiver thread here hands every answer to the loop that asked (`call_soon_threadsafe`).

Whatever ends the console, the engine lands first: `stop()` asks it to shut down (land,
disarm, summary) and waits; if the console process dies, the engine sees end-of-file on its
command pipe and does the same; SIGINT / SIGTERM reaching the engine process do the same.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import itertools
import logging
import multiprocessing as mp
import os
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.engine.events import Event
from gcs.engine.state import CampaignState
from gcs.tui.engine_proc import COMMANDS, EngineGone, engine_main, unpack_error

__all__ = [
    "CONSOLE_NICE",
    "EngineGone",
    "EngineLink",
    "EngineProxy",
    "RemoteCommand",
    "SessionRef",
    "lower_console_priority",
]

CONSOLE_NICE = 10
"""How much lower than the engine the console process runs (a nice increment)."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RemoteCommand:
    """The campaign command `name` of the engine process; pass it to `EngineLink.call` or
    `EngineLink.call_soon` (calling it directly is an error: it does not run here)."""

    name: str

    def __call__(self, *args: Any) -> Any:
        raise TypeError(f"{self.name}: a command of the engine process; use EngineLink.call")


@dataclass(frozen=True)
class SessionRef:
    """Where the engine records the campaign (the session folder)."""

    path: Path


class EventMirror:
    """The engine's event history as received so far (`history`, oldest first)."""

    def __init__(self, history: list[Event]):
        self.history: list[Event] = list(history)


class EngineProxy:
    """The console's view of the `Campaign` in the engine process: its fixed configuration
    (`cfg`, kept current after `set_learner_params`; `n_trials`; `session`), the state of the
    last snapshot (`state`, `results`, `next_j`), the events received (`events.history`) and
    each command of `gcs.tui.engine_proc.COMMANDS` as a `RemoteCommand` attribute."""

    def __init__(self, info: dict):
        self.cfg = info["cfg"]
        self.n_trials: int = info["n_trials"]
        self.session = SessionRef(Path(info["session"])) if info["session"] else None
        self.events = EventMirror(info["history"])
        self.state: CampaignState = info["state"]

    @property
    def results(self) -> list:
        return list(self.state.results)

    @property
    def next_j(self) -> int:
        return self.state.j

    def __getattr__(self, name: str) -> RemoteCommand:
        if name in COMMANDS:
            return RemoteCommand(name)
        raise AttributeError(name)


class EngineLink:
    """`open_campaign(options)` in an engine process (or `opener()`: a picklable callable
    returning an async context manager that yields a Campaign; benchmarks).

    `start()` opens the campaign (raising what opening raised: ConfigError, SimError, ...) and
    returns its `EngineProxy` (also `campaign`); `stop()` leaves it (the engine's shutdown
    lands, disarms and writes the summary) and waits for the process to end. Everything live
    goes through `call`, `call_soon`, `get`, `snapshot` and `listen`."""

    def __init__(self, options=None, *, opener=None):
        if (options is None) == (opener is None):
            raise ValueError("options: give FlyOptions or an opener, not both")
        self.options = options
        self._opener = opener
        self.campaign: EngineProxy | None = None
        self.process: mp.process.BaseProcess | None = None
        self.shutdown_error: BaseException | None = None
        self._error: BaseException | None = None
        self._ready = threading.Event()
        self._closed = threading.Event()
        self._gone = False
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._pending: dict[int, tuple[asyncio.Future, asyncio.AbstractEventLoop]] = {}
        self._listeners: list[tuple[Callable, asyncio.AbstractEventLoop, Any]] = []
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self._commands = None
        self._replies = None

    # ------------------------------------------------------------------ lifetime
    def start(self, timeout: float = 90.0) -> EngineProxy:
        """Start the engine process and open the campaign there; returns its proxy once it
        is ready."""
        ctx = mp.get_context("spawn")
        cmd_rx, self._commands = ctx.Pipe(duplex=False)
        self._replies, rep_tx = ctx.Pipe(duplex=False)
        levels = {"": logging.getLogger().level}
        for name in ("gcs", "gcs.engine.events", "mission", "learner"):
            levels[name] = logging.getLogger(name).level
        self.process = ctx.Process(
            target=engine_main,
            args=(cmd_rx, rep_tx, self.options, self._opener, levels),
            name="gcs-engine",
            daemon=False,  # never killed with the console: it lands the vehicle first
        )
        self.process.start()
        cmd_rx.close()  # only the engine holds these ends: end-of-file reaches the other side
        rep_tx.close()
        threading.Thread(target=self._receive_all, name="engine-receiver", daemon=True).start()
        threading.Thread(target=self._send_all, name="engine-commands", daemon=True).start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"the campaign did not open within {timeout:.0f} s")
        if self._error is not None:
            self.process.join(10.0)
            raise self._error
        return self.campaign

    def stop(self, timeout: float = 120.0) -> None:
        """Shut the campaign down (land, disarm, summary, close) and end the process."""
        if self.process is None:
            return
        self._out.put(("stop",))
        self._out.put(None)  # then close the command pipe
        self.process.join(timeout)
        if self.process.is_alive():
            raise TimeoutError(f"the campaign did not shut down within {timeout:.0f} s")
        self._closed.wait(5.0)

    @property
    def alive(self) -> bool:
        """The engine process is running and answering."""
        return self.process is not None and self.process.is_alive() and not self._gone

    # ------------------------------------------------------------------ pipe threads
    def _send_all(self) -> None:
        while True:
            message = self._out.get()
            if message is None:
                break
            try:
                self._commands.send(message)
            except (BrokenPipeError, ConnectionError, EOFError, OSError):
                break
            except Exception as exc:  # an argument that does not pickle
                if len(message) > 1 and message[1] is not None:
                    self._resolve(message[1], False, TypeError(f"{message[2]}: {exc}"))
        with contextlib.suppress(Exception):
            self._commands.close()

    def _receive_all(self) -> None:
        try:
            while True:
                try:
                    message = self._replies.recv()
                except (EOFError, OSError):
                    break
                except Exception:
                    log.exception("a message from the engine did not unpickle")
                    continue
                self._dispatch(message)
        finally:
            with self._lock:
                self._gone = True
                pending = list(self._pending)
            for rid in pending:
                self._resolve(rid, False, EngineGone("the engine process has ended"))
            if not self._ready.is_set():
                self._error = EngineGone("the engine process ended before the campaign opened")
                self._ready.set()
            self._closed.set()

    def _dispatch(self, message: tuple) -> None:
        kind = message[0]
        if kind == "event":
            with self._lock:
                if self.campaign is not None:
                    self.campaign.events.history.append(message[1])
                listeners = list(self._listeners)
            for callback, loop, context in listeners:
                with contextlib.suppress(RuntimeError):  # that loop has closed
                    loop.call_soon_threadsafe(callback, message[1], context=context)
        elif kind == "reply":
            _, rid, ok, value = message
            if ok and isinstance(value, tuple) and value and isinstance(value[0], CampaignState):
                self.campaign.state = value[0]
            self._resolve(rid, ok, value if ok else unpack_error(value))
        elif kind == "log":
            record = message[1]
            logging.getLogger(record.name).handle(record)
        elif kind == "cfg":
            self.campaign.cfg = message[1]
        elif kind == "ready":
            self.campaign = EngineProxy(message[1])
            self._ready.set()
        elif kind == "error":
            self._error = unpack_error(message[1])
            self._ready.set()
        elif kind == "closed":
            _, error, state = message
            if error is not None:
                self.shutdown_error = unpack_error(error)
            if state is not None and self.campaign is not None:
                self.campaign.state = state
            self._closed.set()

    def _resolve(self, rid: int, ok: bool, value: Any) -> None:
        with self._lock:
            entry = self._pending.pop(rid, None)
        if entry is None:
            return
        future, loop = entry

        def settle() -> None:
            if future.done():
                return
            if ok:
                future.set_result(value)
            else:
                future.set_exception(value)

        with contextlib.suppress(RuntimeError):  # that loop has closed
            loop.call_soon_threadsafe(settle)

    # ------------------------------------------------------------------ calls
    async def _request(self, kind: str, *payload: Any) -> Any:
        loop = asyncio.get_running_loop()
        future = loop.create_future()
        with self._lock:
            if self._gone or self.process is None:
                raise EngineGone("the engine process has ended")
            rid = next(self._ids)
            self._pending[rid] = (future, loop)
        self._out.put((kind, rid, *payload))
        return await future

    async def call(self, command: RemoteCommand, *args: Any) -> Any:
        """Run campaign command `command(*args)` (an `EngineProxy` attribute) on the engine
        loop, awaiting it there; returns its result here; its exception propagates."""
        if not isinstance(command, RemoteCommand):
            raise TypeError(f"command: an EngineProxy command, got {command!r}")
        return await self._request("call", command.name, args)

    def call_soon(self, command: RemoteCommand, *args: Any) -> None:
        """Fire and forget `command(*args)` on the engine loop (from any thread, also from a
        signal handler)."""
        if not isinstance(command, RemoteCommand):
            raise TypeError(f"command: an EngineProxy command, got {command!r}")
        if self.process is not None and not self._gone:
            self._out.put(("call", None, command.name, args))

    async def get(self, name: str) -> Any:
        """The value of the campaign's public attribute `name` now (e.g. "pump_late_ticks")."""
        return await self._request("get", name)

    async def snapshot(self, plot: bool) -> tuple[CampaignState, dict | None]:
        """The engine's state now and, when `plot`, its N-E plot arrays (built on the engine
        loop, so they are consistent with the engine's own view)."""
        return await self._request("snapshot", bool(plot))

    async def listen(self, callback: Callable[[Event], None]) -> list[Event]:
        """Have `callback(event)` called on the calling loop for every later event; returns
        the history so far (no event is missed or repeated between the two)."""
        loop = asyncio.get_running_loop()
        context = contextvars.copy_context()  # e.g. Textual's active app
        with self._lock:
            self._listeners.append((callback, loop, context))
            return list(self.campaign.events.history)

    async def unlisten(self) -> None:
        """Stop calling the callbacks registered from the calling loop."""
        loop = asyncio.get_running_loop()
        with self._lock:
            self._listeners = [x for x in self._listeners if x[1] is not loop]


def lower_console_priority(increment: int = CONSOLE_NICE) -> None:
    """Let the engine have the CPU first: raise the nice value of every thread of this process
    by `increment` (on Linux nice is per thread; threads started later inherit it).

    Two CPUs shared with other work leave the engine waiting for a CPU whenever the console
    draws; at a lower priority the console yields to the engine's 50 Hz wake-ups instead (the
    console still gets whatever the engine does not use). An unprivileged process cannot undo
    this: call it only in a process that exists for the console, after `EngineLink.start()`
    (the engine process, and the simulator it starts, keep their priority)."""
    if increment <= 0:
        return
    tasks = "/proc/self/task"
    if not os.path.isdir(tasks):
        with contextlib.suppress(OSError):
            os.nice(increment)
        return
    for tid in os.listdir(tasks):
        with contextlib.suppress(OSError, ValueError):
            tid_i = int(tid)
            os.setpriority(
                os.PRIO_PROCESS, tid_i, os.getpriority(os.PRIO_PROCESS, tid_i) + increment
            )
