"""The session folder: everything a campaign leaves on disk (layout: `gcs.session.layout`)."""

from gcs.session.errors import NoRoomError, SessionError, SessionFormatError, StorageError
from gcs.session.hashes import text_hash, trajectory_hash
from gcs.session.layout import FORMAT_VERSION, KIND
from gcs.session.records import SUMMARY_KEYS, TrialRecord
from gcs.session.storage import TRIAL_BYTES_BASE, check_storage, trial_bytes
from gcs.session.store import Session

__all__ = [
    "FORMAT_VERSION",
    "KIND",
    "SUMMARY_KEYS",
    "TRIAL_BYTES_BASE",
    "NoRoomError",
    "Session",
    "SessionError",
    "SessionFormatError",
    "StorageError",
    "TrialRecord",
    "check_storage",
    "text_hash",
    "trajectory_hash",
    "trial_bytes",
]
