"""Content hashes recorded as a trial's provenance and compared on ``--resume``."""

from __future__ import annotations

import hashlib

import numpy as np


def text_hash(text: str | None) -> str | None:
    """SHA-256 (hex) of a text file's content as UTF-8; None for an absent file."""
    return None if text is None else hashlib.sha256(text.encode("utf-8")).hexdigest()


def trajectory_hash(t_u: np.ndarray, y_desired: np.ndarray) -> str:
    """SHA-256 (hex) of the trajectory on the ILC grid: ``t_u`` (N,) [s] and ``y_desired``
    (N, ny) [m], as float64."""
    h = hashlib.sha256()
    for a in (t_u, y_desired):
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()
