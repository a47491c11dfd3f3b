"""The data of ``gcs report``: a recorded session read into a ReportData.

Arrays are on the session's ILC grid of N samples; positions are NED [m] on the ``ny`` learning
axes of the campaign (N-E or N-E-D), in that order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from gcs.session import Session

AXIS_NAMES = "NED"
"""Letter of each NED axis index (0 north, 1 east, 2 down)."""

SUPPORTED_VERSIONS = (1,)
"""Session format versions this report reads."""


class ReportError(RuntimeError):
    """The session cannot be reported; the message says why."""


@dataclass(frozen=True)
class TrialData:
    """One trial on the ILC grid: input ``U`` and output ``Y`` (N, ny) NED [m] on the learning
    axes (None when not recorded or on another grid), the disturbance estimate ``D_hat``
    (N, ny) [m] or None, the summary row (``e_pos`` [m], ``ratio`` and ``change`` fractions,
    ``update_ms`` [ms]) and the status ("ok" or why the trial aborted)."""

    j: int
    status: str
    U: np.ndarray | None
    Y: np.ndarray | None
    D_hat: np.ndarray | None = None
    e_pos: float | None = None
    ratio: float | None = None
    change: float | None = None
    update_ms: float | None = None

    @property
    def ok(self) -> bool:
        """The trial completed without abort."""
        return self.status == "ok"

    @property
    def has_path(self) -> bool:
        """Both ``U`` and ``Y`` are recorded."""
        return self.Y is not None and self.U is not None


@dataclass(frozen=True)
class ReportData:
    """What a report needs: output times ``t_y`` (N,) [s] of y(1..N) from u(0), ``y_desired``
    (N, ny) NED [m], the main-shape ``window`` (N,) bool, the learning ``axes`` (NED indices,
    one per column), the trials in order, the summary as stored, notes for the reader and the
    main parameters as (key, value) text."""

    name: str
    t_y: np.ndarray
    y_desired: np.ndarray
    window: np.ndarray
    axes: tuple[int, ...]
    trials: list[TrialData]
    summary: dict = field(default_factory=dict)
    format_version: int | None = None
    notes: list[str] = field(default_factory=list)
    parameters: list[tuple[str, str]] = field(default_factory=list)


def load_session(path: Path) -> ReportData:
    """Read a session folder for the report; ReportError says why it cannot (the session's
    errors name the file and the field: its JSON is type-checked and its arrays read bounded
    and checked against their layout, `gcs.session`)."""
    from gcs import session as gs

    path = Path(path)
    try:
        sess = gs.Session.open(path)
    except Exception as exc:  # the session module's errors name the problem
        raise ReportError(f"cannot read session {path}: {exc}") from exc
    return _from_session(sess, path)


def _from_session(sess: Session, path: Path) -> ReportData:
    """ReportData of an opened ``gcs.session.Session`` found at ``path``."""
    version = int(sess.format_version)
    if version not in SUPPORTED_VERSIONS:
        raise ReportError(
            f"cannot read session {path}: format_version {version}; this report reads "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))}"
        )
    try:
        records = sess.trials()
        summary = sess.summary()
        sess.events()  # read by the PX4 overlay: checked before anything is written
    except Exception as exc:
        raise ReportError(f"cannot read session {path}: {exc}") from exc
    if not records:
        raise ReportError(f"session {path} has no completed trial to report")
    notes: list[str] = []
    ref = next((r for r in records if r.Y is not None), records[0])
    names = [str(a) for a in (ref.axes or ())] or (
        ["n", "e"] if ref.U.shape[1] == 2 else ["n", "e", "d"]
    )
    axes = tuple("ned".index(a) for a in names)
    t_y = np.asarray(ref.t_y, dtype=float)
    y_desired, window = ref.y_desired, ref.window_mask
    if y_desired is None or window is None:
        y_desired, window = _desired_from_config(sess, path, notes)
    trials = []
    for r in records:
        same_grid = r.Y is None or np.shape(r.Y) == np.shape(y_desired)
        if not same_grid:
            notes.append(f"trial {r.j}: its grid differs from trial {ref.j}; not plotted")
        trials.append(
            TrialData(
                j=int(r.j),
                status=str(r.status),
                U=None if r.U is None or not same_grid else np.asarray(r.U, dtype=float),
                Y=None if r.Y is None or not same_grid else np.asarray(r.Y, dtype=float),
                D_hat=None if r.D_hat is None or not same_grid else np.asarray(r.D_hat, float),
                e_pos=r.e_pos,
                ratio=r.ratio,
                change=r.change,
                update_ms=r.update_ms,
            )
        )
    return ReportData(
        parameters=_parameters(sess),
        name=path.name,
        t_y=t_y,
        y_desired=np.asarray(y_desired, dtype=float),
        window=np.asarray(window, dtype=bool),
        axes=axes,
        trials=trials,
        summary=summary,
        format_version=version,
        notes=notes,
    )


_PARAMETER_KEYS = {
    "trajectory": ("shape", "scale", "omega", "altitude", "spline_time", "f_ilc", "stream_rate",
                   "axes", "feedforward"),
    "learner": ("algorithm", "preset", "sigma", "eta", "p0", "w_e", "w_du", "w_acc", "u_abs",
                "du_dt", "d2u_dt2"),
}  # fmt: skip


def _parameters(sess: Session) -> list[tuple[str, str]]:
    """The campaign's main parameters (like the reference's Table 4.3) and the model's source."""
    out: list[tuple[str, str]] = []
    try:
        cfg = sess.config()
    except Exception:
        return out
    for table, keys in _PARAMETER_KEYS.items():
        section = cfg.get(table)
        if not isinstance(section, dict):
            continue
        for key in keys:
            if key in section:
                out.append((f"{table}.{key}", str(section[key])))
    try:
        import tomllib

        model = sess.model_toml()
        if model:
            source = tomllib.loads(model).get("meta", {}).get("source")
            if source:
                out.append(("model", str(source)))
    except Exception:
        pass
    return out


def _desired_from_config(
    sess: Session, path: Path, notes: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Desired path (N, ny) NED [m] and window (N,) bool rebuilt from the session's
    configuration (for sessions whose trials do not store them); adds a note saying so."""
    from mission import plan
    from mission.config import load_config

    try:
        cfg = load_config(sess.config_toml())
        _, grid = plan.build_grid(cfg)
    except Exception as exc:
        raise ReportError(
            f"cannot read session {path}: the trials store no desired path and the "
            f"configuration does not rebuild it ({exc})"
        ) from exc
    notes.append("desired path rebuilt from the session's configuration")
    return np.asarray(grid.y_desired), np.asarray(grid.window_mask)
