"""The engine process of the console: the campaign engine in a Python process of its own.

Drawing a terminal screen costs tens of milliseconds of Python; sharing an interpreter with the
engine (its GIL, its garbage collector, its two CPUs) would delay the offboard setpoint stream
by as much. So `gcs tui` runs `gcs.runner.open_campaign` (exactly what `gcs fly` runs) in a
child process started by `gcs.tui.link.EngineLink` and talks to it over two one-way pipes:

- commands (console -> engine), read by a reader thread and handed to the engine loop:
  ``("call", id | None, name, args)`` runs the campaign command `name` (`COMMANDS`),
  ``("get", id, name)`` reads a public attribute, ``("snapshot", id, plot)`` answers
  `(Campaign.state, Campaign.plot_data() or None)`, ``("stop",)`` ends the campaign;
- replies (engine -> console), written by a sender thread from a queue, so the engine never
  waits for the pipe: ``("ready", info)``, ``("error", packed)``, ``("event", Event)``,
  ``("log", LogRecord)``, ``("cfg", Config)`` (after a command changed it), ``("reply", id,
  ok, value | packed)``, ``("closed", packed | None, CampaignState | None)``.

Leaving, for whatever reason, goes through the campaign's own shutdown (stop the trial, land,
disarm, write the summary): on ``("stop",)``, on SIGINT / SIGTERM, and on end-of-file of the
command pipe, which is what the engine sees when the console process dies. Exceptions travel as
`pack_error` tuples and come back as instances of their own class (`unpack_error`), so the
console catches `CampaignError`, `ConfigError`, ... as it would in-process.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import importlib
import inspect
import logging
import pickle
import queue
import signal
import threading
from typing import Any

__all__ = ["COMMANDS", "EngineGone", "engine_main", "pack_error", "unpack_error"]

COMMANDS = frozenset(
    {
        "connect",
        "takeoff",
        "run_trial",
        "run",
        "hold",
        "land",
        "kill",
        "pause",
        "set_learner_params",
        "request_stop",
        "abort_trial",
    }
)
"""The `Campaign` methods the console may call by name."""


class EngineGone(RuntimeError):
    """The engine process has ended (or never answered): no command can reach it."""


# ----------------------------------------------------------------------------- errors
def pack_error(exc: BaseException) -> tuple:
    """`exc` as plain data: (module, qualified class name, message, picklable attributes)."""
    attrs = {}
    for k, v in vars(exc).items():
        with contextlib.suppress(Exception):
            pickle.dumps(v)
            attrs[k] = v
    cls = type(exc)
    return ("error", cls.__module__, cls.__qualname__, str(exc), attrs)


def unpack_error(packed: tuple) -> BaseException:
    """The exception `pack_error` described: an instance of its own class when that class
    can be imported here (its constructor is not called, its attributes are restored), else a
    RuntimeError naming the class."""
    _, module, qualname, message, attrs = packed
    cls: Any = None
    with contextlib.suppress(Exception):
        cls = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    if not (isinstance(cls, type) and issubclass(cls, BaseException)):
        return RuntimeError(f"{qualname}: {message}")
    try:
        exc = cls.__new__(cls)
        BaseException.__init__(exc, message)
        exc.__dict__.update(attrs)
    except Exception:
        return RuntimeError(f"{qualname}: {message}")
    return exc


# ----------------------------------------------------------------------------- the process
class _QueueLogHandler(logging.Handler):
    """Log records of the engine process go to the console process (which decides where they
    are shown: never on the terminal while the console owns it)."""

    def __init__(self, put):
        super().__init__()
        self._put = put

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = self.format(record)
            record = logging.makeLogRecord(
                {**record.__dict__, "msg": msg, "args": None, "exc_info": None,
                 "exc_text": None, "stack_info": None}
            )  # fmt: skip
            self._put(("log", record))
        except Exception:
            self.handleError(record)


def engine_main(commands, replies, options, opener, log_levels: dict[str, int]) -> None:
    """Entry point of the engine process: `commands` / `replies` are the two pipe ends,
    `options` a `gcs.runner.FlyOptions` (or None with `opener`, a picklable callable returning
    an async context manager that yields a Campaign), `log_levels` logger name -> level as
    the console process had them."""
    engine = _Engine(commands, replies)
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(_QueueLogHandler(engine.put))
    for name, level in log_levels.items():
        logging.getLogger(name or None).setLevel(level)
    try:
        asyncio.run(engine.serve(options, opener))
    finally:
        engine.close()


class _Engine:
    def __init__(self, commands, replies):
        self._commands = commands
        self._replies = replies
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self._sender = threading.Thread(target=self._send_all, name="engine-sender", daemon=True)
        self._reader = threading.Thread(target=self._read_all, name="engine-reader", daemon=True)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self.campaign = None
        self._cfg_sent = None
        self._stopping = False
        self._tasks: set[asyncio.Task] = set()

    # -------------------------------------------------------------- pipe threads
    def put(self, message: tuple) -> None:
        """Queue `message` for the console (never blocks; safe from any thread)."""
        self._out.put(message)

    def _send_all(self) -> None:
        while True:
            message = self._out.get()
            if message is None:
                break
            try:
                self._replies.send(message)
            except (BrokenPipeError, ConnectionError, EOFError, OSError):
                continue  # the console is gone: keep draining, the engine lands on its own
            except Exception as exc:  # unpicklable: say so instead
                fallback = _unpicklable(message, exc)
                if fallback is not None:
                    with contextlib.suppress(Exception):
                        self._replies.send(fallback)

    def _read_all(self) -> None:
        while True:
            try:
                message = self._commands.recv()
            except (EOFError, OSError):
                message = ("eof",)
            except Exception as exc:  # a message that does not unpickle: skip it
                logging.getLogger(__name__).warning("bad command message: %r", exc)
                continue
            try:
                self._loop.call_soon_threadsafe(self._on_command, message)
            except RuntimeError:  # the loop has closed
                return
            if message[0] == "eof":
                return

    def close(self) -> None:
        self._out.put(None)
        if self._sender.is_alive():
            self._sender.join(10.0)
        with contextlib.suppress(Exception):
            self._replies.close()

    # -------------------------------------------------------------- the engine loop
    async def serve(self, options, opener) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                self._loop.add_signal_handler(sig, self._end, "signal")
        self._sender.start()
        self._reader.start()
        ready = False
        final_error = None
        try:
            if opener is None:
                from gcs.runner import open_campaign

                opened = open_campaign(options)
            else:
                opened = opener()
            async with opened as c:
                self.campaign = c
                gc.collect()
                gc.freeze()  # see _run: full collections never scan the libraries' heap
                c.events.add_listener(self._forward_event)
                self._cfg_sent = c.cfg
                session = c.session.path if c.session is not None else None
                self.put(
                    (
                        "ready",
                        {
                            "cfg": c.cfg,
                            "n_trials": c.n_trials,
                            "session": str(session) if session is not None else None,
                            "history": list(c.events.history),
                            "state": c.state,
                        },
                    )
                )
                ready = True
                await self._stop.wait()
        except BaseException as exc:
            if not ready:
                self.put(("error", pack_error(exc)))
                return
            final_error = pack_error(exc)
            if not isinstance(exc, Exception):
                raise
        finally:
            if ready:
                state = None
                with contextlib.suppress(Exception):
                    state = self.campaign.state
                self.put(("closed", final_error, state))
            for task in list(self._tasks):
                task.cancel()

    def _forward_event(self, event) -> None:
        self.put(("event", event))

    def _end(self, why: str) -> None:
        """Leave the campaign (its shutdown lands and disarms); `why`: stop | eof | signal."""
        if self._stopping:
            return
        self._stopping = True
        c = self.campaign
        if c is not None:
            if why == "eof":
                c.events.emit(
                    "campaign", "the console has gone: ending the campaign", level="warning"
                )
            if why != "stop" or c.busy:
                c.request_stop()
        self._stop.set()

    def _on_command(self, message: tuple) -> None:
        kind = message[0]
        if kind in ("stop", "eof"):
            self._end(kind)
            return
        rid = message[1]
        c = self.campaign
        try:
            if c is None:
                raise EngineGone("the campaign is not open")
            if kind == "snapshot":
                self.put(("reply", rid, True, (c.state, c.plot_data() if message[2] else None)))
            elif kind == "get":
                name = message[2]
                if name.startswith("_"):
                    raise ValueError(f"name: not a public attribute: {name!r}")
                self.put(("reply", rid, True, getattr(c, name)))
            elif kind == "call":
                name, args = message[2], message[3]
                if name not in COMMANDS:
                    raise ValueError(f"name: not a campaign command: {name!r}")
                task = asyncio.ensure_future(self._run(rid, getattr(c, name), args))
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
            else:
                raise ValueError(f"message: unknown kind {kind!r}")
        except Exception as exc:
            if rid is not None:
                self.put(("reply", rid, False, pack_error(exc)))

    async def _run(self, rid: int | None, fn, args) -> None:
        """Run command `fn(*args)` and reply. The heap alive once the campaign is open and
        once it has connected (libraries, MAVSDK, Zenoh) is frozen (`gc.freeze`): the
        snapshots this process answers make garbage, and a full collection that scanned that
        heap would hold the interpreter for tens of milliseconds while the setpoints stream."""
        try:
            out = fn(*args)
            if inspect.isawaitable(out):
                out = await out
        except Exception as exc:
            self._send_cfg()
            if rid is not None:
                self.put(("reply", rid, False, pack_error(exc)))
            else:
                logging.getLogger(__name__).warning("%s failed: %s", fn.__name__, exc)
            return
        self._send_cfg()
        if fn.__name__ == "connect":
            gc.freeze()
        if rid is not None:
            self.put(("reply", rid, True, out))

    def _send_cfg(self) -> None:
        c = self.campaign
        if c is not None and c.cfg is not self._cfg_sent:
            self._cfg_sent = c.cfg
            self.put(("cfg", c.cfg))


def _unpicklable(message: tuple, exc: Exception) -> tuple | None:
    """A stand-in for a message whose payload does not pickle (a reply becomes an error)."""
    kind = message[0]
    if kind == "reply":
        return ("reply", message[1], False, pack_error(TypeError(f"reply: {exc}")))
    if kind == "event":
        ev = message[1]
        with contextlib.suppress(Exception):
            from dataclasses import replace

            return ("event", replace(ev, data={}))
    return None
