"""What the campaign engine writes into a `gcs.session.Session`: one `TrialRecord` per trial,
the recording of an interrupted trial beside the trials, and the final table."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gcs.engine.state import TrialResult
from gcs.session import (
    Session,
    SessionError,
    StorageError,
    TrialRecord,
    check_storage,
    text_hash,
    trajectory_hash,
    trial_bytes,
)

__all__ = [
    "check_resume",
    "check_storage_for",
    "provenance",
    "result_meta",
    "resume_model_text",
    "storage_lost",
    "write_final",
    "write_partial",
    "write_trial",
]

_AXIS_NAMES = "ned"
_GATE_COLUMNS = ("t", "state", "distance", "speed", "dwell_left")


def _setpoints(prog) -> dict[str, np.ndarray] | None:
    """Setpoints actually sent: t (K,) monotonic s, pos (K, 3) NED m, vel (K, 3) m/s (NaN)."""
    if prog is None:
        return None
    n = len(prog.sent_t)
    return {
        "t": np.asarray(prog.sent_t[:n], dtype=float),
        "pos": np.asarray(prog.sent_pos[:n], dtype=float).reshape(n, 3),
        "vel": np.asarray(prog.sent_vel[:n], dtype=float).reshape(n, 3),
    }


def _gate_rows(gate_log: Sequence[tuple]) -> list[dict[str, Any]]:
    return [dict(zip(_GATE_COLUMNS, row, strict=True)) for row in gate_log]


def result_meta(result: TrialResult, prog=None) -> dict[str, Any]:
    """Per-trial metadata beyond the summary row (kept in trial.json)."""

    def num(x):
        return None if x is None or not math.isfinite(float(x)) else float(x)

    meta = {
        "e_pos_window": num(result.e_pos_window),
        "ratio_window": num(result.ratio_window),
        "change_window": num(result.change_window),
        "gate_wait_s": num(result.gate_wait_s),
        "max_deviation": num(result.max_deviation),
        "n_mocap": int(result.n_mocap),
        "n_setpoints": int(result.n_setpoints),
        "learner_note": result.learner_note,
    }
    if prog is not None:
        meta["t0"] = prog.t0
        meta["late_ticks"] = int(prog.late_ticks)
    return meta


def provenance(session: Session, grid, learner_state) -> dict[str, Any]:
    """What produced a trial: SHA-256 of the session's ``config.toml`` and ``model.toml``, of
    the trajectory on the ILC grid (``grid.t_u``, ``grid.y_desired``), and the learner's
    iteration after the trial (None without a learner state)."""
    it = (
        None
        if not learner_state or "iteration" not in learner_state
        else learner_state["iteration"]
    )
    return {
        "config_sha256": text_hash(session.config_toml()),
        "model_sha256": text_hash(session.model_toml()),
        "trajectory_sha256": None if grid is None else trajectory_hash(grid.t_u, grid.y_desired),
        "learner_iteration": None if it is None else int(np.asarray(it)),
    }


def check_resume(session: Session, grid) -> None:
    """Refuse to continue ``session`` unless every trial was produced by this trajectory
    (``grid``), the session's own config.toml and model.toml and learner iterations in
    sequence, its trial folders are named, numbered and ordered 0 .. n-1 with none copied
    (`Session.check_resume`), and the next input is a finite (N, ny) input on this grid
    (SessionError naming the file or the trial)."""
    session.check_resume(trajectory_hash(grid.t_u, grid.y_desired), session.model_toml())
    U_next = session.next_input()
    shape = (len(grid.t_u), np.asarray(grid.y_desired).shape[1])
    if U_next is not None and (U_next.shape != shape or not np.all(np.isfinite(U_next))):
        raise SessionError(
            f"{session.trial_dir(session.next_j - 1) / 'ilc.npz'}: U_next: shape "
            f"{U_next.shape}, expected a finite {shape} input on this trajectory's grid"
        )


def resume_model_text(session: Session) -> str:
    """The text of the resumed `session`'s own ``model.toml``: the model its learner state was
    built with (never `model.file`, which may have changed since). SessionError naming the
    file when it is missing or unreadable."""
    text = session.model_toml()
    if text is None:
        raise SessionError(f"{session.path / 'model.toml'}: missing (the model to resume with)")
    return text


def check_storage_for(cfg, grid, root: str | Path, sim: bool = False) -> None:
    """Before anything starts: the session root ``root`` is writable with room for one trial
    of ``grid`` (`gcs.session.check_storage`; SessionError naming the root)."""
    rate = cfg.sim.mocap_rate if sim else 500.0
    duration = float(grid.t_y[-1]) + cfg.gate.timeout
    check_storage(root, trial_bytes(duration, cfg.trajectory.stream_rate, rate))


def storage_lost(exc: StorageError) -> str:
    """The operator's message for a failed trial write: which trial, saved or lost."""
    if exc.saved:
        return f"storage failed: {exc}; stopping before the next trial"
    return f"storage failed: trial {exc.j} was flown but is LOST ({exc}); stopping and landing"


def write_trial(
    session: Session,
    result: TrialResult,
    arrays: dict[str, np.ndarray],
    trace,
    prog,
    gate_log: Sequence[tuple],
    learner_state: dict[str, np.ndarray] | None,
    history: Sequence,
    grid=None,
    mocap_stats: dict[str, int] | None = None,
) -> Path:
    """Write trial `result.j` atomically (see `Session.write_trial`); `mocap_stats` the mocap
    client's counters so far (`gcs.mocap.client.MocapStats.as_dict`: accepted, refused)."""
    U = np.asarray(arrays["U"], dtype=float)
    axes = None
    if grid is not None:
        axes = [_AXIS_NAMES[i] for i in grid.axes]
    record = TrialRecord(
        j=result.j,
        status=result.status,
        t_u=np.asarray(arrays["t_u"], dtype=float),
        t_y=np.asarray(arrays.get("t_y", np.asarray(arrays["t_u"]) + 0.0), dtype=float),
        U=U,
        e_pos=result.e_pos,
        ratio=result.ratio,
        change=result.change,
        update_ms=None if not math.isfinite(result.update_ms) else result.update_ms,
        Y=arrays.get("Y"),
        E=arrays.get("E"),
        y_desired=arrays.get("y_desired"),
        D_hat=arrays.get("D_hat"),
        P=arrays.get("P"),
        window_mask=arrays.get("window_mask"),
        start=arrays.get("start"),
        U_next=arrays.get("U_next"),
        axes=axes,
        learner_state=learner_state,
        mocap=trace,
        setpoints=_setpoints(prog),
        gate_log=_gate_rows(gate_log),
        events=[e.to_dict() for e in history if e.j == result.j],
        meta={
            **result_meta(result, prog),
            "provenance": provenance(session, grid, learner_state),
            **({} if mocap_stats is None else {"mocap_counters": dict(mocap_stats)}),
        },
    )
    return session.write_trial(record)


def write_partial(session: Session, j: int, reason: str, arrays, trace, prog, gate_log) -> Path:
    """Keep the recording of an interrupted (not completed) trial beside the trials
    (`Session.write_partial`: `interrupted_NNN/`); `--resume` flies trial j again."""
    record = TrialRecord(
        j=j,
        status=f"aborted: {reason}",
        t_u=np.asarray(arrays["t_u"], dtype=float),
        t_y=np.asarray(arrays["t_y"], dtype=float),
        U=np.asarray(arrays["U"], dtype=float),
        y_desired=arrays.get("y_desired"),
        mocap=trace if trace is not None and len(trace) else None,
        setpoints=_setpoints(prog),
        gate_log=_gate_rows(gate_log),
    )
    path = session.write_partial(record)
    session.log_event("partial", j=j, reason=reason, folder=path.name)
    return path


def write_final(session: Session, results: Sequence[TrialResult]) -> None:
    """The final table (whole trajectory and main shape only) under summary.json["final"]."""
    rows = []
    on_disk = {int(t["j"]): t for t in session.completed_trials()}
    for r in results:
        meta = result_meta(r)
        if r.j in on_disk and on_disk[r.j]["status"] == r.status:
            # a trial restored on --resume: its metadata is in its trial.json, not in memory
            with contextlib.suppress(Exception):
                saved = session.trial_info(r.j).get("meta") or {}
                meta = {k: saved.get(k, v) if v in (None, 0, "") else v for k, v in meta.items()}
        rows.append({**r.summary_row(), **meta})
    session.set_final({"trials": rows})
