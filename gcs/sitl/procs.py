"""Child-process chores of `gcs.sitl.process`: end one, read its lines, tail its log."""

from __future__ import annotations

import asyncio
import contextlib
import signal
from pathlib import Path

__all__ = ["end_process", "log_tail", "read_lines"]


async def end_process(
    proc: asyncio.subprocess.Process, grace_s: float, *, asked: bool = False
) -> int:
    """SIGINT ``proc`` and wait up to ``grace_s`` [s], then SIGKILL it; returns its exit code.
    ``asked``: it was already asked to end (wait ``grace_s`` first, then go on as above)."""
    for sig in ((None,) if asked else ()) + (signal.SIGINT, signal.SIGKILL):
        if proc.returncode is not None:
            break
        if sig is signal.SIGKILL:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                proc.kill()
        elif sig is not None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(sig)
        try:
            await asyncio.wait_for(proc.wait(), grace_s if sig is not signal.SIGKILL else None)
        except TimeoutError:
            continue
    return await proc.wait()


async def read_lines(proc: asyncio.subprocess.Process, out: asyncio.Queue[str]) -> None:
    """Put every stdout line of ``proc`` (stripped) into ``out`` until it closes."""
    assert proc.stdout is not None
    with contextlib.suppress(Exception):
        while raw := await proc.stdout.readline():
            out.put_nowait(raw.decode(errors="replace").strip())


def log_tail(path: Path, n: int = 20) -> str:
    """The last ``n`` lines of a log file ("" when unreadable)."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""
