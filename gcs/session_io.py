"""What the campaign engine writes into a `gcs.session.Session`: one `TrialRecord` per trial,
the recording of an interrupted trial beside the trials, and the final table."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gcs.session import Session, TrialRecord
from gcs.state import TrialResult

__all__ = ["result_meta", "write_final", "write_partial", "write_trial"]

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
) -> Path:
    """Write trial `result.j` atomically (see `Session.write_trial`)."""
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
        U_next=arrays.get("U_next"),
        axes=axes,
        learner_state=learner_state,
        mocap=trace,
        setpoints=_setpoints(prog),
        gate_log=_gate_rows(gate_log),
        events=[e.to_dict() for e in history if e.j == result.j],
        meta=result_meta(result, prog),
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
    for r in results:
        rows.append({**r.summary_row(), **result_meta(r)})
    session.set_final({"trials": rows})
