"""Reading the user's text files (configuration, trajectory CSV, model): bounded in size, UTF-8
only, and every error names the flag or key and the file, never its content (a wrong path such
as a system file must not be echoed to the screen or a log)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

__all__ = ["MAX_TEXT_BYTES", "read_text"]

MAX_TEXT_BYTES = 16 << 20
"""Largest text file read [bytes]: far above any configuration, model or waypoint file."""


def read_text(
    path: str | Path,
    what: str,
    max_bytes: int = MAX_TEXT_BYTES,
    parse: Callable[[str], object] | None = None,
) -> str:
    """The UTF-8 text of the file ``path`` (at most ``max_bytes``), for ``what`` (the flag or
    key naming it, e.g. ``"--config"``, ``"model.file"``). ValueError naming both otherwise:
    unreadable, not a regular file (``/dev/zero`` is refused without reading), too large,
    binary or not UTF-8, or (with ``parse``) refused by ``parse(text)`` (its ValueError
    prefixed with ``what`` and the file: the parsers name positions, not content)."""
    p = Path(path)
    name = repr(str(path))
    try:
        if not p.is_file():
            why = "no such file" if not p.exists() else "not a regular file"
            raise ValueError(f"{what}: cannot read {name}: {why}")
        with open(p, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise ValueError(f"{what}: cannot read {name}: {exc.strerror}") from None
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
