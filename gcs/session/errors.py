"""The errors of the session folder."""

from __future__ import annotations

from pathlib import Path


class SessionError(ValueError):
    """A folder that is not a (readable) session, or a write that would break one."""


class NoRoomError(SessionError):
    """The session root cannot take a trial (not creatable, not writable, too little free
    space), found before anything starts (`gcs.exits.Exit.BAD_INPUT`: choose another root)."""


class StorageError(SessionError):
    """Writing trial ``j`` failed (disk full, read-only, removed): ``saved`` tells whether its
    folder reached the disk all the same (only the summary could not be updated)."""

    def __init__(self, message: str, j: int, saved: bool) -> None:
        super().__init__(message)
        self.j = j
        self.saved = saved


class SessionFormatError(SessionError):
    """A session file this version does not read: a newer format version, or a field (or an
    array) of the wrong type, shape or size. ``path`` is the file and ``field`` the field,
    where known."""

    def __init__(self, message: str, path: Path | None = None, field: str | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.field = field
