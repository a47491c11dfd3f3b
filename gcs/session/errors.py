"""The errors of the session folder."""

from __future__ import annotations


class SessionError(ValueError):
    """A folder that is not a (readable) session, or a write that would break one."""


class StorageError(SessionError):
    """Writing trial ``j`` failed (disk full, read-only, removed): ``saved`` tells whether its
    folder reached the disk all the same (only the summary could not be updated)."""

    def __init__(self, message: str, j: int, saved: bool) -> None:
        super().__init__(message)
        self.j = j
        self.saved = saved


class SessionFormatError(SessionError):
    """A session written in a newer format than this version reads."""
