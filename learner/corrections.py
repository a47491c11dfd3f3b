"""A library of learned input corrections per trajectory, and their transfer to another speed.

A *correction* is what learning added to the nominal input: ``C = U_learned - U_nom`` with
``U_nom = Y_d`` (the "input = desired output" convention of ``initial_input()``), time-major
``(N, n)`` [m] on the ILC input times ``t_u`` of the trajectory it was learned on. The library
keeps one correction per (trajectory key, speed); a new speed ``omega'`` starts from the
correction learned at the nearest speed, carried over by :func:`transfer` ("learn slow, then fly
fast"): ``U'_0 = Y'_d + C'``.

Time mapping: a trajectory is split at knots (``0``, start and end of the main shape, end), e.g.
spline in / figure-eight / spline out. A time ``t'`` of the new trajectory maps to the time of the
old one at the same relative position inside the same segment (piecewise linear), so the same
point of the path is matched even when the joining splines keep their duration while the shape
speeds up.

Amplitude: a feedback loop's tracking error, and hence the learned correction, grows with the
derivatives of the path, which grow with speed (velocity by ``r``, acceleration by ``r^2``,
``r = omega'/omega``). ``method="derivatives"`` (the default) fits, per axis, the correction on
the source as ``C ~ c1 Yd' + c2 Yd'' + c3 Yd'''`` (least squares; the terms of a low-order
inverse of the closed loop: lag/delay, inertia, and drag-like effects) and evaluates the fit on
the derivatives of the new path, then adds the unexplained residual, time-mapped. With
``"amplitude"`` the time-mapped correction is multiplied by the local speed ratio to a power
``exponent``; ``"time"`` only maps time.

Everything here is pure: arrays in, arrays out. A library converts to and from a flat
``{name: np.ndarray}`` dict (``to_arrays``/``from_arrays``) so it can be saved with ``np.savez``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

METHODS = ("derivatives", "amplitude", "time")


def trajectory_key(**params: Any) -> str:
    """A stable text key for a trajectory's identity *without* its speed, e.g.
    ``trajectory_key(shape="figure_eight", scale=1.0, altitude=1.5, axes="ne")`` ->
    ``"altitude=1.5;axes=ne;scale=1;shape=figure_eight"``. Numbers are written with ``%g``."""
    if "omega" in params:
        raise ValueError("omega: the speed is not part of a trajectory key")
    parts = []
    for name in sorted(params):
        value = params[name]
        if isinstance(value, float | np.floating):
            text = f"{float(value):g}"
        elif isinstance(value, list | tuple | np.ndarray):
            text = ",".join(f"{float(v):g}" for v in np.ravel(value))
        else:
            text = str(value)
        parts.append(f"{name}={text}")
    return ";".join(parts)


@dataclass(frozen=True, eq=False)
class Correction:
    """One learned correction.

    Attributes:
        key: trajectory key (see :func:`trajectory_key`).
        omega: speed parameter it was learned at [rad/s].
        t_u: (N,) ILC input times [s] (uniform, from 0).
        knots: (K,) increasing segment boundaries [s] of its trajectory, first 0, last >= t_u[-1].
        y_desired: (N, n) the nominal input ``U_nom = Y_d`` [m].
        offset: (N, n) ``U_learned - U_nom`` [m].
        iterations: learning iterations behind it.
        e_pos: error of the last trial flown with it [m] (NaN if unknown).
    """

    key: str
    omega: float
    t_u: np.ndarray
    knots: np.ndarray
    y_desired: np.ndarray
    offset: np.ndarray
    iterations: int = 0
    e_pos: float = float("nan")

    def __post_init__(self) -> None:
        t_u = _uniform_times("t_u", self.t_u)
        knots = _knots("knots", self.knots, t_u)
        yd = _signal("y_desired", self.y_desired, t_u.size)
        off = _signal("offset", self.offset, t_u.size)
        if off.shape != yd.shape:
            raise ValueError(f"offset: expected shape {yd.shape} (as y_desired), got {off.shape}")
        if not (np.isfinite(self.omega) and self.omega > 0):
            raise ValueError(f"omega: must be > 0 [rad/s], got {self.omega!r}")
        if not self.key:
            raise ValueError("key: must be a non-empty string")
        for name, arr in (("t_u", t_u), ("knots", knots), ("y_desired", yd), ("offset", off)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def from_learning(
        cls,
        key: str,
        omega: float,
        t_u: Any,
        knots: Any,
        y_desired: Any,
        U: Any,
        iterations: int = 0,
        e_pos: float = float("nan"),
    ) -> Correction:
        """The correction of a learned input ``U`` (N, n) over ``y_desired`` (N, n) [m]."""
        yd = _signal("y_desired", y_desired, np.size(t_u))
        U = _signal("U", U, np.size(t_u))
        if U.shape != yd.shape:
            raise ValueError(f"U: expected shape {yd.shape} (as y_desired), got {U.shape}")
        return cls(key, float(omega), t_u, knots, yd, U - yd, int(iterations), float(e_pos))

    @property
    def n_axes(self) -> int:
        return int(self.offset.shape[1])


def time_map(knots_src: Any, knots_dst: Any, t_dst: Any) -> np.ndarray:
    """Times [s] on the source trajectory matching times ``t_dst`` (M,) on the destination:
    piecewise linear between corresponding knots (both (K,), increasing, same K)."""
    ks = np.asarray(knots_src, dtype=float)
    kd = np.asarray(knots_dst, dtype=float)
    if ks.shape != kd.shape or ks.ndim != 1 or ks.size < 2:
        raise ValueError(f"knots_dst: expected shape {ks.shape} (as knots_src), got {kd.shape}")
    return np.interp(np.asarray(t_dst, dtype=float), kd, ks)


def speed_ratio(knots_src: Any, knots_dst: Any, t_dst: Any) -> np.ndarray:
    """Local speed-up ``r(t') = dt_src / dt_dst`` (M,) of the destination over the source at
    ``t_dst``: the ratio of the durations of the segment each time lies in."""
    ks = np.asarray(knots_src, dtype=float)
    kd = np.asarray(knots_dst, dtype=float)
    if ks.shape != kd.shape:
        raise ValueError(f"knots_dst: expected shape {ks.shape} (as knots_src), got {kd.shape}")
    seg = np.clip(
        np.searchsorted(kd, np.asarray(t_dst, dtype=float), side="right") - 1, 0, kd.size - 2
    )
    return np.diff(ks)[seg] / np.diff(kd)[seg]


def _derivatives(Y: np.ndarray, dt: float, order: int) -> list[np.ndarray]:
    """First ``order`` time derivatives (each (N, n)) of a uniformly sampled signal."""
    out, d = [], Y
    for _ in range(order):
        d = np.gradient(d, dt, axis=0, edge_order=2)
        out.append(d)
    return out


def transfer(
    correction: Correction,
    t_u: Any,
    knots: Any,
    y_desired: Any,
    method: str = "derivatives",
    exponent: float = 1.0,
    order: int = 3,
    ridge: float = 1e-6,
) -> np.ndarray:
    """The correction carried over to another trajectory (same path, another speed or ILC rate).

    Args:
        correction: the learned correction (source).
        t_u: (M,) input times [s] of the destination grid (uniform).
        knots: (K,) segment boundaries [s] of the destination trajectory (K as the source's).
        y_desired: (M, n) destination nominal input ``Y'_d`` [m].
        method: "derivatives" (fit on path derivatives, evaluate on the new path, plus the
            time-mapped residual), "amplitude" (time-mapped, times ``speed_ratio ** exponent``),
            or "time" (time-mapped only).
        exponent: power of the speed ratio for "amplitude" (1: errors proportional to speed).
        order: number of derivatives in the "derivatives" fit (1..3).
        ridge: relative Tikhonov weight of that fit (keeps it well posed on nearly flat axes).

    Returns:
        (M, n) correction ``C'`` [m]; the new initial input is ``y_desired + C'``.
    """
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    if not (1 <= int(order) <= 3):
        raise ValueError(f"order: must be 1, 2 or 3, got {order!r}")
    if not (np.isfinite(exponent)):
        raise ValueError(f"exponent: must be finite, got {exponent!r}")
    t_dst = _uniform_times("t_u", t_u)
    k_dst = _knots("knots", knots, t_dst)
    yd_dst = _signal("y_desired", y_desired, t_dst.size)
    if yd_dst.shape[1] != correction.n_axes:
        raise ValueError(
            f"y_desired: expected {correction.n_axes} axes (as the correction), "
            f"got {yd_dst.shape[1]}"
        )
    if k_dst.shape != correction.knots.shape:
        raise ValueError(
            f"knots: expected {correction.knots.size} knots (as the correction), got {k_dst.size}"
        )
    t_src = time_map(correction.knots, k_dst, t_dst)

    def mapped(X: np.ndarray) -> np.ndarray:
        return np.column_stack(
            [np.interp(t_src, correction.t_u, X[:, i]) for i in range(X.shape[1])]
        )

    if method == "time":
        return mapped(correction.offset)
    if method == "amplitude":
        r = speed_ratio(correction.knots, k_dst, t_dst) ** float(exponent)
        return mapped(correction.offset) * r[:, None]
    dt_src = float(correction.t_u[1] - correction.t_u[0])
    dt_dst = float(t_dst[1] - t_dst[0])
    d_src = _derivatives(np.asarray(correction.y_desired), dt_src, int(order))
    d_dst = _derivatives(yd_dst, dt_dst, int(order))
    out = np.empty_like(yd_dst)
    residual = np.empty_like(np.asarray(correction.offset))
    for i in range(correction.n_axes):
        X = np.column_stack([d[:, i] for d in d_src])
        c = np.asarray(correction.offset)[:, i]
        scale = np.linalg.norm(X, axis=0)
        usable = scale > 1e-9 * max(1.0, float(scale.max(initial=0.0)))
        coef = np.zeros(X.shape[1])
        if np.any(usable):
            Xs = X[:, usable] / scale[usable]
            G = Xs.T @ Xs + ridge * np.eye(Xs.shape[1])
            coef[usable] = np.linalg.solve(G, Xs.T @ c) / scale[usable]
        residual[:, i] = c - X @ coef
        out[:, i] = np.column_stack([d[:, i] for d in d_dst]) @ coef
    return out + mapped(residual)


@dataclass
class CorrectionLibrary:
    """Learned corrections by trajectory key and speed. Pure container (no files)."""

    entries: dict[str, list[Correction]] = field(default_factory=dict)

    def add(self, correction: Correction) -> None:
        """Store ``correction``, replacing one of the same key and speed."""
        items = [c for c in self.entries.get(correction.key, []) if c.omega != correction.omega]
        items.append(correction)
        items.sort(key=lambda c: c.omega)
        self.entries[correction.key] = items

    def speeds(self, key: str) -> list[float]:
        return [c.omega for c in self.entries.get(key, [])]

    def nearest(self, key: str, omega: float) -> Correction | None:
        """The correction of ``key`` learned at the speed closest to ``omega`` (in log ratio);
        ``None`` if the key is unknown."""
        items = self.entries.get(key)
        if not items:
            return None
        if not (np.isfinite(omega) and omega > 0):
            raise ValueError(f"omega: must be > 0 [rad/s], got {omega!r}")
        return min(items, key=lambda c: abs(np.log(c.omega / omega)))

    def initial_input(
        self,
        key: str,
        omega: float,
        t_u: Any,
        knots: Any,
        y_desired: Any,
        method: str = "derivatives",
        exponent: float = 1.0,
    ) -> np.ndarray | None:
        """``Y'_d + C'`` (M, n) [m] from the nearest stored speed, or ``None`` if there is none
        for ``key`` (start from scratch)."""
        src = self.nearest(key, omega)
        if src is None:
            return None
        yd = _signal("y_desired", y_desired, np.size(t_u))
        return yd + transfer(src, t_u, knots, yd, method=method, exponent=exponent)

    # ------------------------------------------------------------------ plain arrays
    def to_arrays(self) -> dict[str, np.ndarray]:
        """A flat ``{name: array}`` dict (``np.savez``-able) holding the whole library."""
        out: dict[str, np.ndarray] = {}
        i = 0
        for key in sorted(self.entries):
            for c in self.entries[key]:
                p = f"c{i:03d}_"
                out[p + "key"] = np.array(c.key)
                out[p + "omega"] = np.array(c.omega)
                out[p + "t_u"] = np.asarray(c.t_u)
                out[p + "knots"] = np.asarray(c.knots)
                out[p + "y_desired"] = np.asarray(c.y_desired)
                out[p + "offset"] = np.asarray(c.offset)
                out[p + "iterations"] = np.array(c.iterations)
                out[p + "e_pos"] = np.array(c.e_pos)
                i += 1
        out["count"] = np.array(i)
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any]) -> CorrectionLibrary:
        """Inverse of :meth:`to_arrays` (accepts an ``np.load`` result)."""
        if "count" not in arrays:
            raise ValueError("arrays: not a correction library (no 'count')")
        lib = cls()
        for i in range(int(arrays["count"])):
            p = f"c{i:03d}_"
            try:
                lib.add(
                    Correction(
                        key=str(arrays[p + "key"]),
                        omega=float(arrays[p + "omega"]),
                        t_u=np.asarray(arrays[p + "t_u"]),
                        knots=np.asarray(arrays[p + "knots"]),
                        y_desired=np.asarray(arrays[p + "y_desired"]),
                        offset=np.asarray(arrays[p + "offset"]),
                        iterations=int(arrays[p + "iterations"]),
                        e_pos=float(arrays[p + "e_pos"]),
                    )
                )
            except KeyError as exc:
                raise ValueError(f"arrays: entry {i} is missing {exc.args[0]!r}") from None
        return lib


# ---------------------------------------------------------------------- validation helpers
def _uniform_times(name: str, t: Any) -> np.ndarray:
    t = np.asarray(t, dtype=float).reshape(-1).copy()
    if t.size < 3 or not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: need at least 3 finite times, got {t.size}")
    d = np.diff(t)
    if np.any(d <= 0) or np.ptp(d) > 1e-6 * max(1.0, float(d.mean())) + 1e-9:
        raise ValueError(f"{name}: times must be uniform and increasing")
    return t


def _knots(name: str, knots: Any, t_u: np.ndarray) -> np.ndarray:
    k = np.asarray(knots, dtype=float).reshape(-1).copy()
    if k.size < 2 or not np.all(np.isfinite(k)) or np.any(np.diff(k) <= 0):
        raise ValueError(f"{name}: need at least 2 finite, strictly increasing knots")
    if abs(k[0]) > 1e-9 or k[-1] < t_u[-1] - 1e-9:
        raise ValueError(f"{name}: must start at 0 and reach t_u[-1] = {t_u[-1]:.3f} s")
    return k


def _signal(name: str, X: Any, n: int) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2 or X.shape[0] != n:
        raise ValueError(f"{name}: expected shape ({n}, n_axes), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name}: non-finite value")
    return X.copy()


def knots_of(duration: float, window: Sequence[float]) -> np.ndarray:
    """Segment boundaries ``(0, window start, window end, duration)`` [s] of a trajectory with a
    main-shape window; repeated boundaries (no spline) are dropped."""
    k = [0.0, float(window[0]), float(window[1]), float(duration)]
    out = [k[0]]
    for v in k[1:]:
        if v > out[-1] + 1e-9:
            out.append(v)
    return np.array(out)
