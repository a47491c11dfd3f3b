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

import contextlib
import csv
import datetime as _dt
import hashlib
import io
import json
import math
import os
import re
import secrets
import shutil
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_VERSION = 1
KIND = "kilc-gcs-session"
SUMMARY_KEYS = ("j", "e_pos", "ratio", "change", "update_ms", "status")
_TRIAL_RE = re.compile(r"^trial_(\d{3,})$")
_STATUS_RE = re.compile(r"^(ok|aborted: .+)$", re.S)
_ILC_ARRAYS = ("t_u", "t_y", "U", "Y", "E", "y_desired", "D_hat", "window_mask", "U_next")
_AXIS_DEFAULT = ("n", "e", "d")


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


@dataclass
class TrialRecord:
    """Everything recorded for trial ``j``.

    Summary: ``status`` ``"ok"`` or ``"aborted: <why>"``; ``e_pos`` [m] (eq. 3.2), ``ratio``
    e_pos_j / e_pos_0, ``change`` (e_pos_j - e_pos_{j-1}) / e_pos_{j-1} (None for j = 0),
    ``update_ms`` learner update time; None where unknown (e.g. an aborted trial).

    ILC grid (time-major, ``(N, n_axes)``): ``t_u`` (N,) input times u(0..N-1) [s], ``t_y``
    (N,) output times y(1..N) [s], ``U`` (N, nu) the input flown, ``Y`` (N, ny) measured path
    on the grid, ``E`` (N, ny) error, ``y_desired`` (N, ny), ``D_hat`` (N, ny) disturbance
    estimate, ``P`` covariance in whatever shape the learner exposes, ``window_mask`` (N,) bool,
    ``U_next`` (N, nu) the input computed for the next trial. ``axes`` names the columns
    (e.g. ``("n", "e")``).

    Raw data: ``mocap`` with ``t`` (M,), ``pos`` (M, 3) NED, ``q`` (M, 4) w x y z and
    ``t_source`` (M,) (a `gcs.mocap.client.MocapTrace` or a mapping); ``setpoints`` with ``t``
    (K,), ``pos`` (K, 3), ``vel`` (K, 3) or None; ``gate_log`` a list of flat dicts (one per
    gate update); ``events`` a list of JSON-able dicts; ``learner_state`` the learner's
    ``state_dict()`` after the update (arrays only); ``start`` the start estimated from the
    gate's dwell (arrays: ``t``, ``pos``, ``setpoint``, ``t_start``, ``x0``, ``used``; see the
    layout above); ``meta`` extra JSON-able metadata.
    """

    j: int
    status: str
    t_u: np.ndarray
    t_y: np.ndarray
    U: np.ndarray
    e_pos: float | None = None
    ratio: float | None = None
    change: float | None = None
    update_ms: float | None = None
    Y: np.ndarray | None = None
    E: np.ndarray | None = None
    y_desired: np.ndarray | None = None
    D_hat: np.ndarray | None = None
    P: np.ndarray | None = None
    window_mask: np.ndarray | None = None
    U_next: np.ndarray | None = None
    axes: Sequence[str] | None = None
    learner_state: Mapping[str, np.ndarray] | None = None
    mocap: Any = None
    setpoints: Any = None
    gate_log: Sequence[Mapping[str, Any]] = ()
    start: Mapping[str, np.ndarray] | None = None
    events: Sequence[Mapping[str, Any]] = ()
    meta: Mapping[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The summary row: exactly the keys of :data:`SUMMARY_KEYS`."""
        return {
            "j": int(self.j),
            "e_pos": _opt_float(self.e_pos, "e_pos"),
            "ratio": _opt_float(self.ratio, "ratio"),
            "change": _opt_float(self.change, "change"),
            "update_ms": _opt_float(self.update_ms, "update_ms"),
            "status": self.status,
        }


# -- small utilities ----------------------------------------------------------------------------
def _opt_float(v: Any, name: str) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise SessionError(f"{name}: expected a number or None, got {v!r}") from None
    return f if math.isfinite(f) else None


def _jsonable(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, bool | int | float | str):
        return v
    return str(v)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):  # not supported on every platform/filesystem
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_file(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder, fsync, os.replace."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def _csv_bytes(columns: Mapping[str, np.ndarray]) -> bytes:
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*cols, strict=True):
        w.writerow(_csv_cell(x) for x in row)
    return buf.getvalue().encode()


def _csv_cell(x: Any) -> str:
    if isinstance(x, np.generic):
        x = x.item()
    if x is None:
        return ""
    if isinstance(x, bool):
        return "1" if x else "0"
    if isinstance(x, float):
        return "" if math.isnan(x) else repr(x)
    return str(x)


def _rows_csv_bytes(rows: Sequence[Mapping[str, Any]], names: Sequence[str] | None = None) -> bytes:
    if names is None:
        names = []
        for r in rows:
            names.extend(k for k in r if k not in names)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for r in rows:
        w.writerow(_csv_cell(_jsonable(r.get(k))) for k in names)
    return buf.getvalue().encode()


def _jsonl_bytes(items: Sequence[Mapping[str, Any]]) -> bytes:
    return "".join(json.dumps(_jsonable(e)) + "\n" for e in items).encode()


def _get(obj: Any, name: str) -> Any:
    if obj is None:
        return None
    if isinstance(obj, Mapping):
        return obj.get(name)
    return getattr(obj, name, None)


def _as_2d(a: Any, name: str, n: int | None = None, width: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise SessionError(f"{name}: expected a time-major (N, n_axes) array, got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise SessionError(f"{name}: expected {n} rows, got {arr.shape[0]}")
    if width is not None and arr.shape[1] != width:
        raise SessionError(f"{name}: expected {width} columns, got {arr.shape[1]}")
    return arr


def _axis_names(axes: Sequence[str] | None, width: int) -> list[str]:
    if axes is not None and len(axes) == width:
        return [str(a) for a in axes]
    if width <= 3 and axes is None:
        return list(_AXIS_DEFAULT[:width])
    return [str(i) for i in range(width)]


def _summary_csv_bytes(rows: Sequence[Mapping[str, Any]]) -> bytes:
    return _rows_csv_bytes(rows, SUMMARY_KEYS)


# -- the session --------------------------------------------------------------------------------
class Session:
    """A session folder. Create with :meth:`create`, reopen with :meth:`open`.

    ``stage_hook`` (default None) is called with ``"files_written"``, ``"renamed"`` and
    ``"summary_written"`` during :meth:`write_trial`: a seam for fault-injection tests.
    """

    def __init__(self, path: Path, meta: dict[str, Any], trials: list[dict[str, Any]]) -> None:
        self.path = Path(path)
        self.meta = meta
        self._trials = trials
        self._final: dict[str, Any] | None = None
        self._stale = False
        self._repaired = True
        self.stage_hook: Callable[[str], None] | None = None

    # -- create / open ------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        root: str | os.PathLike,
        cfg_toml: str,
        model_toml: str | None = None,
        *,
        name: str | None = None,
    ) -> Session:
        """Make a new session folder under ``root`` (created if missing), named ``name`` or
        the local time ``YYYYmmdd-HHMMSS`` (with a suffix if taken), holding ``cfg_toml`` as
        ``config.toml`` and ``model_toml`` as ``model.toml``. Both must be valid TOML."""
        for arg, text in (("cfg_toml", cfg_toml), ("model_toml", model_toml)):
            if text is None and arg == "model_toml":
                continue
            if not isinstance(text, str):
                raise SessionError(f"{arg}: expected TOML text, got {type(text).__name__}")
            try:
                tomllib.loads(text)
            except tomllib.TOMLDecodeError as exc:
                raise SessionError(f"{arg}: not valid TOML: {exc}") from None
        root = Path(root)
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SessionError(f"session root {root}: cannot create it: {exc.strerror}") from None
        now = _dt.datetime.now().astimezone()
        base = name or now.strftime("%Y%m%d-%H%M%S")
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
        meta = {"kind": KIND, "format_version": FORMAT_VERSION, "created": now.isoformat()}
        try:
            _atomic_write(path / "config.toml", cfg_toml.encode())
            if model_toml is not None:
                _atomic_write(path / "model.toml", model_toml.encode())
            _atomic_write(path / "events.jsonl", b"")
            session = cls(path, meta, [])
            session._write_summary()
            _atomic_write(path / "session.json", (json.dumps(meta, indent=2) + "\n").encode())
        except OSError as exc:
            raise SessionError(f"session folder {path}: cannot write it: {exc.strerror}") from None
        return session

    @classmethod
    def open(cls, path: str | os.PathLike) -> Session:
        """Open an existing session folder (for ``--resume`` and reports).

        Raises SessionError when ``path`` is not a session folder or is damaged, and
        SessionFormatError when it was written in a newer format.
        """
        path = Path(path)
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
        trials = []
        for j, tdir in enumerate(cls._trial_dirs(path)):
            if _TRIAL_RE.match(tdir.name) is None or int(tdir.name[6:]) != j:
                raise SessionError(f"path: trial folders are not contiguous at {tdir.name}")
            try:
                info = json.loads((tdir / "trial.json").read_text())
                trials.append({k: info[k] for k in SUMMARY_KEYS})
            except (OSError, json.JSONDecodeError, KeyError) as exc:
                raise SessionError(f"path: {tdir / 'trial.json'} is unreadable: {exc}") from None
        session = cls(path, meta, trials)
        try:
            summary = json.loads((path / "summary.json").read_text())
        except (OSError, json.JSONDecodeError):
            summary = {}
        session._final = summary.get("final") if isinstance(summary, dict) else None
        # A crash between a trial's rename and the summary update leaves summary.json stale;
        # a crash mid-write leaves a .tmp_trial_* folder. Reading never changes the folder
        # (a report may run while a campaign writes); the first write repairs both.
        session._stale = not isinstance(summary, dict) or summary.get("trials") != trials
        session._repaired = False
        return session

    def _repair(self) -> None:
        """Before the first write of a reopened session: drop temp folders left by a crash
        (never completed trials) and rewrite a stale summary."""
        if self._repaired:
            return
        for tmp in self.path.glob(".tmp_trial_*"):
            shutil.rmtree(tmp, ignore_errors=True)
        if self._stale:
            self._write_summary()
        self._repaired = True

    @staticmethod
    def _trial_dirs(path: Path) -> list[Path]:
        dirs = [p for p in path.iterdir() if p.is_dir() and _TRIAL_RE.match(p.name)]
        return sorted(dirs, key=lambda p: int(p.name[6:]))

    # -- reading ------------------------------------------------------------------------------
    @property
    def format_version(self) -> int:
        return int(self.meta["format_version"])

    def completed_trials(self) -> list[dict[str, Any]]:
        """The summary rows of the trials on disk, in order (``j`` = 0, 1, ...)."""
        return [dict(t) for t in self._trials]

    @property
    def next_j(self) -> int:
        """Index of the next trial to write."""
        return len(self._trials)

    def config_toml(self) -> str:
        """The text of ``config.toml`` (SessionError naming it when missing or unreadable)."""
        text = self._read_text("config.toml")
        if text is None:
            raise SessionError(f"{self.path / 'config.toml'}: missing")
        return text

    config_text = config_toml

    def model_toml(self) -> str | None:
        """The text of ``model.toml``, None when the session has none."""
        return self._read_text("model.toml")

    def config(self) -> dict[str, Any]:
        """The effective configuration as a TOML dict."""
        return tomllib.loads(self.config_toml())

    def trial_dir(self, j: int) -> Path:
        return self.path / f"trial_{j:03d}"

    def trial_info(self, j: int) -> dict[str, Any]:
        """The trial's ``trial.json`` (summary row, axes, meta, files)."""
        self._check_j(j)
        return json.loads((self.trial_dir(j) / "trial.json").read_text())

    def load_arrays(self, j: int, name: str, *, required: bool = False) -> dict[str, np.ndarray]:
        """The arrays of ``trial_NNN/<name>.npz`` (``ilc``, ``mocap``, ``setpoints``,
        ``learner_state``, ``start``) as a dict; empty when the trial has none (SessionError
        naming the file when ``required``). An unreadable file is a SessionError naming it."""
        self._check_j(j)
        p = self.trial_dir(j) / f"{name}.npz"
        if not p.is_file():
            if required:
                raise SessionError(f"{p}: missing (needed to continue the campaign)")
            return {}
        try:
            with np.load(p, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile, OSError, ValueError: a damaged file
            raise SessionError(f"{p}: unreadable ({type(exc).__name__})") from None

    def gate_log(self, j: int) -> list[dict[str, str]]:
        """The trial's gate log rows (values as CSV strings)."""
        self._check_j(j)
        p = self.trial_dir(j) / "gate.csv"
        if not p.is_file():
            return []
        with open(p, newline="") as f:
            return list(csv.DictReader(f))

    def trial_events(self, j: int) -> list[dict[str, Any]]:
        self._check_j(j)
        return _read_jsonl(self.trial_dir(j) / "events.jsonl")

    def load_trial(self, j: int) -> TrialRecord:
        """Trial ``j`` read back as a :class:`TrialRecord` (``mocap``/``setpoints`` as dicts of
        arrays, ``gate_log`` rows with CSV string values)."""
        info = self.trial_info(j)
        ilc = self.load_arrays(j, "ilc")
        mocap = self.load_arrays(j, "mocap") or None
        setpoints = self.load_arrays(j, "setpoints") or None
        if setpoints is not None and np.isnan(setpoints["vel"]).all():
            setpoints["vel"] = None
        return TrialRecord(
            j=int(info["j"]),
            status=info["status"],
            e_pos=info["e_pos"],
            ratio=info["ratio"],
            change=info["change"],
            update_ms=info["update_ms"],
            t_u=ilc["t_u"],
            t_y=ilc["t_y"],
            U=ilc["U"],
            **{k: ilc.get(k) for k in ("Y", "E", "y_desired", "D_hat", "P", "U_next")},
            window_mask=ilc.get("window_mask"),
            axes=info.get("axes"),
            learner_state=self.load_arrays(j, "learner_state") or None,
            mocap=mocap,
            setpoints=setpoints,
            gate_log=self.gate_log(j),
            start=self.load_arrays(j, "start") or None,
            events=self.trial_events(j),
            meta=info.get("meta") or {},
        )

    def trials(self) -> list[TrialRecord]:
        """Every completed trial, read back (see :meth:`load_trial`)."""
        return [self.load_trial(j) for j in range(self.next_j)]

    def learner_state(self) -> dict[str, np.ndarray] | None:
        """The learner state saved with the last completed trial (None before the first).

        Never an earlier trial's: a missing, empty or unreadable ``learner_state.npz`` of the
        last trial is a SessionError naming the file (resuming from it would learn trial j+1
        from trial j-1's state)."""
        if self.next_j == 0:
            return None
        j = self.next_j - 1
        state = self.load_arrays(j, "learner_state", required=True)
        if not state:
            raise SessionError(f"{self.trial_dir(j) / 'learner_state.npz'}: holds no arrays")
        return state

    def next_input(self) -> np.ndarray | None:
        """``U_next`` of the last completed trial (the input to fly next; None before the
        first). A missing ``ilc.npz`` or ``U_next`` is a SessionError naming the file."""
        if self.next_j == 0:
            return None
        j = self.next_j - 1
        u = self.load_arrays(j, "ilc", required=True).get("U_next")
        if u is None:
            raise SessionError(f"{self.trial_dir(j) / 'ilc.npz'}: has no U_next")
        return u

    def check_resume(self, trajectory_sha256: str, model_toml: str | None) -> None:
        """Refuse (SessionError naming the file) to continue from a session whose last trial
        was produced by something else than what would fly next: ``config.toml`` or
        ``model.toml`` changed since, a different trajectory (``trajectory_sha256``, see
        :func:`trajectory_hash`), a learner state of another iteration, or a missing or
        unreadable file. Nothing to check before the first trial."""
        if self.next_j == 0:
            return
        j = self.next_j - 1
        info_file = self.trial_dir(j) / "trial.json"
        prov = (self.trial_info(j).get("meta") or {}).get("provenance")
        if not isinstance(prov, dict):
            raise SessionError(f"{info_file}: no provenance (recorded by an older version)")
        for name, text in (
            ("config.toml", self._read_text("config.toml")),
            ("model.toml", model_toml),
        ):
            key = name.replace(".toml", "_sha256")
            if prov.get(key) != text_hash(text):
                raise SessionError(
                    f"{self.path / name}: differs from the one trial {j} was flown with "
                    f"({info_file.name} {key})"
                )
        if prov.get("trajectory_sha256") != trajectory_sha256:
            raise SessionError(
                f"{self.path / 'config.toml'}: the trajectory differs from the one trial {j} "
                "was flown with (trajectory.* in the file, an override, or trajectory.file)"
            )
        state = self.learner_state()
        it = state.get("iteration") if state else None
        if it is None or int(np.asarray(it)) != prov.get("learner_iteration"):
            raise SessionError(
                f"{self.trial_dir(j) / 'learner_state.npz'}: iteration "
                f"{None if it is None else int(np.asarray(it))} is not the "
                f"{prov.get('learner_iteration')} recorded in {info_file.name}"
            )
        self.next_input()

    def _read_text(self, name: str) -> str | None:
        p = self.path / name
        if not p.is_file():
            return None
        try:
            return p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SessionError(f"{p}: unreadable ({type(exc).__name__})") from None

    def events(self) -> list[dict[str, Any]]:
        """The session's events (a line cut short by a crash is skipped)."""
        return _read_jsonl(self.path / "events.jsonl")

    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json`` as it is (or, after a crash left the file stale,
        as it will be rewritten: built from the trial folders)."""
        return self._summary_dict()

    def _check_j(self, j: int) -> None:
        if not 0 <= j < self.next_j:
            raise SessionError(f"j: no completed trial {j} (session has {self.next_j})")

    # -- writing ------------------------------------------------------------------------------
    def log_event(self, kind: str, t: float | None = None, **data: Any) -> dict[str, Any]:
        """Append one event (``kind``, GCS monotonic time ``t`` if given, wall time, ``data``)
        to ``events.jsonl`` and fsync it. Returns the event as written."""
        event = {
            "kind": str(kind),
            "wall": _dt.datetime.now().astimezone().isoformat(),
            **({} if t is None else {"t": float(t)}),
            **data,
        }
        self.append_event(event)
        return event

    def append_event(self, event: Mapping[str, Any]) -> None:
        """Append an already formed event (a JSON-able mapping) to ``events.jsonl``, fsynced."""
        line = json.dumps(_jsonable(dict(event))) + "\n"
        with open(self.path / "events.jsonl", "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def set_final(self, final: Mapping[str, Any]) -> None:
        """Store the campaign's final results under ``summary.json["final"]``."""
        self._final = _jsonable(dict(final))
        self._repair()
        self._write_summary()

    def write_partial(self, record: TrialRecord) -> Path:
        """Keep what an interrupted trial recorded, beside the trials: written atomically to
        ``interrupted_NNN`` (``-1``, ``-2``, ... when taken) and never counted as a completed
        trial, so ``--resume`` flies trial ``record.j`` again. Returns the folder."""
        if record.j != self.next_j:
            raise SessionError(f"j: the interrupted trial must be {self.next_j}, got {record.j}")
        if not isinstance(record.status, str) or not _STATUS_RE.match(record.status):
            raise SessionError(f"status: must be 'ok' or 'aborted: <why>', got {record.status!r}")
        files = self._trial_files(record, record.summary())
        self._repair()
        base = f"interrupted_{record.j:03d}"
        final = self.path / base
        for k in range(1, 1000):
            if not final.exists():
                break
            final = self.path / f"{base}-{k}"
        self._write_folder(files, final, record.j)
        return final

    def interrupted(self) -> list[Path]:
        """Folders of interrupted trials (see :meth:`write_partial`), oldest first."""
        return sorted(p for p in self.path.glob("interrupted_*") if p.is_dir())

    def _write_folder(self, files: dict[str, bytes], final: Path, j: int) -> None:
        tmp = self.path / f".tmp_trial_{j:03d}_{secrets.token_hex(4)}"
        tmp.mkdir()
        try:
            for fname, data in files.items():
                _write_file(tmp / fname, data)
            _fsync_dir(tmp)
            self._stage("files_written")
            os.rename(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _fsync_dir(self.path)

    def write_trial(self, record: TrialRecord) -> Path:
        """Write trial ``record.j`` (must be :attr:`next_j`) atomically; update the summary.

        Returns the trial folder. Raises SessionError for an out-of-order trial or arrays of
        the wrong shape (nothing is written then).
        """
        if record.j != self.next_j:
            raise SessionError(f"j: expected trial {self.next_j}, got {record.j}")
        if not isinstance(record.status, str) or not _STATUS_RE.match(record.status):
            raise SessionError(f"status: must be 'ok' or 'aborted: <why>', got {record.status!r}")
        row = record.summary()
        files = self._trial_files(record, row)
        final = self.trial_dir(record.j)
        try:
            self._repair()
            self._write_folder(files, final, record.j)
        except OSError as exc:
            raise StorageError(
                f"trial {record.j} was NOT saved: writing {final} failed: {exc.strerror or exc}",
                record.j, saved=False,
            ) from None  # fmt: skip
        self._trials.append(row)
        self._stage("renamed")
        try:
            self._write_summary()
        except OSError as exc:
            self._stale = True
            raise StorageError(
                f"trial {record.j} is saved in {final}, but summary.json could not be updated "
                f"({exc.strerror or exc}; it is rebuilt from the trial folders when reopened)",
                record.j, saved=True,
            ) from None  # fmt: skip
        self._stage("summary_written")
        return final

    def _stage(self, stage: str) -> None:
        if self.stage_hook is not None:
            self.stage_hook(stage)

    def _summary_dict(self) -> dict[str, Any]:
        summary: dict[str, Any] = {
            "format_version": FORMAT_VERSION,
            "trials": [dict(t) for t in self._trials],
        }
        if self._final is not None:
            summary["final"] = self._final
        return summary

    def _write_summary(self) -> None:
        summary = self._summary_dict()
        self._stale = False
        _atomic_write(self.path / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
        _atomic_write(self.path / "summary.csv", _summary_csv_bytes(self._trials))

    def _trial_files(self, rec: TrialRecord, row: dict[str, Any]) -> dict[str, bytes]:
        files: dict[str, bytes] = {}
        t_u = np.asarray(rec.t_u, float).reshape(-1)
        n = len(t_u)
        t_y = np.asarray(rec.t_y, float).reshape(-1)
        if len(t_y) != n:
            raise SessionError(f"t_y: expected {n} samples like t_u, got {len(t_y)}")
        U = _as_2d(rec.U, "U", n)
        ilc: dict[str, np.ndarray] = {"t_u": t_u, "t_y": t_y, "U": U}
        ny = None
        for name in ("Y", "E", "y_desired", "D_hat"):
            v = getattr(rec, name)
            if v is not None:
                ilc[name] = _as_2d(v, name, n, ny)
                ny = ilc[name].shape[1]
        if rec.U_next is not None:
            ilc["U_next"] = _as_2d(rec.U_next, "U_next", n, U.shape[1])
        if rec.window_mask is not None:
            mask = np.asarray(rec.window_mask, bool).reshape(-1)
            if len(mask) != n:
                raise SessionError(f"window_mask: expected {n} samples, got {len(mask)}")
            ilc["window_mask"] = mask
        if rec.P is not None:
            ilc["P"] = np.asarray(rec.P, float)
        files["ilc.npz"] = _npz_bytes(ilc)
        cols: dict[str, np.ndarray] = {"t_u": t_u, "t_y": t_y}
        for name in _ILC_ARRAYS[2:]:
            v = ilc.get(name)
            if v is None:
                continue
            if v.ndim == 1:
                cols[name] = v
            else:
                for a, c in zip(_axis_names(rec.axes, v.shape[1]), v.T, strict=True):
                    cols[f"{name}_{a}"] = c
        files["ilc.csv"] = _csv_bytes(cols)
        if rec.learner_state:
            state = {str(k): np.asarray(v) for k, v in rec.learner_state.items()}
            if any(a.dtype == object for a in state.values()):
                raise SessionError("learner_state: arrays of numbers only")
            files["learner_state.npz"] = _npz_bytes(state)
        if rec.mocap is not None:
            t = np.asarray(_get(rec.mocap, "t"), float).reshape(-1)
            m = len(t)
            pos = _as_2d(_get(rec.mocap, "pos"), "mocap.pos", m, 3)
            q = _get(rec.mocap, "q")
            q = np.full((m, 4), np.nan) if q is None else _as_2d(q, "mocap.q", m, 4)
            ts = _get(rec.mocap, "t_source")
            ts = np.full(m, np.nan) if ts is None else np.asarray(ts, float).reshape(m)
            files["mocap.npz"] = _npz_bytes({"t": t, "pos": pos, "q": q, "t_source": ts})
            files["mocap.csv"] = _csv_bytes(
                {"t": t, **dict(zip(("n", "e", "d"), pos.T, strict=True)),
                 **dict(zip(("qw", "qx", "qy", "qz"), q.T, strict=True)), "t_source": ts}
            )  # fmt: skip
        if rec.setpoints is not None:
            t = np.asarray(_get(rec.setpoints, "t"), float).reshape(-1)
            k = len(t)
            pos = _as_2d(_get(rec.setpoints, "pos"), "setpoints.pos", k, 3)
            vel = _get(rec.setpoints, "vel")
            vel = np.full((k, 3), np.nan) if vel is None else _as_2d(vel, "setpoints.vel", k, 3)
            files["setpoints.npz"] = _npz_bytes({"t": t, "pos": pos, "vel": vel})
            files["setpoints.csv"] = _csv_bytes(
                {"t": t, **dict(zip(("n", "e", "d"), pos.T, strict=True)),
                 **dict(zip(("vn", "ve", "vd"), vel.T, strict=True))}
            )  # fmt: skip
        if rec.start is not None:
            files["start.npz"] = _npz_bytes({str(k): np.asarray(v) for k, v in rec.start.items()})
        if rec.gate_log:
            files["gate.csv"] = _rows_csv_bytes([dict(r) for r in rec.gate_log])
        files["events.jsonl"] = _jsonl_bytes(list(rec.events))
        info = {
            **row,
            "axes": None if rec.axes is None else [str(a) for a in rec.axes],
            "n_samples": n,
            "meta": _jsonable(dict(rec.meta)),
            "files": sorted([*files, "trial.json"]),
        }
        files["trial.json"] = (json.dumps(info, indent=2) + "\n").encode()
        return files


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
    Returns the root; raises SessionError naming it and what is wrong."""
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SessionError(f"session root {root}: cannot create it: {exc.strerror}") from None
    probe = root / f".probe_{secrets.token_hex(4)}"
    try:
        _write_file(probe, b"kilc-gcs storage probe\n")
    except OSError as exc:
        raise SessionError(f"session root {root}: not writable: {exc.strerror}") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()
    free = shutil.disk_usage(root).free
    if free < need_bytes:
        raise SessionError(
            f"session root {root}: {free / 1e6:.1f} MB free, a trial needs about "
            f"{need_bytes / 1e6:.1f} MB"
        )
    return root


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


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # the last line of a crashed write
    return out
