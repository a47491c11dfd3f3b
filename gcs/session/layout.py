"""The session folder: everything a campaign leaves on disk, written so a crash never loses a
completed trial, and read back for ``--resume`` and ``gcs report``.

Layout (format version 1; every file readable with numpy / pandas / any TOML or JSON reader)::

    <session>/
      session.json        {"kind": "kilc-gcs-session", "format_version": 1, "created": ISO-8601}
      config.toml         effective configuration
      model.toml          model used by the learner (absent when none was given)
      events.jsonl        session events, one JSON object a line (appended, fsynced)
      summary.json        {"format_version": 1, "trials": [{"j", "e_pos", "ratio", "change",
                           "update_ms", "status"}, ...], "final": {...} (optional)}
      summary.csv         the same table: j,e_pos,ratio,change,update_ms,status
      trial_000/
        trial.json        the summary row plus metadata, axes and the list of files
        ilc.npz           t_u (N,), t_y (N,), U (N, nu), and where known Y, E, y_desired,
                          D_hat (N, ny), window_mask (N,), P (as the learner exposes it),
                          U_next (N, nu)
        ilc.csv           t_u, t_y and the (N, .) signals of ilc.npz as columns (U_n, Y_n, ...)
        learner_state.npz the learner's state_dict() after this trial (when given)
        mocap.npz/.csv    t [s, GCS monotonic], n, e, d [m], qw, qx, qy, qz, t_source [s]
        setpoints.npz/.csv t [s], n, e, d [m], vn, ve, vd [m/s] (NaN when not sent)
        gate.csv          the gate log (columns as given, e.g. t, state, distance, speed, ...)
        start.npz         the start from the gate's dwell (when known): t (M,) [s], pos (M, 3)
                          [m] its mocap samples, setpoint (3,) [m] commanded, t_start [s] of
                          u(0), x0 (nx,) the model state there, used: passed to the learner
        events.jsonl      the trial's events
      interrupted_003/    what an interrupted trial recorded (same files; not a trial)

Atomicity: a trial is written into a hidden temporary folder, every file fsynced, then the
folder is renamed to ``trial_NNN`` (and the parent fsynced); ``summary.json``/``summary.csv``
are then replaced atomically (temp file, fsync, ``os.replace``). The trial folders are the
truth: :meth:`Session.open` ignores leftover temporary folders and rebuilds the summary from
``trial_*/trial.json`` if a crash hit between the rename and the summary update. Opening and
reading never change the folder (a report may read a session while a campaign writes it); the
first write after :meth:`Session.open` removes the leftovers and rewrites a stale summary.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path
from typing import Any

from gcs.session.errors import SessionError, SessionFormatError
from gcs.session.records import SUMMARY_KEYS

FORMAT_VERSION = 1
KIND = "kilc-gcs-session"
_TRIAL_RE = re.compile(r"^trial_(\d{3,})$")


def check_toml(arg: str, text: Any) -> None:
    """SessionError naming ``arg`` unless ``text`` is valid TOML text."""
    if not isinstance(text, str):
        raise SessionError(f"{arg}: expected TOML text, got {type(text).__name__}")
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SessionError(f"{arg}: not valid TOML: {exc}") from None


def new_folder(root: Path, name: str | None, stamp: str) -> Path:
    """Make the folder of a new session under ``root`` (created if missing): ``name``, or
    ``stamp`` with a suffix ``-1``, ``-2``, ... if taken. SessionError naming what is wrong."""
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SessionError(f"session root {root}: cannot create it: {exc.strerror}") from None
    base = name or stamp
    if "/" in base or base in ("", ".", ".."):
        raise SessionError(f"name: not a folder name: {base!r}")
    path = root / base
    for i in range(1, 1000):
        try:
            path.mkdir()
            break
        except FileExistsError:
            if name is not None:
                raise SessionError(f"name: session folder {path} already exists") from None
            path = root / f"{base}-{i}"
        except OSError as exc:
            raise SessionError(f"session root {root}: not writable: {exc.strerror}") from None
    return path


def read_meta(path: Path) -> dict[str, Any]:
    """The content of ``path/session.json``: SessionError when ``path`` is not a session
    folder or the file is damaged, SessionFormatError when it names a newer format."""
    if not path.is_dir():
        raise SessionError(f"path: {path} is not a folder")
    meta_file = path / "session.json"
    if not meta_file.is_file():
        raise SessionError(f"path: {path} is not a session folder (no session.json)")
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SessionError(f"path: {meta_file} is unreadable: {exc}") from None
    if not isinstance(meta, dict) or meta.get("kind") != KIND:
        raise SessionError(f"path: {meta_file} does not describe a {KIND}")
    version = meta.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise SessionError(f"path: {meta_file} has no valid format_version ({version!r})")
    if version > FORMAT_VERSION:
        raise SessionFormatError(
            f"path: {path} uses session format {version}; this version reads formats up to"
            f" {FORMAT_VERSION}: upgrade kilc-gcs to read it"
        )
    return meta


def trial_dirs(path: Path) -> list[Path]:
    """The ``trial_NNN`` folders of the session folder ``path``, by trial number."""
    dirs = [p for p in path.iterdir() if p.is_dir() and _TRIAL_RE.match(p.name)]
    return sorted(dirs, key=lambda p: int(p.name[6:]))


def read_trial_rows(path: Path) -> list[dict[str, Any]]:
    """The summary rows of the trial folders of ``path`` (``j`` = 0, 1, ...), read from their
    ``trial.json``: SessionError when the folders are not contiguous or one is unreadable."""
    rows = []
    for j, tdir in enumerate(trial_dirs(path)):
        if _TRIAL_RE.match(tdir.name) is None or int(tdir.name[6:]) != j:
            raise SessionError(f"path: trial folders are not contiguous at {tdir.name}")
        try:
            info = json.loads((tdir / "trial.json").read_text())
            rows.append({k: info[k] for k in SUMMARY_KEYS})
        except (OSError, json.JSONDecodeError, KeyError) as exc:
            raise SessionError(f"path: {tdir / 'trial.json'} is unreadable: {exc}") from None
    return rows
