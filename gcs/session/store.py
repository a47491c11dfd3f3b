"""The session: :class:`Session` creates, reopens, reads and writes one session folder (the
layout, its format and version: `gcs.session.layout`)."""

from __future__ import annotations

import csv
import datetime as _dt
import io
import json
import os
import secrets
import shutil
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gcs.session.arrays import load_npz
from gcs.session.errors import SessionError, SessionFormatError, StorageError
from gcs.session.files import (
    atomic_write,
    fsync_dir,
    jsonable,
    read_bytes,
    rows_csv_bytes,
    write_file,
)
from gcs.session.layout import (
    FORMAT_VERSION,
    KIND,
    check_toml,
    new_folder,
    read_meta,
    read_trial_info,
    read_trial_rows,
    trial_name,
)
from gcs.session.records import SUMMARY_KEYS, TrialRecord, check_status, trial_files
from gcs.session.resume import check_resume
from gcs.session.schema import check_summary, read_events, read_json

TEXT_MAX_BYTES = 16 << 20
"""The largest ``config.toml``, ``model.toml`` or ``gate.csv`` read [bytes]."""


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
            check_toml(arg, text)
        now = _dt.datetime.now().astimezone()
        path = new_folder(Path(root), name, now.strftime("%Y%m%d-%H%M%S"))
        meta = {"kind": KIND, "format_version": FORMAT_VERSION, "created": now.isoformat()}
        try:
            atomic_write(path / "config.toml", cfg_toml.encode())
            if model_toml is not None:
                atomic_write(path / "model.toml", model_toml.encode())
            atomic_write(path / "events.jsonl", b"")
            session = cls(path, meta, [])
            session._write_summary()
            atomic_write(path / "session.json", (json.dumps(meta, indent=2) + "\n").encode())
        except OSError as exc:
            raise SessionError(f"session folder {path}: cannot write it: {exc.strerror}") from None
        return session

    @classmethod
    def open(cls, path: str | os.PathLike) -> Session:
        """Open an existing session folder (for ``--resume`` and reports).

        Raises SessionError when ``path`` is not a session folder or is damaged (a trial
        folder renamed, swapped or copied: `gcs.session.layout.trial_dirs`), and
        SessionFormatError when it was written in a newer format or a JSON field has the wrong
        type (`gcs.session.schema`). A missing ``summary.json`` is rebuilt by the first write.
        """
        path = Path(path)
        meta = read_meta(path)
        trials = read_trial_rows(path)
        session = cls(path, meta, trials)
        summary_file = path / "summary.json"
        summary: dict[str, Any] = {}
        if summary_file.exists() or summary_file.is_symlink():
            summary = check_summary(summary_file, read_json(summary_file))
        session._final = summary.get("final")
        # A crash between a trial's rename and the summary update leaves summary.json stale;
        # a crash mid-write leaves a .tmp_trial_* folder. Reading never changes the folder
        # (a report may run while a campaign writes); the first write repairs both.
        session._stale = summary.get("trials") != trials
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
        return self.path / trial_name(j)

    def trial_info(self, j: int) -> dict[str, Any]:
        """The trial's ``trial.json`` (summary row, axes, meta, files), type-checked
        (`gcs.session.schema.check_trial_info`: its ``j`` must be ``j``)."""
        self._check_j(j)
        return read_trial_info(self.trial_dir(j), j)

    def load_arrays(
        self, j: int, name: str, *, required: bool = False, names: tuple[str, ...] | None = None
    ) -> dict[str, np.ndarray]:
        """The arrays of ``trial_NNN/<name>.npz`` (``ilc``, ``mocap``, ``setpoints``,
        ``learner_state``, ``start``; only ``names`` when given) as a dict; empty when the
        trial has none (SessionError naming the file when ``required``). Read bounded by each
        array's header and checked against the layout (`gcs.session.arrays`): an unreadable,
        oversized or malformed file is a SessionError naming it."""
        self._check_j(j)
        p = self.trial_dir(j) / f"{name}.npz"
        if not p.is_file():
            if required:
                raise SessionError(f"{p}: missing (needed to continue the campaign)")
            return {}
        return load_npz(p, name, names)

    def gate_log(self, j: int) -> list[dict[str, str]]:
        """The trial's gate log rows (values as CSV strings)."""
        self._check_j(j)
        p = self.trial_dir(j) / "gate.csv"
        if not p.is_file():
            return []
        text = read_bytes(p, TEXT_MAX_BYTES).decode("utf-8", errors="replace")
        try:
            return list(csv.DictReader(io.StringIO(text, newline="")))
        except csv.Error as exc:
            raise SessionFormatError(f"{p}: not valid CSV ({exc})", path=p) from None

    def trial_events(self, j: int) -> list[dict[str, Any]]:
        """The trial's events (`gcs.session.schema.read_events`)."""
        self._check_j(j)
        return read_events(self.trial_dir(j) / "events.jsonl")

    def load_trial(self, j: int) -> TrialRecord:
        """Trial ``j`` read back as a :class:`TrialRecord` (``mocap``/``setpoints`` as dicts of
        arrays, ``gate_log`` rows with CSV string values)."""
        info = self.trial_info(j)
        ilc = self.load_arrays(j, "ilc", required=True)
        axes = info.get("axes")
        if axes is not None and len(axes) != ilc["U"].shape[1]:
            raise SessionFormatError(
                f"{self.trial_dir(j) / 'trial.json'}: axes: {len(axes)} names for the "
                f"{ilc['U'].shape[1]} columns of ilc.npz U", field="axes",
                path=self.trial_dir(j) / "trial.json",
            )  # fmt: skip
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
            axes=axes,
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
        """Refuse (SessionError naming the file) to continue from a session one of whose
        trials was produced by something else than what would fly next: ``config.toml`` or
        ``model.toml`` changed since, a different trajectory (``trajectory_sha256``, see
        :func:`trajectory_hash`), a learner iteration out of sequence or not its learner
        state's, a trial folder copied, or a missing or unreadable file
        (`gcs.session.resume.check_resume`). Nothing to check before the first trial."""
        check_resume(self, trajectory_sha256, model_toml)

    def _read_text(self, name: str) -> str | None:
        p = self.path / name
        if not p.is_file():
            return None
        try:
            return read_bytes(p, TEXT_MAX_BYTES).decode("utf-8")
        except UnicodeDecodeError:
            raise SessionError(f"{p}: unreadable (not UTF-8)") from None

    def events(self) -> list[dict[str, Any]]:
        """The session's events, type-checked (`gcs.session.schema.read_events`; a line cut
        short by a crash is skipped)."""
        return read_events(self.path / "events.jsonl")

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
        line = json.dumps(jsonable(dict(event))) + "\n"
        with open(self.path / "events.jsonl", "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def set_final(self, final: Mapping[str, Any]) -> None:
        """Store the campaign's final results under ``summary.json["final"]``."""
        self._final = jsonable(dict(final))
        self._repair()
        self._write_summary()

    def write_partial(self, record: TrialRecord) -> Path:
        """Keep what an interrupted trial recorded, beside the trials: written atomically to
        ``interrupted_NNN`` (``-1``, ``-2``, ... when taken) and never counted as a completed
        trial, so ``--resume`` flies trial ``record.j`` again. Returns the folder."""
        if record.j != self.next_j:
            raise SessionError(f"j: the interrupted trial must be {self.next_j}, got {record.j}")
        check_status(record)
        files = trial_files(record, record.summary())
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
                write_file(tmp / fname, data)
            fsync_dir(tmp)
            self._stage("files_written")
            os.rename(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        fsync_dir(self.path)

    def write_trial(self, record: TrialRecord) -> Path:
        """Write trial ``record.j`` (must be :attr:`next_j`) atomically; update the summary.

        Returns the trial folder. Raises SessionError for an out-of-order trial or arrays of
        the wrong shape (nothing is written then).
        """
        if record.j != self.next_j:
            raise SessionError(f"j: expected trial {self.next_j}, got {record.j}")
        check_status(record)
        row = record.summary()
        files = trial_files(record, row)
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
        atomic_write(self.path / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
        atomic_write(self.path / "summary.csv", rows_csv_bytes(self._trials, SUMMARY_KEYS))
