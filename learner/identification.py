"""Black-box identification of a position-setpoint -> position transfer function per axis.

The reference (sections 3.1.6 and 4.2) identified the closed-loop vehicle from position steps on
each axis, one at a time, with MATLAB's identification toolbox. This module does the same with
scipy for one axis at a time:

    y(t) = b_i + K * G0(s) e^{-s T} (u(t) - u_i(0))

for every experiment segment i (a step or doublet flown from rest), with a per-segment offset
``b_i`` (hover position; it absorbs steady biases), a shared static gain ``K``, a shared delay
``T`` and the unit-gain shape ``G0`` of one of these structures:

- ``"first"``:  G0 = 1 / (tau s + 1)
- ``"second"``: G0 = wn^2 / (s^2 + 2 zeta wn s + wn^2)              (default)
- ``"third"``:  G0 = (tz s + 1) / ((tau s + 1)(s^2/wn^2 + 2 zeta s/wn + 1))

``K`` and the offsets are always eliminated by linear least squares (variable projection), so
the fit never starts from a bad gain. The delay is found robustly: a grid over
``[0, delay_max]`` for several start shapes (the delayed responses are shifts of one
simulation, so the grid is cheap), then a bounded ``scipy.optimize.least_squares`` over shape
and delay jointly from the best grid points, then the grid once more around the optimum shape
to catch a delay local minimum. Simulation uses the first-order-hold discretisation of the
transfer function (exact for piecewise-linear inputs, which is what ``scipy.signal.lsim``
assumes) and ``scipy.signal.lfilter``, with the fractional delay applied to the input by linear
interpolation.

Signals are one-dimensional arrays ``(N,)`` on a uniform time grid ``t`` [s]; setpoints ``u`` and
positions ``y`` in metres. Transfer functions are ``(num, den)`` coefficient tuples in descending
powers of s (scipy / python-control convention) plus a pure delay in seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, signal

STRUCTURES = ("first", "second", "third")
"""Model structures understood by :func:`fit_axis`."""

# Shape-parameter vectors x per structure (logs keep positive parameters positive and scaled).
_BOUNDS = {
    "first": ([np.log(1e-3)], [np.log(100.0)]),
    "second": ([np.log(0.05), 0.05], [np.log(200.0), 5.0]),
    "third": ([np.log(0.05), 0.05, np.log(1e-3), -2.0], [np.log(200.0), 5.0, np.log(20.0), 5.0]),
}
_STARTS = {
    "first": [[np.log(0.1)], [np.log(0.5)], [np.log(2.0)]],
    "second": [[np.log(w), z] for w in (0.7, 2.0, 6.0) for z in (0.5, 1.0)],
    "third": [[np.log(w), 0.8, np.log(0.05), 0.0] for w in (1.0, 3.0)],
}
_MIN_SAMPLES = 10


@dataclass(frozen=True)
class TransferFunctionFit:
    """One identified axis: ``num/den`` (descending powers of s), ``delay`` [s] and fit quality.

    ``nrmse`` is ||y - y_hat|| / ||y - mean(y)|| (a fraction, 0 is perfect; MATLAB's ``compare``
    shows ``100 (1 - nrmse)``), ``vaf`` the variance accounted for in percent, both over all
    segments with each segment centred on its own mean. ``params`` holds the physical parameters
    of the structure (``K``, ``wn`` [rad/s], ``zeta``, ``tau`` [s], ``tz`` [s]), ``offsets`` the
    per-segment output offsets ``b_i`` [m].
    """

    structure: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: float
    params: dict[str, float]
    nrmse: float
    vaf: float
    n_samples: int
    dt: float
    offsets: tuple[float, ...] = field(default=())

    @property
    def tf(self) -> tuple[tuple[float, ...], tuple[float, ...], float]:
        """``(num, den, delay)`` as the model file and ``LiftedModel`` take it."""
        return self.num, self.den, self.delay


def simulate(
    num: Sequence[float], den: Sequence[float], delay: float, t: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Response ``(N,)`` of ``num/den e^{-s delay}`` to ``u`` ``(N,)`` on the uniform grid ``t``.

    The system starts at rest with zero input (deviation variables); before ``t[0]`` the input
    is taken as ``u[0]``. ``u`` is interpolated linearly between samples.
    """
    t, u = _check_signal_pair(t, u, "u")
    dt = _uniform_dt(t)
    if not np.isfinite(delay) or delay < 0:
        raise ValueError(f"delay must be a finite number >= 0 s, got {delay!r}")
    num_a = np.atleast_1d(np.asarray(num, dtype=float))
    den_a = np.atleast_1d(np.asarray(den, dtype=float))
    if den_a.size == 0 or den_a[0] == 0 or not np.all(np.isfinite(den_a)):
        raise ValueError(f"den must be finite with a non-zero leading coefficient, got {den!r}")
    if num_a.size > den_a.size or not np.all(np.isfinite(num_a)):
        raise ValueError(f"num must be finite and of degree <= den, got num={num!r} den={den!r}")
    return _simulate(num_a, den_a, delay, t, u, dt)


def predict(
    fit: TransferFunctionFit | tuple[Sequence[float], Sequence[float], float],
    t: np.ndarray,
    u: np.ndarray,
    y0: float,
) -> np.ndarray:
    """Predicted position ``(N,)`` [m] for a segment flown from rest at ``y0`` with setpoints ``u``.

    ``y_hat = y0 + G(s) e^{-sT} (u - u[0])``: the model of :func:`fit_axis` with the offset set to
    the measured initial position. ``fit`` is a fit or a ``(num, den, delay)`` triple.
    """
    num, den, delay = fit.tf if isinstance(fit, TransferFunctionFit) else fit
    t, u = _check_signal_pair(t, u, "u")
    return float(y0) + simulate(num, den, delay, t, u - u[0])


def nrmse(y: np.ndarray | Sequence[np.ndarray], y_hat: np.ndarray | Sequence[np.ndarray]) -> float:
    """Normalised RMS error ||y - y_hat|| / ||y - mean(y)|| (fraction), per-segment centring."""
    ys, hs = _as_segments(y), _as_segments(y_hat)
    num = sum(float(np.sum((a - b) ** 2)) for a, b in zip(ys, hs, strict=True))
    den = sum(float(np.sum((a - a.mean()) ** 2)) for a in ys)
    if den <= 0:
        raise ValueError("y has no variation: NRMSE is undefined")
    return float(np.sqrt(num / den))


def vaf(y: np.ndarray | Sequence[np.ndarray], y_hat: np.ndarray | Sequence[np.ndarray]) -> float:
    """Variance accounted for, percent: 100 (1 - var(y - y_hat) / var(y)), per-segment centring."""
    ys, hs = _as_segments(y), _as_segments(y_hat)
    res = [a - b for a, b in zip(ys, hs, strict=True)]
    num = sum(float(np.sum((r - r.mean()) ** 2)) for r in res)
    den = sum(float(np.sum((a - a.mean()) ** 2)) for a in ys)
    if den <= 0:
        raise ValueError("y has no variation: VAF is undefined")
    return float(100.0 * (1.0 - num / den))


def fit_axis(
    t: np.ndarray | Sequence[np.ndarray],
    u: np.ndarray | Sequence[np.ndarray],
    y: np.ndarray | Sequence[np.ndarray],
    structure: str = "second",
    delay_max: float = 0.5,
    delay_step: float | None = None,
) -> TransferFunctionFit:
    """Fit ``K G0(s) e^{-sT}`` (see the module docstring) to step/doublet data of one axis.

    ``t``, ``u``, ``y``: one segment as arrays ``(N,)`` (uniform ``t`` [s], setpoint and measured
    position [m]) or several segments as equal-length sequences of such arrays, each flown from
    rest (the sampling interval must agree between segments). ``delay_max`` [s] bounds the
    delay search, ``delay_step`` [s] is the grid spacing (default: the sampling interval, at
    most 25 grid points). Raises ``ValueError`` naming the offending argument.
    """
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {STRUCTURES}, got {structure!r}")
    if not np.isfinite(delay_max) or delay_max < 0:
        raise ValueError(f"delay_max must be a finite number >= 0 s, got {delay_max!r}")
    segs = _prepare_segments(t, u, y)
    dt = _uniform_dt(segs[0][0])
    for ts, _, _ in segs[1:]:
        if not np.isclose(_uniform_dt(ts), dt, rtol=1e-6, atol=0.0):
            raise ValueError("t: every segment must have the same sampling interval")
    if delay_step is None:
        delay_step = max(dt, delay_max / 25.0)
    if not np.isfinite(delay_step) or delay_step <= 0:
        raise ValueError(f"delay_step must be a finite number > 0 s, got {delay_step!r}")
    problem = _Problem(structure, segs, dt)
    delays = np.arange(0.0, delay_max + 0.5 * delay_step, delay_step) if delay_max > 0 else [0.0]
    # 1. Grid over the delay with the inner linear least squares (K, offsets) for every start
    #    shape: one simulation per start, the delays are shifts of its response.
    candidates = []
    for x0 in _STARTS[structure]:
        x0 = np.asarray(x0, dtype=float)
        g0 = problem.shapes(x0, 0.0)
        costs = [float(np.sum(problem.linear(problem.shift(g0, d))[1] ** 2)) for d in delays]
        i = int(np.argmin(costs))
        candidates.append((costs[i], x0, float(delays[i])))
    candidates.sort(key=lambda c: c[0])
    # 2. Joint bounded least squares over shape and delay from the best grid points.
    best = None
    for _, x0, d0 in candidates[:3]:
        x, cost = problem.solve_joint(x0, d0, delay_max)
        if best is None or cost < best[0]:
            best = (cost, x)
    # 3. The delay grid again around the optimum shape guards against a local minimum in the
    #    delay (e.g. one oscillation period off), then a last joint polish.
    cost, x = best
    g = problem.shapes(x[:-1], 0.0)
    costs = [float(np.sum(problem.linear(problem.shift(g, d))[1] ** 2)) for d in delays]
    i = int(np.argmin(costs))
    if costs[i] < cost * (1 - 1e-6) and abs(delays[i] - x[-1]) > delay_step:
        x, cost = problem.solve_joint(x[:-1], float(delays[i]), delay_max)
    return problem.result(float(x[-1]), x[:-1])


def uniform_resample(
    t: np.ndarray, x: np.ndarray, dt: float, max_gap: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Linear resampling of irregular samples ``x`` ``(M,)`` or ``(M, k)`` at times ``t`` ``(M,)``.

    Returns ``(t_u (N,), x_u (N,) or (N, k))`` on ``t[0] + k dt`` within ``[t[0], t[-1]]``.
    Raises ``ValueError`` if ``t`` is not increasing or a gap exceeds ``max_gap`` [s].
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"t must be a 1-D array with at least 2 samples, got shape {t.shape}")
    if x.shape[0] != t.size:
        raise ValueError(f"x must have {t.size} rows like t, got shape {x.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t must be finite and strictly increasing")
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite number > 0 s, got {dt!r}")
    if max_gap is not None:
        gaps = np.diff(t)
        k = int(np.argmax(gaps))
        if gaps[k] > max_gap:
            raise ValueError(
                f"t: gap of {gaps[k]:.3f} s at t={t[k]:.3f} s exceeds max_gap={max_gap} s"
            )
    n = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    t_u = t[0] + dt * np.arange(n)
    if x.ndim == 1:
        return t_u, np.interp(t_u, t, x)
    return t_u, np.column_stack([np.interp(t_u, t, x[:, i]) for i in range(x.shape[1])])


# --------------------------------------------------------------------------------------------
# internals


class _Problem:
    """The separable least-squares problem of one axis (all segments)."""

    def __init__(self, structure: str, segs: list[tuple[np.ndarray, ...]], dt: float) -> None:
        self.structure = structure
        self.segs = segs
        self.dt = dt
        self.y = np.concatenate([s[2] for s in segs])
        n_seg = len(segs)
        self.offset_cols = np.zeros((self.y.size, n_seg))
        start = 0
        for i, s in enumerate(segs):
            self.offset_cols[start : start + s[0].size, i] = 1.0
            start += s[0].size
        self.bounds = _BOUNDS[structure]

    def shapes(self, x: np.ndarray, delay: float) -> np.ndarray:
        """Stacked unit-gain responses of all segments to their input steps, delayed."""
        num, den = _unit_tf(self.structure, x)
        g = np.concatenate(
            [_simulate(num, den, 0.0, ts, us - us[0], self.dt) for ts, us, _ in self.segs]
        )
        return self.shift(g, delay) if delay > 0 else g

    def shift(self, g: np.ndarray, delay: float) -> np.ndarray:
        """Stacked responses ``g`` delayed by ``delay`` s (zero before; each segment at rest)."""
        if delay <= 0:
            return g
        out = np.empty_like(g)
        start = 0
        for ts, _, _ in self.segs:
            n = ts.size
            out[start : start + n] = np.interp(ts - delay, ts, g[start : start + n], left=0.0)
            start += n
        return out

    def linear(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K and offsets, residual) of the inner linear least squares for shape response g."""
        cols = np.column_stack([g, self.offset_cols])
        beta, *_ = np.linalg.lstsq(cols, self.y, rcond=None)
        return beta, self.y - cols @ beta

    def solve_joint(
        self, x0: np.ndarray, delay0: float, delay_max: float
    ) -> tuple[np.ndarray, float]:
        """Bounded least squares over (shape parameters, delay); returns (x with the delay
        last, cost)."""
        lo, hi = (np.asarray(b, dtype=float) for b in self.bounds)
        lo = np.append(lo, 0.0)
        hi = np.append(hi, max(delay_max, 1e-9))
        z0 = np.clip(np.append(np.asarray(x0, dtype=float), delay0), lo + 1e-9, hi - 1e-9)

        def residual(z: np.ndarray) -> np.ndarray:
            return self.linear(self.shapes(z[:-1], z[-1]))[1]

        res = optimize.least_squares(residual, z0, bounds=(lo, hi), method="trf")
        return res.x, float(np.sum(res.fun**2))

    def result(self, delay: float, x: np.ndarray) -> TransferFunctionFit:
        g = self.shapes(x, delay)
        beta, _ = self.linear(g)
        gain = float(beta[0])
        offsets = tuple(float(b) for b in beta[1:])
        y_hat_all = self.y - self.linear(g)[1]
        sizes = np.cumsum([s[0].size for s in self.segs])[:-1]
        ys = np.split(self.y, sizes)
        hs = np.split(y_hat_all, sizes)
        num, den = _unit_tf(self.structure, x)
        params = _physical_params(self.structure, x)
        params["K"] = gain
        return TransferFunctionFit(
            structure=self.structure,
            num=tuple(float(v) for v in gain * num),
            den=tuple(float(v) for v in den),
            delay=float(delay),
            params=params,
            nrmse=nrmse(ys, hs),
            vaf=vaf(ys, hs),
            n_samples=int(self.y.size),
            dt=float(self.dt),
            offsets=offsets,
        )


def _unit_tf(structure: str, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit-gain ``(num, den)`` of the structure for shape parameters ``x``."""
    if structure == "first":
        tau = np.exp(x[0])
        return np.array([1.0 / tau]), np.array([1.0, 1.0 / tau])
    wn, zeta = np.exp(x[0]), x[1]
    second = np.array([1.0, 2.0 * zeta * wn, wn**2])
    if structure == "second":
        return np.array([wn**2]), second
    tau, tz = np.exp(x[2]), x[3]
    den = np.polymul([tau, 1.0], second / wn**2)
    return np.array([tz, 1.0]) / den[0], den / den[0]


def _physical_params(structure: str, x: np.ndarray) -> dict[str, float]:
    if structure == "first":
        return {"tau": float(np.exp(x[0]))}
    out = {"wn": float(np.exp(x[0])), "zeta": float(x[1])}
    if structure == "third":
        out.update(tau=float(np.exp(x[2])), tz=float(x[3]))
    return out


def _simulate(
    num: np.ndarray, den: np.ndarray, delay: float, t: np.ndarray, u: np.ndarray, dt: float
) -> np.ndarray:
    u_d = np.interp(t - delay, t, u, left=u[0]) if delay > 0 else u
    b, a = _foh_tf(num, den, dt)
    return signal.lfilter(b, a, u_d)


def _foh_tf(num: np.ndarray, den: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """First-order-hold discretisation of ``num/den`` as a z^-1 polynomial pair ``(b, a)``.

    The same result as ``scipy.signal.cont2discrete(..., method="foh")`` at a fraction of its
    cost (the fit calls this hundreds of times): block matrix exponential of the controllable
    canonical form, then the transfer function from the first Markov parameters.
    """
    a_c = np.asarray(den, dtype=float) / den[0]
    n = a_c.size - 1
    b_c = np.zeros(n + 1)
    b_c[n + 1 - len(num) :] = np.asarray(num, dtype=float) / den[0]
    A = np.zeros((n, n))
    A[0, :] = -a_c[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (b_c[1:] - b_c[0] * a_c[1:]).reshape(1, n)
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = A * dt
    M[:n, n : n + 1] = B * dt
    M[n, n + 1] = 1.0
    E = _expm_small(M)
    Ad, g1, g2 = E[:n, :n], E[:n, n : n + 1], E[:n, n + 1 : n + 2]
    Bd = Ad @ g2 + (g1 - g2)
    Dd = float((C @ g2)[0, 0]) + b_c[0]
    a_d = np.real(np.poly(np.linalg.eigvals(Ad)))
    h = np.empty(n + 1)
    h[0] = Dd
    x = Bd
    for k in range(1, n + 1):
        h[k] = float((C @ x)[0, 0])
        x = Ad @ x
    return np.convolve(a_d, h)[: n + 1], a_d


def _expm_small(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix by scaling and squaring a Taylor series.

    ``scipy.linalg.expm`` calls into threaded LAPACK, which costs milliseconds per call for a
    4 x 4 matrix on a busy machine; this stays in numpy and is accurate to rounding for the
    norms met here (||M|| is scaled below 0.5, 18 terms).
    """
    norm = float(np.max(np.sum(np.abs(M), axis=1)))
    squarings = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = M / 2.0**squarings
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 19):
        term = term @ X / k
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def _check_signal_pair(t: np.ndarray, x: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or t.size < _MIN_SAMPLES:
        raise ValueError(
            f"t must be a 1-D array with at least {_MIN_SAMPLES} samples, got shape {t.shape}"
        )
    if x.shape != t.shape:
        raise ValueError(f"{name} must have the shape of t {t.shape}, got {x.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t must be finite")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return t, x


def _uniform_dt(t: np.ndarray) -> float:
    steps = np.diff(t)
    dt = float(np.mean(steps))
    if dt <= 0 or np.max(np.abs(steps - dt)) > 1e-6 * max(1.0, abs(dt)) + 1e-3 * dt:
        raise ValueError("t must be uniformly spaced and increasing (resample it first)")
    return dt


def _as_segments(x: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    if isinstance(x, np.ndarray) and x.ndim == 1:
        return [x.astype(float)]
    return [np.asarray(s, dtype=float).ravel() for s in x]


def _prepare_segments(
    t: np.ndarray | Sequence[np.ndarray],
    u: np.ndarray | Sequence[np.ndarray],
    y: np.ndarray | Sequence[np.ndarray],
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    single = isinstance(t, np.ndarray) and np.ndim(t) == 1
    ts = [t] if single else list(t)
    us = [u] if single else list(u)
    ys = [y] if single else list(y)
    if not ts:
        raise ValueError("t: at least one segment is needed")
    if not (len(ts) == len(us) == len(ys)):
        raise ValueError(
            f"t, u and y must hold the same number of segments, got {len(ts)}, {len(us)}, {len(ys)}"
        )
    segs = []
    for ti, ui, yi in zip(ts, us, ys, strict=True):
        ti, ui = _check_signal_pair(ti, ui, "u")
        _, yi = _check_signal_pair(ti, yi, "y")
        _uniform_dt(ti)
        segs.append((ti, ui, yi))
    if all(np.ptp(s[1]) < 1e-9 for s in segs):
        raise ValueError("u has no excitation: the setpoint never changes (need steps)")
    return segs
