"""Learning performance indicators (eq. 3.2, Tables 3.3 / 4.5).

``e_pos_j`` is the mean Euclidean norm of the per-sample position error::

    e_pos = 1/N sum_k sqrt(dx(k)^2 + dy(k)^2 + dz(k)^2)      [m]

The reference's eq. 3.2 writes ``sqrt(dx + dy + dz)`` (squares missing) and equates it with
``1/N ||E||_2``, which is a different quantity (the norm of the whole lifted error, scaling with
sqrt(N)); both are wrong, the mean per-sample distance above is what is meant and used here.

``window`` restricts a metric to part of the trial (e.g. the figure-eight without its splines):
a boolean mask ``(N,)`` or an index ``slice``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from learner.checks import as_finite


def _error(y: Any, y_desired: Any, window: Any) -> np.ndarray:
    y = as_finite("y", y)
    yd = as_finite("y_desired", y_desired)
    if y.ndim == 1:
        y = y[:, None]
    if yd.ndim == 1:
        yd = yd[:, None]
    if y.ndim != 2 or y.shape != yd.shape:
        raise ValueError(f"y: shape {y.shape} does not match y_desired {yd.shape}")
    e = y - yd
    if window is None:
        return e
    if isinstance(window, slice):
        e = e[window]
    else:
        mask = np.asarray(window)
        if mask.dtype != bool or mask.shape != (e.shape[0],):
            raise ValueError(f"window: expected a slice or a boolean mask ({e.shape[0]},)")
        e = e[mask]
    if e.shape[0] == 0:
        raise ValueError("window: selects no samples")
    return e


def position_error(y: Any, y_desired: Any, window: Any = None) -> float:
    """``e_pos`` [m]: mean over samples of the Euclidean norm of ``y - y_desired`` ``(N, ny)``."""
    e = _error(y, y_desired, window)
    return float(np.mean(np.linalg.norm(e, axis=1)))


def per_axis(y: Any, y_desired: Any, window: Any = None) -> dict[str, np.ndarray]:
    """RMS and maximum absolute error per axis: ``{"rms": (ny,), "max": (ny,)}`` [m]."""
    e = _error(y, y_desired, window)
    return {"rms": np.sqrt(np.mean(e**2, axis=0)), "max": np.max(np.abs(e), axis=0)}


def learning_table(e_pos: list[float]) -> list[dict[str, Any]]:
    """Rows ``{"j", "e_pos", "ratio", "change"}`` with ``ratio = e_pos_j / e_pos_0`` and
    ``change = (e_pos_j - e_pos_{j-1}) / e_pos_{j-1}`` (``None`` for j = 0). The reference's text
    (section 3.2) divides by ``e_pos_j``, but its Table 3.3 numbers (e.g. -83.5 % from 100 to
    16.6) divide by ``e_pos_{j-1}``, as here."""
    values = as_finite("e_pos", e_pos)
    if values.ndim != 1 or values.size == 0:
        raise ValueError("e_pos: expected a non-empty list of floats")
    if np.any(values < 0):
        raise ValueError("e_pos: values must be >= 0")
    rows = []
    for j, v in enumerate(values):
        ratio = float(v / values[0]) if values[0] > 0 else float("nan")
        change = None
        if j > 0:
            prev = values[j - 1]
            change = float((v - prev) / prev) if prev > 0 else float("nan")
        rows.append({"j": j, "e_pos": float(v), "ratio": ratio, "change": change})
    return rows
