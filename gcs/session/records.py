"""One trial as recorded: :class:`TrialRecord`, its checks, and the files of its trial folder
(layout: `gcs.session.layout`)."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.session.errors import SessionError
from gcs.session.files import csv_bytes, jsonable, jsonl_bytes, npz_bytes, rows_csv_bytes

SUMMARY_KEYS = ("j", "e_pos", "ratio", "change", "update_ms", "status")
_STATUS_RE = re.compile(r"^(ok|aborted: .+)$", re.S)
_ILC_ARRAYS = ("t_u", "t_y", "U", "Y", "E", "y_desired", "D_hat", "window_mask", "U_next")
_AXIS_DEFAULT = ("n", "e", "d")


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
    layout in `gcs.session.layout`); ``meta`` extra JSON-able metadata.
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


def check_status(record: TrialRecord) -> None:
    """SessionError unless ``record.status`` is ``"ok"`` or ``"aborted: <why>"``."""
    if not isinstance(record.status, str) or not _STATUS_RE.match(record.status):
        raise SessionError(f"status: must be 'ok' or 'aborted: <why>', got {record.status!r}")


def trial_files(rec: TrialRecord, row: dict[str, Any]) -> dict[str, bytes]:
    """The files of ``rec``'s trial folder (name -> bytes, ``trial.json`` holding ``row``, the
    summary row, with axes, meta and the list of files). SessionError for arrays of the wrong
    shape: ``t_y``, ``U``, ``Y``, ... must have the N samples of ``t_u``."""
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
    files["ilc.npz"] = npz_bytes(ilc)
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
    files["ilc.csv"] = csv_bytes(cols)
    if rec.learner_state:
        state = {str(k): np.asarray(v) for k, v in rec.learner_state.items()}
        if any(a.dtype == object for a in state.values()):
            raise SessionError("learner_state: arrays of numbers only")
        files["learner_state.npz"] = npz_bytes(state)
    if rec.mocap is not None:
        t = np.asarray(_get(rec.mocap, "t"), float).reshape(-1)
        m = len(t)
        pos = _as_2d(_get(rec.mocap, "pos"), "mocap.pos", m, 3)
        q = _get(rec.mocap, "q")
        q = np.full((m, 4), np.nan) if q is None else _as_2d(q, "mocap.q", m, 4)
        ts = _get(rec.mocap, "t_source")
        ts = np.full(m, np.nan) if ts is None else np.asarray(ts, float).reshape(m)
        files["mocap.npz"] = npz_bytes({"t": t, "pos": pos, "q": q, "t_source": ts})
        files["mocap.csv"] = csv_bytes(
            {"t": t, **dict(zip(("n", "e", "d"), pos.T, strict=True)),
             **dict(zip(("qw", "qx", "qy", "qz"), q.T, strict=True)), "t_source": ts}
        )  # fmt: skip
    if rec.setpoints is not None:
        t = np.asarray(_get(rec.setpoints, "t"), float).reshape(-1)
        k = len(t)
        pos = _as_2d(_get(rec.setpoints, "pos"), "setpoints.pos", k, 3)
        vel = _get(rec.setpoints, "vel")
        vel = np.full((k, 3), np.nan) if vel is None else _as_2d(vel, "setpoints.vel", k, 3)
        files["setpoints.npz"] = npz_bytes({"t": t, "pos": pos, "vel": vel})
        files["setpoints.csv"] = csv_bytes(
            {"t": t, **dict(zip(("n", "e", "d"), pos.T, strict=True)),
             **dict(zip(("vn", "ve", "vd"), vel.T, strict=True))}
        )  # fmt: skip
    if rec.start is not None:
        files["start.npz"] = npz_bytes({str(k): np.asarray(v) for k, v in rec.start.items()})
    if rec.gate_log:
        files["gate.csv"] = rows_csv_bytes([dict(r) for r in rec.gate_log])
    files["events.jsonl"] = jsonl_bytes(list(rec.events))
    info = {
        **row,
        "axes": None if rec.axes is None else [str(a) for a in rec.axes],
        "n_samples": n,
        "meta": jsonable(dict(rec.meta)),
        "files": sorted([*files, "trial.json"]),
    }
    files["trial.json"] = (json.dumps(info, indent=2) + "\n").encode()
    return files


def _opt_float(v: Any, name: str) -> float | None:
    """``v`` as a float; None for None or a non-finite value (SessionError naming ``name`` for
    anything else)."""
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise SessionError(f"{name}: expected a number or None, got {v!r}") from None
    return f if math.isfinite(f) else None


def _get(obj: Any, name: str) -> Any:
    """Field ``name`` of a mapping or an object (None when absent)."""
    if obj is None:
        return None
    if isinstance(obj, Mapping):
        return obj.get(name)
    return getattr(obj, name, None)


def _as_2d(a: Any, name: str, n: int | None = None, width: int | None = None) -> np.ndarray:
    """``a`` as a time-major float array (N, width), a (N,) one as (N, 1); SessionError naming
    ``name`` when the shape is not (``n``, ``width``) (either None: any)."""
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
    """Column suffixes of a (N, width) array: ``axes``, else n, e, d (width <= 3), else 0, 1, ..."""
    if axes is not None and len(axes) == width:
        return [str(a) for a in axes]
    if width <= 3 and axes is None:
        return list(_AXIS_DEFAULT[:width])
    return [str(i) for i in range(width)]
