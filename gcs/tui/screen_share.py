"""One console on screen for many browsers: one operator, everyone else watching.

There is one vehicle, so there is one engine and one console: `SharedConsole` starts a single
console process (`gcs.tui.web_child`: `gcs tui` with Textual's web driver, its engine in a
process of its own as always) when `gcs tui --serve` starts, and every browser that connects
is a `Viewer` of that console's screen. Why one console rather than textual-serve's one app
per browser attached to a shared engine: the engine stays exactly the engine of `gcs tui`
(one command pipe, no control lock to get right in it), the second browser costs no extra
console process polling the engine on a two-CPU computer that streams setpoints, and a
watcher sees precisely what the operator sees (a kill dialog included).

- The first viewer is the operator: its keys, clicks and window size go to the console. The
  others watch: their input is dropped here, it never reaches the console nor the engine.
  When the operator leaves, the longest-watching viewer becomes the operator (its window size
  is applied); with no viewer left the console keeps running (the campaign goes on; the
  next browser to connect gets control). Ending the console (`q`, or `quit()`) ends the
  campaign through `run_console`'s own shutdown: land, disarm, summary.
- A viewer joining late gets the terminal modes (`PRELUDE`) and a full repaint: Ctrl+L typed
  into the console (`ConsoleApp.action_redraw`), seen by every viewer as an unchanged screen.
- Each viewer has its own bounded queue and sender task: a viewer on a slow network is
  dropped, it never holds the console (whose writes would block) nor the other viewers.

Packets on the console's pipes follow textual-serve's `app_service.py`: ``D`` data / ``M``
meta JSON, a 4-byte big-endian length, the payload; the console announces itself with the line
``__GANGLION__``.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import pickle
import sys
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

__all__ = ["PRELUDE", "ConsoleFailed", "SharedConsole", "Viewer"]

PRELUDE = (
    b"\x1b[?1049h"  # alternate screen
    b"\x1b[?1000h\x1b[?1003h\x1b[?1015h\x1b[?1006h"  # mouse reports (SGR)
    b"\x1b[?25l"  # hide the cursor
    b"\x1b[?2004h"  # bracketed paste
)
"""The terminal modes Textual's web driver sets when it starts (`start_application_mode` of
`textual/drivers/web_driver.py`), sent to every viewer that joins later."""

REDRAW = b"\x0c"
"""Ctrl+L: the console repaints its whole screen."""

QUEUE_PACKETS = 512
"""Screen packets a viewer may fall behind by before it is dropped."""


class ConsoleFailed(RuntimeError):
    """The console process ended before it showed its screen; `code` is its exit code."""

    def __init__(self, code: int):
        super().__init__(f"the console ended before it started (exit code {code})")
        self.code = code


@dataclass(eq=False)
class Viewer:
    """One browser: `send` writes a screen packet (bytes) to it, `close` ends its connection;
    `size` is its terminal (columns, rows)."""

    send: Callable[[bytes], Awaitable[None]]
    close: Callable[[], Awaitable[object]]
    size: tuple[int, int] = (80, 24)
    queue: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(QUEUE_PACKETS))
    task: asyncio.Task | None = None
    id: int = field(default_factory=itertools.count(1).__next__)


def packet(kind: bytes, payload: bytes) -> bytes:
    """One packet of the console's pipes: `kind` (b"D" or b"M"), length, `payload`."""
    return kind + len(payload).to_bytes(4, "big") + payload


class SharedConsole:
    """The console process for `options` (a `gcs.runner.FlyOptions`); `log_levels`: logger
    name -> level for it; `size`: its screen (columns, rows) until an operator connects.

    `start()` returns once the campaign is open and the console draws (ConsoleFailed when it
    ends first); `attach` / `detach` / `keys` / `resize` serve the viewers; `quit()` ends the
    console; `wait()` returns its exit code."""

    def __init__(self, options, log_levels: dict[str, int], size: tuple[int, int] = (120, 40)):
        self._options = options
        self._levels = dict(log_levels)
        self._size = size
        self._viewers: list[Viewer] = []
        self._process: asyncio.subprocess.Process | None = None
        self._pump: asyncio.Task | None = None
        self._errors: asyncio.Task | None = None
        self.ended = asyncio.Event()

    @property
    def operator(self) -> Viewer | None:
        """The viewer in control (None: nobody)."""
        return self._viewers[0] if self._viewers else None

    @property
    def viewers(self) -> int:
        return len(self._viewers)

    # ------------------------------------------------------------------ the process
    async def start(self) -> None:
        read_fd, write_fd = os.pipe()
        env = dict(os.environ)
        env.update(
            TEXTUAL_DRIVER="gcs.tui.web_child:SharedWebDriver",
            TEXTUAL_COLOR_SYSTEM="truecolor",
            COLUMNS=str(self._size[0]),
            ROWS=str(self._size[1]),
        )
        try:
            self._process = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "gcs.tui.web_child", str(read_fd),
                stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE, env=env, pass_fds=(read_fd,),
            )  # fmt: skip
        finally:
            os.close(read_fd)
        payload = pickle.dumps((self._options, self._levels))
        await asyncio.to_thread(_write_all, write_fd, payload)
        self._errors = asyncio.create_task(_copy(self._process.stderr, sys.stderr.buffer))
        stdout = self._process.stdout
        while True:  # plain lines until the console draws (warnings, a failure)
            line = await stdout.readline()
            if not line:
                code = await self._process.wait()
                await self._errors
                raise ConsoleFailed(code)
            if line == b"__GANGLION__\n":
                break
            sys.stdout.buffer.write(line)
            sys.stdout.flush()
        self._pump = asyncio.create_task(self._read_screen())

    async def _read_screen(self) -> None:
        """Screen packets to every viewer until the console ends; then its plain output (the
        final table) to this process's standard output."""
        stdout = self._process.stdout
        try:
            while True:
                head = await stdout.readexactly(5)
                payload = await stdout.readexactly(int.from_bytes(head[1:], "big"))
                if head[:1] == b"D":
                    for v in list(self._viewers):
                        self._offer(v, payload)
                elif head[:1] == b"M" and json.loads(payload).get("type") == "exit":
                    break
        except (asyncio.IncompleteReadError, ConnectionError, ValueError):
            pass
        for v in list(self._viewers):
            self._offer(v, None)
        await _copy(stdout, sys.stdout.buffer)
        await self._process.wait()
        if self._errors is not None:
            await self._errors
        self.ended.set()

    async def _send(self, data: bytes) -> None:
        stdin = self._process.stdin if self._process is not None else None
        if stdin is None or stdin.is_closing() or self.ended.is_set():
            return
        with contextlib.suppress(ConnectionError, RuntimeError):
            stdin.write(data)
            await stdin.drain()

    async def quit(self) -> None:
        """Ask the console to end (its shutdown lands and disarms first)."""
        await self._send(packet(b"M", json.dumps({"type": "quit"}).encode()))

    async def wait(self) -> int:
        """The console's exit code, once it and its output have ended."""
        await self.ended.wait()
        return int(self._process.returncode or 0)

    # ------------------------------------------------------------------ the viewers
    async def attach(self, viewer: Viewer) -> bool:
        """Show the console to `viewer`; True when it is the operator."""
        viewer.task = asyncio.create_task(self._serve(viewer))
        self._viewers.append(viewer)
        viewer.queue.put_nowait(PRELUDE)
        operator = self.operator is viewer
        if operator:
            await self._resize_console(viewer.size)
        await self._send(packet(b"D", REDRAW))
        return operator

    async def detach(self, viewer: Viewer) -> Viewer | None:
        """`viewer` has gone; the next one takes control if it was the operator (returned,
        else None)."""
        was_operator = self.operator is viewer
        with contextlib.suppress(ValueError):
            self._viewers.remove(viewer)
        self._offer(viewer, None)
        if was_operator and self.operator is not None:
            await self._resize_console(self.operator.size)
            return self.operator
        return None

    async def keys(self, viewer: Viewer, data: str) -> bool:
        """Keys typed (or mouse reports) in `viewer`: to the console if it is the operator;
        True when they were passed on."""
        if self.operator is not viewer:
            return False
        await self._send(packet(b"D", data.encode()))
        return True

    async def resize(self, viewer: Viewer, columns: int, rows: int) -> None:
        """`viewer`'s window is now `columns` x `rows` cells (applied for the operator)."""
        viewer.size = (max(1, columns), max(1, rows))
        if self.operator is viewer:
            await self._resize_console(viewer.size)

    async def focus(self, viewer: Viewer, focused: bool) -> None:
        """The operator's browser tab gained or lost the focus."""
        if self.operator is viewer:
            await self._send(packet(b"M", json.dumps({"type": "focus" if focused else "blur"})
                                    .encode()))  # fmt: skip

    async def _resize_console(self, size: tuple[int, int]) -> None:
        meta = {"type": "resize", "width": size[0], "height": size[1]}
        await self._send(packet(b"M", json.dumps(meta).encode()))

    def _offer(self, viewer: Viewer, data: bytes | None) -> None:
        """Queue `data` for `viewer` (None: close it); a viewer too far behind is dropped."""
        try:
            viewer.queue.put_nowait(data)
        except asyncio.QueueFull:
            with contextlib.suppress(ValueError):
                self._viewers.remove(viewer)
            if viewer.task is not None:
                viewer.task.cancel()

    async def _serve(self, viewer: Viewer) -> None:
        try:
            while (data := await viewer.queue.get()) is not None:
                await viewer.send(data)
        except (ConnectionError, RuntimeError, asyncio.CancelledError):
            pass
        finally:
            with contextlib.suppress(Exception):
                await viewer.close()


def _write_all(fd: int, data: bytes) -> None:
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
    finally:
        os.close(fd)


async def _copy(reader: asyncio.StreamReader, out) -> None:
    """Everything `reader` gives until its end, to the binary stream `out`."""
    while chunk := await reader.read(65536):
        with contextlib.suppress(Exception):
            out.write(chunk)
            out.flush()
