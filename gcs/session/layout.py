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

Reading back trusts nothing: the trial folders are exactly ``trial_000`` .. ``trial_<n-1>``
(:func:`trial_dirs`), the JSON is read bounded and type-checked (`gcs.session.schema`), every
array bounded by its header before allocation and checked against this layout
(`gcs.session.arrays`); ``--resume`` checks every trial (`gcs.session.resume`).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from gcs.session.errors import SessionError, SessionFormatError
from gcs.session.records import SUMMARY_KEYS
from gcs.session.schema import check_session_meta, check_trial_info, read_json

FORMAT_VERSION = 1
KIND = "kilc-gcs-session"
_TRIAL_RE = re.compile(r"^trial_(\d{3,})$")
_LOOKS_LIKE_TRIAL = re.compile(r"^trial[\W_]*\d", re.I)  # trial_1, Trial-001, trial 2, ...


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
    """The content of ``path/session.json``, type-checked (`gcs.session.schema`): SessionError
    when ``path`` is not a session folder or the file is damaged, SessionFormatError when it
    names a newer format or a field has the wrong type."""
    if not path.is_dir():
        raise SessionError(f"path: {path} is not a folder")
    meta_file = path / "session.json"
    if not meta_file.is_file():
        raise SessionError(f"path: {path} is not a session folder (no session.json)")
    meta = check_session_meta(meta_file, read_json(meta_file), KIND)
    version = meta["format_version"]
    if version > FORMAT_VERSION:
        raise SessionFormatError(
            f"path: {path} uses session format {version}; this version reads formats up to"
            f" {FORMAT_VERSION}: upgrade kilc-gcs to read it", path=meta_file,
            field="format_version",
        )  # fmt: skip
    return meta


def trial_dirs(path: Path) -> list[Path]:
    """The trial folders of the session folder ``path``, in order: exactly ``trial_000`` ..
    ``trial_<n-1>``. SessionError naming the entry that looks like a trial folder but is not
    one (``trial_1``, ``trial_0001``, ``trial_001.bak``, a file or a link) and the first
    trial missing from the sequence."""
    found: dict[int, Path] = {}
    for p in path.iterdir():
        if not _LOOKS_LIKE_TRIAL.match(p.name):
            continue
        m = _TRIAL_RE.match(p.name)
        if m is None or p.name != trial_name(int(m[1])):
            raise SessionError(
                f"{p}: an unexpected trial folder (trial folders are named trial_000, "
                "trial_001, ...: renamed or copied?)"
            )
        if p.is_symlink() or not p.is_dir():
            raise SessionError(f"{p}: not a folder (a trial is a folder, never a link)")
        found[int(m[1])] = p
    for j in range(len(found)):
        if j not in found:
            last = trial_name(max(found))
            raise SessionError(
                f"{path / trial_name(j)}: missing, but the trials go on to {last} "
                "(trial folders must be numbered without gaps)"
            )
    return [found[j] for j in range(len(found))]


def trial_name(j: int) -> str:
    """The name of trial ``j``'s folder."""
    return f"trial_{j:03d}"


def read_trial_info(tdir: Path, j: int) -> dict[str, Any]:
    """The type-checked ``trial.json`` of trial ``j`` in ``tdir`` (`gcs.session.schema`)."""
    info_file = tdir / "trial.json"
    if not info_file.is_file():
        raise SessionError(f"{info_file}: missing")
    return check_trial_info(info_file, read_json(info_file), j)


def read_trial_rows(path: Path) -> list[dict[str, Any]]:
    """The summary rows of the trial folders of ``path`` (``j`` = 0, 1, ...), read from their
    ``trial.json``: SessionError when the folders are not named and numbered 0 .. n-1 or a
    ``trial.json`` is unreadable, not of its folder or of the wrong types."""
    return [
        {k: info[k] for k in SUMMARY_KEYS}
        for info in (read_trial_info(tdir, j) for j, tdir in enumerate(trial_dirs(path)))
    ]
