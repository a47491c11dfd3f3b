"""Recorded experiments for `gcs identify`: ``steps.npz``, ``gcs fly`` sessions, PX4 ULogs, and
the per-axis segments the fit takes.

Sources:

- ``steps.npz``, written by a flight of ``gcs identify`` (:func:`save_steps`);
- a session folder of ``gcs fly``: every trial is one experiment (the setpoints sent and the
  mocap path, from rest at the gate);
- a PX4 ULog with ``vehicle_local_position_setpoint`` (or ``trajectory_setpoint``) and
  ``vehicle_local_position``: stretches where the setpoint is finite (PX4 logs NaN outside
  position control) are separate experiments.

Each experiment must start from rest. Setpoints are held from each sample to the next (what a
vehicle does with them). Every .npz is read bounded by its arrays' headers before anything is
allocated (`gcs.session.files.read_npz`, as every reader of a session); a damaged or oversized
file is an IdentifyError naming it.

``steps.npz`` (read with numpy alone): ``count`` (number of experiments), and per experiment k
``t_k`` (M,) monotonic s, ``u_k`` (M, 3) NED setpoints [m] held from each sample to the next,
``y_k`` (M, 3) NED mocap positions [m], ``axis_k`` (index 0/1/2 of the stepped axis, -1 for all),
``feedforward`` (the mode flown; "none" when absent).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from learner import identification as idf

__all__ = [
    "AXES", "STEPS_FILE", "Experiment", "IdentifyError", "axis_segments", "excited_axes",
    "held_index", "load_session", "load_source", "load_steps", "load_ulog", "recorded_mode",
    "save_steps",
]  # fmt: skip

AXES = "ned"
"""The axes, in the order of the NED columns."""
STEPS_FILE = "steps.npz"
"""The recording a flight of ``gcs identify`` leaves in its folder."""
MIN_EXCITATION = 0.05
"""An axis counts as excited when its setpoint moves by this much [m]."""


class IdentifyError(RuntimeError):
    """Identification cannot proceed; the message says why."""


@dataclass(frozen=True)
class Experiment:
    """One recorded experiment from rest: ``t`` (M,) s; ``u`` setpoints and ``y`` positions,
    both (M, 3) NED metres; ``axis`` the stepped axis index or ``None`` when all axes moved.
    ``u`` is held constant from each sample to the next (what a vehicle does with setpoints).
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    axis: int | None = None


def held_index(t_sp: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index into the setpoints stamped ``t_sp`` (K,) [s, increasing] of the one in force at
    each time of ``t`` (M,) [s]: the last one sent at or before it (the first one before
    them all)."""
    return np.clip(np.searchsorted(t_sp, t, side="right") - 1, 0, t_sp.size - 1)


# ------------------------------------------------------------------------------- steps.npz


def recorded_mode(path: Path) -> str | None:
    """The feed-forward mode a recording was flown in: ``steps.npz`` ``feedforward`` or a
    session's ``trajectory.feedforward`` ("none" for recordings from before the modes); None
    for a ULog (the configured mode applies)."""
    path = Path(path)
    if path.is_dir() and (path / STEPS_FILE).exists():
        path = path / STEPS_FILE
    if path.is_file() and path.suffix == ".npz":
        z = _read_npz(path, ("feedforward",))
        return str(z["feedforward"]) if "feedforward" in z else "none"
    if path.is_dir():
        from gcs.textfiles import read_text
        from mission.config import load_config

        cfg_file = path / "config.toml"
        if cfg_file.exists():
            return load_config(read_text(cfg_file, "--from")).trajectory.feedforward
    return None


def _read_npz(path: Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The arrays of ``path``, bounded (`gcs.session.files.read_npz`); IdentifyError naming
    the file and the array otherwise."""
    from gcs.session import SessionError
    from gcs.session.files import read_npz

    try:
        return read_npz(Path(path), names)
    except SessionError as exc:
        raise IdentifyError(str(exc)) from None


def _steps_array(path: Path, z: dict[str, np.ndarray], key: str, ndim: int) -> np.ndarray:
    """``z[key]``, numbers of ``ndim`` dimensions (IdentifyError naming ``path`` and ``key``)."""
    a = z.get(key)
    if a is None or a.ndim != ndim or a.dtype.kind not in "biuf":
        raise IdentifyError(f"{path}: array {key}: missing, or not {ndim}-D numbers")
    return a


def load_steps(path: Path) -> list[Experiment]:
    """Experiments from a ``steps.npz`` written by :func:`save_steps` (IdentifyError naming
    the file and the array when one is missing or of the wrong shape)."""
    z = _read_npz(path)
    count = int(_steps_array(path, z, "count", 0))
    out = []
    for k in range(max(count, 0)):
        t = _steps_array(path, z, f"t_{k}", 1)
        u, y = (_steps_array(path, z, f"{n}_{k}", 2) for n in ("u", "y"))
        if u.shape != (len(t), 3) or y.shape != (len(t), 3):
            raise IdentifyError(f"{path}: arrays u_{k}, y_{k}: expected ({len(t)}, 3) each")
        axis = int(_steps_array(path, z, f"axis_{k}", 0))
        if axis not in (-1, 0, 1, 2):
            raise IdentifyError(f"{path}: array axis_{k}: expected -1, 0, 1 or 2")
        out.append(Experiment(t, u, y, None if axis < 0 else axis))
    return out


def save_steps(path: Path, experiments: Sequence[Experiment], feedforward: str = "none") -> None:
    """Write experiments to ``path`` (``steps.npz`` layout of the module docstring), flown in
    the mode ``feedforward``, atomically."""
    arrays: dict[str, np.ndarray] = {
        "count": np.array(len(experiments)),
        "feedforward": np.array(feedforward),
    }
    for k, ex in enumerate(experiments):
        arrays[f"t_{k}"] = np.asarray(ex.t, dtype=float)
        arrays[f"u_{k}"] = np.asarray(ex.u, dtype=float)
        arrays[f"y_{k}"] = np.asarray(ex.y, dtype=float)
        arrays[f"axis_{k}"] = np.array(-1 if ex.axis is None else ex.axis)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    tmp.replace(path)


# ------------------------------------------------------------------------------ ULog, session


def load_ulog(
    path: Path, window: tuple[float, float] | None = None, min_duration: float = 1.0
) -> list[Experiment]:
    """Experiments from a PX4 ULog: stretches of finite position setpoints, NED metres.

    Setpoints from ``vehicle_local_position_setpoint`` (``x, y, z``) or, if absent,
    ``trajectory_setpoint`` (``position[0..2]``); positions from ``vehicle_local_position``.
    ``window`` = (start, end) in seconds since the start of the log keeps only that stretch;
    stretches shorter than ``min_duration`` s are left out.
    """
    try:
        from pyulog import ULog
    except ImportError as exc:  # pragma: no cover - pyulog is a declared dependency
        raise IdentifyError("reading ULog files needs the pyulog package") from exc
    topics = ["vehicle_local_position", "vehicle_local_position_setpoint", "trajectory_setpoint"]
    try:
        ulog = ULog(str(path), topics)
    except Exception as exc:
        raise IdentifyError(f"{path}: not a readable ULog file ({exc})") from exc
    data = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
    if "vehicle_local_position" not in data:
        raise IdentifyError(f"{path}: no vehicle_local_position topic in the log")
    pos = data["vehicle_local_position"]
    t0 = ulog.start_timestamp
    t_y = (pos["timestamp"].astype(np.int64) - t0) * 1e-6
    y = _columns(path, data, "vehicle_local_position", ("x", "y", "z"))
    if "vehicle_local_position_setpoint" in data:
        sp = data["vehicle_local_position_setpoint"]
        u = _columns(path, data, "vehicle_local_position_setpoint", ("x", "y", "z"))
    elif "trajectory_setpoint" in data:
        sp = data["trajectory_setpoint"]
        u = _columns(path, data, "trajectory_setpoint", [f"position[{i}]" for i in range(3)])
    else:
        raise IdentifyError(
            f"{path}: no vehicle_local_position_setpoint or trajectory_setpoint topic in the log"
        )
    t_u = (sp["timestamp"].astype(np.int64) - t0) * 1e-6
    ok_y = np.all(np.isfinite(y), axis=1)
    t_y, y = t_y[ok_y], y[ok_y]
    if window is not None:
        lo, hi = window
        if not hi > lo:
            raise ValueError(f"window must be (start, end) with end > start, got {window!r}")
        keep = (t_u >= lo) & (t_u <= hi)
        t_u, u = t_u[keep], u[keep]
    finite = np.all(np.isfinite(u), axis=1)
    out = []
    for a, b in _runs(finite):
        ts, us = t_u[a:b], u[a:b]
        lo, hi = ts[0], ts[-1]
        sel = (t_y >= lo) & (t_y <= hi)
        if hi - lo < min_duration or np.count_nonzero(sel) < 10:
            continue
        ty, yy = t_y[sel], y[sel]
        out.append(Experiment(ty, us[held_index(ts, ty)], yy, None))
    if not out:
        raise IdentifyError(
            f"{path}: no stretch of at least {min_duration} s with finite position setpoints"
        )
    return out


def load_session(path: Path) -> list[Experiment]:
    """Experiments from a ``gcs fly`` session folder: every trial with setpoints and mocap (the
    trial starts at rest at the gate), NED metres, time from the first mocap sample [s]."""
    from gcs.session import Session

    try:
        records = Session.open(path).trials()
    except Exception as exc:
        raise IdentifyError(f"{path}: cannot open the session ({exc})") from exc
    out = []
    for rec in records:
        sp, mo = rec.setpoints, rec.mocap
        if not sp or not mo or len(sp["t"]) < 2 or len(mo["t"]) < 10:
            continue
        sp_t, sp_pos = np.asarray(sp["t"], float), np.asarray(sp["pos"], float)
        mo_t, mo_pos = np.asarray(mo["t"], float), np.asarray(mo["pos"], float)
        order = np.argsort(mo_t, kind="stable")
        mo_t, mo_pos = mo_t[order], mo_pos[order]
        keep = np.concatenate([[True], np.diff(mo_t) > 0])
        mo_t, mo_pos = mo_t[keep], mo_pos[keep]
        sel = (mo_t >= sp_t[0]) & (mo_t <= sp_t[-1])
        if np.count_nonzero(sel) < 10:
            continue
        ty = mo_t[sel]
        out.append(Experiment(ty - ty[0], sp_pos[held_index(sp_t, ty)], mo_pos[sel], None))
    if not out:
        raise IdentifyError(f"{path}: the session has no trial with setpoints and mocap")
    return out


def load_source(path: Path, window: tuple[float, float] | None = None) -> list[Experiment]:
    """Experiments from ``path``: a ``.ulg`` file, a ``steps.npz`` (or its folder), a session."""
    path = Path(path)
    if not path.exists():
        raise IdentifyError(f"{path}: no such file or folder")
    if path.is_file() and path.suffix.lower() == ".ulg":
        return load_ulog(path, window=window)
    if path.is_file() and path.suffix == ".npz":
        return load_steps(path)
    if path.is_dir() and (path / STEPS_FILE).exists():
        return load_steps(path / STEPS_FILE)
    if path.is_dir():
        return load_session(path)
    raise IdentifyError(f"{path}: expected a .ulg file, a {STEPS_FILE} or a session folder")


# ----------------------------------------------------------------------------------- segments


def axis_segments(
    experiments: Sequence[Experiment],
    axis: int,
    dt: float,
    min_excitation: float = MIN_EXCITATION,
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Uniformly resampled (t, u, y) segments of one axis for ``fit_axis``: each (L,) with
    ``t`` from 0 every ``dt`` s, ``u`` the setpoint and ``y`` the position [m].

    Keeps experiments that stepped ``axis`` (or all axes) and whose setpoint on it moved by at
    least ``min_excitation`` metres. The held setpoint is resampled by holding, the position by
    linear interpolation.
    """
    ts, us, ys = [], [], []
    for ex in experiments:
        if ex.axis is not None and ex.axis != axis:
            continue
        u = ex.u[:, axis]
        if np.ptp(u) < min_excitation:
            continue
        t_u, y_u = idf.uniform_resample(ex.t, ex.y[:, axis], dt)
        ts.append(t_u - t_u[0])
        us.append(u[held_index(ex.t, t_u + 1e-9)])
        ys.append(y_u)
    return ts, us, ys


def excited_axes(experiments: Sequence[Experiment], min_excitation: float = MIN_EXCITATION) -> str:
    """The axes (letters of "ned") whose setpoint moves by ``min_excitation`` m somewhere."""
    axes = "".join(
        name
        for i, name in enumerate(AXES)
        if any(
            (ex.axis is None or ex.axis == i) and np.ptp(ex.u[:, i]) >= min_excitation
            for ex in experiments
        )
    )
    if not axes:
        raise IdentifyError("no recorded setpoint moves by 5 cm or more: nothing to identify")
    return axes


def _columns(path: Path, data: dict, topic: str, fields: Sequence[str]) -> np.ndarray:
    """The ``fields`` of a ULog ``topic`` as an (M, len(fields)) float array."""
    missing = [f for f in fields if f not in data[topic]]
    if missing:
        raise IdentifyError(f"{path}: topic {topic} has no field(s) {', '.join(missing)}")
    return np.column_stack([data[topic][f].astype(float) for f in fields])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [a, b) where ``mask`` (M,) is True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))
