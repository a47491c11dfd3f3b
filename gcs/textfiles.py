"""Reading the user's text files (configuration, trajectory CSV, model, Zenoh configuration):
bounded in size, regular files only, UTF-8 only, and every error names the flag or key and the
file, never its content (a wrong path such as a system file must not be echoed to the screen
or a log)."""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

__all__ = ["MAX_TEXT_BYTES", "read_text"]

MAX_TEXT_BYTES = 16 << 20
"""Largest text file read [bytes]: far above any configuration, model or waypoint file."""
NAME_CHARS = 200
"""A path longer than this is named cut to it in messages [characters]."""


def _name(path: str | Path) -> str:
    text = repr(str(path))
    return text if len(text) <= NAME_CHARS else f"{text[:NAME_CHARS]}... ({len(text)} characters)"


def read_text(
    path: str | Path,
    what: str,
    max_bytes: int = MAX_TEXT_BYTES,
    parse: Callable[[str], object] | None = None,
) -> str:
    """The UTF-8 text of the file ``path`` (at most ``max_bytes``), for ``what`` (the flag or
    key naming it, e.g. ``"--config"``, ``"model.file"``). ValueError naming both otherwise:
    empty path, unreadable, not a regular file (``/dev/zero``, a FIFO or a folder is refused
    without opening it, and checked again on the open descriptor), too large,
    binary or not UTF-8, or (with ``parse``) refused by ``parse(text)`` (its ValueError
    prefixed with ``what`` and the file: the parsers name positions, not content)."""
    name = _name(path)
    if not str(path).strip():
        raise ValueError(f"{what}: an empty path: name a file")
    if "\0" in str(path):
        raise ValueError(f"{what}: cannot read {name}: not a valid path (NUL character)")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # a device is never opened
            raise ValueError(f"{what}: cannot read {name}: not a regular file")
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise ValueError(f"{what}: cannot read {name}: no such file") from None
    except OSError as exc:
        raise ValueError(f"{what}: cannot read {name}: {exc.strerror}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ValueError(f"{what}: cannot read {name}: not a regular file")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise ValueError(f"{what}: cannot read {name}: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise ValueError(f"{what}: {name} is larger than {max_bytes} bytes")
    if b"\0" in data:
        raise ValueError(f"{what}: {name} is not a text file (binary content)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what}: {name} is not UTF-8 text (byte {exc.start})") from None
    if parse is not None:
        try:
            parse(text)
        except ValueError as exc:
            raise ValueError(f"{what}: {name}: {exc}") from None
    return text
