"""A trial's result row and the campaign's learning table, from numbers: no flight state.

`e_pos` is eq. 3.2 of the reference over the trajectory on the learning axes [m]; ratios and
changes are against the trials that flew ("ok"), as fractions (printed in percent).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from gcs.engine.state import TrialResult

__all__ = [
    "attempt_arrays", "final_table", "learner_arrays", "make_result", "result_from_row",
    "result_line",
]  # fmt: skip


def make_result(
    results: Sequence[TrialResult],
    j: int,
    status: str,
    e_pos: float | None = None,
    e_win: float | None = None,
    update_ms: float = math.nan,
    gate_wait: float = math.nan,
    n_mocap: int = 0,
    n_setpoints: int = 0,
    dev_max: float = math.nan,
    note: str = "",
    flown_again: bool = False,
) -> TrialResult:
    """Trial j's result after the earlier `results`: its ratio to the first learned trial and
    its change from the last one, over the whole trajectory and the main shape (`e_win`)."""
    ok = [r for r in results if r.ok and r.e_pos is not None]
    ratio = change = ratio_w = change_w = None
    if e_pos is not None and status == "ok":
        if ok:
            first, last = ok[0], ok[-1]
            ratio = e_pos / first.e_pos if first.e_pos else None
            change = (e_pos - last.e_pos) / last.e_pos if last.e_pos else None
            if first.e_pos_window and e_win is not None:
                ratio_w = e_win / first.e_pos_window
            if last.e_pos_window and e_win is not None:
                change_w = (e_win - last.e_pos_window) / last.e_pos_window
        else:
            ratio, ratio_w = 1.0, 1.0
    return TrialResult(
        j=j, status=status, e_pos=e_pos, e_pos_window=e_win, ratio=ratio,
        ratio_window=ratio_w, change=change, change_window=change_w,
        update_ms=update_ms, gate_wait_s=gate_wait, n_mocap=n_mocap, n_setpoints=n_setpoints,
        max_deviation=dev_max, learner_note=note, flown_again=flown_again,
    )  # fmt: skip


def attempt_arrays(grid, U: np.ndarray) -> dict[str, np.ndarray]:
    """The arrays of an attempt that learned nothing: the grid's times and desired output and
    the input U (N, ny) flown, which is also the next one."""
    return {
        "t_u": np.asarray(grid.t_u), "t_y": np.asarray(grid.t_y),
        "y_desired": np.asarray(grid.y_desired), "U": U, "U_next": U,
    }  # fmt: skip


def learner_arrays(ilc) -> dict[str, np.ndarray]:
    """The learner's estimate `D_hat` and covariance `P` when it has them (K-ILC)."""
    out = {}
    d = getattr(ilc, "disturbance", None)
    if d is not None:
        out["D_hat"] = np.asarray(d, dtype=float)
    p = getattr(ilc, "covariance", None)
    if p is not None:
        out["P"] = np.asarray(p, dtype=float)
    return out


def result_from_row(row: Any) -> TrialResult:
    """A TrialResult from a recorded row (mapping or object with the fields)."""
    if isinstance(row, TrialResult):
        return row
    get = row.get if isinstance(row, dict) else lambda k, d=None: getattr(row, k, d)
    um = get("update_ms")
    return TrialResult(
        j=int(get("j")),
        status=str(get("status")),
        e_pos=get("e_pos"),
        e_pos_window=get("e_pos_window"),
        ratio=get("ratio"),
        ratio_window=get("ratio_window"),
        change=get("change"),
        change_window=get("change_window"),
        update_ms=math.nan if um is None else float(um),
    )


def _fmt(x, spec: str, scale: float = 1.0, none: str = "-") -> str:
    return (
        none
        if x is None or (isinstance(x, float) and not math.isfinite(x))
        else format(x * scale, spec)
    )


def result_line(r: TrialResult) -> str:
    """One printable line per trial: j, e_pos, ratio, change, update time, status."""
    return (
        f"j={r.j:<3d} e_pos={_fmt(r.e_pos, '.4f')} m  ratio={_fmt(r.ratio, '.1f', 100)} %  "
        f"change={_fmt(r.change, '+.1f', 100)} %  update={_fmt(r.update_ms, '.0f')} ms  "
        f"{r.status}"
    )


def final_table(results: Sequence[TrialResult]) -> str:
    """The campaign's learning table like Table 4.5 of the reference: the whole trajectory
    (shape + splines) and the main shape only, ratio and change in percent."""
    lines = [
        f"{'trajectory':<20}{'j':>4}{'e_pos [m]':>12}{'ratio [%]':>12}{'change [%]':>12}  status",
    ]
    for title, e_key, r_key, c_key in (
        ("shape + splines", "e_pos", "ratio", "change"),
        ("shape only", "e_pos_window", "ratio_window", "change_window"),
    ):
        for i, r in enumerate(results):
            lines.append(
                f"{title if i == 0 else '':<20}{r.j:>4}{_fmt(getattr(r, e_key), '.4f'):>12}"
                f"{_fmt(getattr(r, r_key), '.1f', 100):>12}"
                f"{_fmt(getattr(r, c_key), '+.1f', 100):>12}  {r.status}"
            )
    return "\n".join(lines)
