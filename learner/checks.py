"""Argument checks shared by the learner modules (each raises ValueError naming the argument)."""

from __future__ import annotations

from typing import Any

import numpy as np


def as_finite(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a float array, checked for NaN/inf and (optionally) its exact shape."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"{name}: contains NaN or inf (first at index {tuple(int(i) for i in bad)})"
        )
    return arr


def as_signal(name: str, value: Any, n_samples: int, n_axes: int) -> np.ndarray:
    """A time-major signal ``(N, n_axes)``; a 1-D array is accepted when ``n_axes == 1``."""
    arr = as_finite(name, value)
    if arr.ndim == 1 and n_axes == 1:
        arr = arr[:, None]
    if arr.shape != (n_samples, n_axes):
        raise ValueError(f"{name}: expected shape ({n_samples}, {n_axes}), got {arr.shape}")
    return arr


def nonnegative(name: str, value: Any) -> np.ndarray:
    """A finite array with every entry >= 0."""
    arr = as_finite(name, value)
    if np.any(arr < 0):
        raise ValueError(f"{name}: must be >= 0, got min {arr.min():g}")
    return arr


def broadcast_weight(name: str, value: Any, n_samples: int, n_axes: int) -> np.ndarray:
    """A diagonal weight as ``(N, n_axes)``: a scalar, per-axis ``(n_axes,)`` or per-sample
    ``(N, n_axes)`` (also ``(N,)`` when ``n_axes == 1``). Entries must be finite and >= 0."""
    arr = nonnegative(name, value)
    if arr.ndim == 0:
        return np.full((n_samples, n_axes), float(arr))
    if arr.shape == (n_axes,):
        return np.broadcast_to(arr, (n_samples, n_axes)).copy()
    if arr.shape == (n_samples,) and n_axes == 1:
        return arr[:, None].copy()
    if arr.shape == (n_samples, n_axes):
        return arr.copy()
    raise ValueError(
        f"{name}: expected a scalar, ({n_axes},) per axis or ({n_samples}, {n_axes}) per sample, "
        f"got shape {arr.shape}"
    )
