"""Room for a session on the disk: a trial folder's expected size and the check, before a
campaign starts, that its session root can take it."""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from pathlib import Path

from gcs.session.errors import NoRoomError
from gcs.session.files import write_file

TRIAL_BYTES_BASE = 1 << 20
"""Room a trial needs beyond its sampled data [bytes] (JSON, CSV headers, the summary)."""


def trial_bytes(duration_s: float, stream_rate: float, mocap_rate: float = 500.0) -> int:
    """A generous estimate of one trial folder's size [bytes]: ``duration_s`` [s] of setpoints
    at ``stream_rate`` [Hz] and of mocap at ``mocap_rate`` [Hz], each sample stored as .npz
    and .csv (about 200 and 250 bytes)."""
    return int(TRIAL_BYTES_BASE + duration_s * (stream_rate * 200 + mocap_rate * 250))


def check_storage(root: str | os.PathLike, need_bytes: int) -> Path:
    """Check, before anything starts, that the session root ``root`` exists or can be made,
    is writable (a probe file is written, fsynced and removed) and has ``need_bytes`` free.
    Returns the root; raises NoRoomError naming it and what is wrong."""
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NoRoomError(f"session root {root}: cannot create it: {exc.strerror}") from None
    probe = root / f".probe_{secrets.token_hex(4)}"
    try:
        write_file(probe, b"kilc-gcs storage probe\n")
    except OSError as exc:
        raise NoRoomError(f"session root {root}: not writable: {exc.strerror}") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()
    free = shutil.disk_usage(root).free
    if free < need_bytes:
        raise NoRoomError(
            f"session root {root}: {free / 1e6:.1f} MB free, a trial needs about "
            f"{need_bytes / 1e6:.1f} MB"
        )
    return root
