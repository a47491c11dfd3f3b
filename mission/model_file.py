"""The identified-model file: one continuous transfer function per NED axis (setpoint -> position
closed loop) with an input delay, plus metadata such as the fit quality. TOML text in, TOML
text out (the caller reads and writes the file).

Format (`format = "kilc-model"`, `version = 1`)::

    format = "kilc-model"
    version = 1

    [meta]                       # free scalars: source, created, dt, notes, ...
    source = "gcs identify"

    [axes.n]                     # one table per axis: n, e, d (all three)
    num = [1.71]                 # numerator, highest power of s first
    den = [1.0, 1.8, 1.71]       # denominator, highest power first (strictly proper, stable)
    delay = 0.05                 # input delay [s]
    nrmse = 0.04                 # optional fit metadata (numbers or strings)
    vaf = 99.2

The default model (`default_model`) was identified on the simulated vehicle (`tools.sim` with the
mock PX4's default parameters, position steps of 0.5 m from hover, second order plus delay):
1.70 / (s^2 + 1.46 s + 1.74) with a 0.144 s delay for N and E, 5.29 / (s^2 + 4.65 s + 5.35) with a
0.044 s delay for D. Identify your own vehicle with `gcs identify` and set `model.file`.
`px4_nominal_model` is the textbook PX4 default-gain loop the project started from.

Feed-forward mode: the closed loop depends on what is sent with each setpoint
(`trajectory.feedforward`, see `mission.setpoints`): with velocity (and acceleration)
feed-forward PX4 no longer lags the setpoint, so a position-only model predicts a path the
vehicle does not fly. A file records its mode as `meta.feedforward` ("none" when absent);
`check_mode` refuses a model of another mode, and `default_model(mode)` is the shipped model
of each mode.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import tomli_w

FORMAT = "kilc-model"
VERSION = 1
AXIS_NAMES = ("n", "e", "d")
MAX_DELAY = 2.0
"""Largest accepted input delay [s]."""
FEEDFORWARD_MODES = ("none", "velocity", "velocity+acceleration")
"""Values of `meta.feedforward` (the `trajectory.feedforward` the model was identified in)."""

Scalar = float | int | str | bool


class ModelFileError(ValueError):
    """A model file is wrong: `key` is the dotted key (e.g. `axes.n.den`)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


@dataclass(frozen=True)
class AxisModel:
    """Closed loop of one axis: num, den (highest power of s first), delay [s], fit metadata."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: float
    fit: Mapping[str, Scalar] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "num", tuple(float(x) for x in np.ravel(self.num)))
            object.__setattr__(self, "den", tuple(float(x) for x in np.ravel(self.den)))
            object.__setattr__(self, "delay", float(self.delay))
        except (TypeError, ValueError):
            raise ModelFileError("axis", "num, den must be numbers and delay a number") from None
        object.__setattr__(self, "fit", dict(self.fit))
        _check_axis("axis", self)

    @property
    def tf(self) -> tuple[tuple[float, ...], tuple[float, ...], float]:
        """(num, den, delay) as `learner.LiftedModel.from_transfer_functions` takes it."""
        return self.num, self.den, self.delay

    @property
    def dc_gain(self) -> float:
        """Steady-state gain num(0) / den(0)."""
        return self.num[-1] / self.den[-1]


@dataclass(frozen=True)
class ModelFile:
    """Per-axis models keyed "n", "e", "d" and free metadata."""

    axes: Mapping[str, AxisModel]
    meta: Mapping[str, Scalar] = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = [a for a in AXIS_NAMES if a not in self.axes]
        extra = [a for a in self.axes if a not in AXIS_NAMES]
        if missing or extra:
            raise ModelFileError(
                "axes", f"needs exactly the axes n, e, d; missing {missing}, unknown {extra}"
            )

    def transfer_functions(
        self, axes: Sequence[int] | Sequence[str] = (0, 1, 2)
    ) -> list[tuple[tuple[float, ...], tuple[float, ...], float]]:
        """(num, den, delay) of the given axes (NED indices or names), in that order."""
        names = [AXIS_NAMES[a] if isinstance(a, int | np.integer) else a for a in axes]
        return [self.axes[n].tf for n in names]

    @classmethod
    def from_fits(cls, fits: Mapping[str, Any], meta: Mapping[str, Scalar] | None = None):
        """From per-axis fit objects with `num`, `den`, `delay` (e.g.
        `learner.identification.TransferFunctionFit`); their scalar attributes `structure`,
        `nrmse`, `vaf`, `n_samples`, `dt` become fit metadata when present."""
        axes = {}
        for name, fit in fits.items():
            info = {}
            for key in ("structure", "nrmse", "vaf", "n_samples", "dt"):
                value = getattr(fit, key, None)
                if isinstance(value, Scalar) and not isinstance(value, bool):
                    info[key] = value
            axes[name] = AxisModel(
                tuple(float(x) for x in fit.num),
                tuple(float(x) for x in fit.den),
                float(fit.delay),
                info,
            )
        return cls(axes=axes, meta=dict(meta or {}))

    @property
    def feedforward(self) -> str:
        """The feed-forward mode the model describes (`meta.feedforward`, "none" if absent)."""
        return str(self.meta.get("feedforward", "none"))


def check_mode(model: ModelFile, feedforward: str) -> None:
    """ModelFileError unless `model` describes flights with `feedforward` (its
    `meta.feedforward`): the learner and the deviation monitor would otherwise predict the path
    of another closed loop."""
    if feedforward not in FEEDFORWARD_MODES:
        raise ValueError(f"feedforward: must be one of {FEEDFORWARD_MODES}, got {feedforward!r}")
    if model.feedforward != feedforward:
        raise ModelFileError(
            "meta.feedforward",
            f'the model was identified with trajectory.feedforward = "{model.feedforward}", '
            f'this campaign flies "{feedforward}": identify the vehicle in this mode '
            f"(gcs identify --set trajectory.feedforward={feedforward}) or set model.file to "
            "a model of this mode",
        )


def default_model(feedforward: str = "none") -> ModelFile:
    """The shipped model of the feed-forward mode `feedforward` (see `default_model_none` and
    `default_feedforward_model`)."""
    if feedforward == "none":
        return default_model_none()
    return default_feedforward_model(feedforward)


def default_model_none() -> ModelFile:
    """The shipped model, identified on the simulated vehicle; identify your own vehicle with
    `gcs identify`.

    Fitted with `learner.identification.fit_axis` (structure "second") to 0.5 m position steps
    from hover, both directions, 5 s each, flown on `tools.sim.Simulator` with the mock PX4's
    default parameters (seed 0), rounded to three digits: N and E (one model, the vehicle is
    symmetric) 1.70 / (s^2 + 1.46 s + 1.74), delay 0.144 s (wn 1.32 rad/s, zeta 0.55, DC gain
    0.977: the fit spreads PX4's slow velocity-integrator tail over the window); D 5.29 / (s^2 +
    4.65 s + 5.35), delay 0.044 s. Both fits VAF > 99.9 %; the mock identified the same way
    (`gcs identify --sim`) gives wn 1.31, zeta 0.54, delay 0.14 s on N and E.
    Measured: this model learns the default figure-eight about three times faster than
    `px4_nominal_model` (whose 0.05 s delay is a third of the real one)."""
    ne = AxisModel((1.70,), (1.0, 1.46, 1.74), 0.144)
    d = AxisModel((5.29,), (1.0, 4.65, 5.35), 0.044)
    return ModelFile(
        axes={"n": ne, "e": ne, "d": d},
        meta={
            "source": "default: identified on the simulated vehicle (tools.sim, mock PX4 "
            "default parameters); identify your own vehicle with gcs identify",
        },
    )


def default_feedforward_model(feedforward: str) -> ModelFile:
    """The shipped model of a feed-forward mode ("velocity" or "velocity+acceleration"),
    identified on the simulated vehicle like `default_model_none` but with quintic 0.5 m steps
    of 1 s sent with their exact derivatives (`mission.setpoints.smooth_steps`), structure
    "third" (the feed-forward adds a zero), a pole faster than 100 rad/s removed (DC gain
    kept), three digits. VAF > 99.9 % on every axis.

    velocity: N, E (28.8 s + 29.3) / (s^3 + 18.0 s^2 + 25.8 s + 29.7), delay 0.083 s; D
    (4.37 s + 5.62) / (s^2 + 3.99 s + 5.60), delay 0.034 s. velocity+acceleration: N, E
    (7.01 s + 3.09) / (s^2 + 7.00 s + 3.14), delay 0.020 s (nearly 1: the vehicle flies the
    setpoint, with a slow velocity-integrator tail); D (15.3 s + 251) / (s^2 + 19.7 s + 249),
    no delay. Position-only the same vehicle lags by 0.14 s plus a 1.3 rad/s second order."""
    if feedforward == "velocity":
        ne = AxisModel((28.8, 29.3), (1.0, 18.0, 25.8, 29.7), 0.083)
        d = AxisModel((4.37, 5.62), (1.0, 3.99, 5.60), 0.034)
    elif feedforward == "velocity+acceleration":
        ne = AxisModel((7.01, 3.09), (1.0, 7.00, 3.14), 0.020)
        d = AxisModel((15.3, 251.0), (1.0, 19.7, 249.0), 0.0)
    else:
        raise ValueError(f"feedforward: must be one of {FEEDFORWARD_MODES}, got {feedforward!r}")
    return ModelFile(
        axes={"n": ne, "e": ne, "d": d},
        meta={
            "source": f"default: identified on the simulated vehicle with {feedforward} "
            "feed-forward (tools.sim, mock PX4 default parameters); identify your own vehicle "
            "with gcs identify",
            "feedforward": feedforward,
        },
    )


def px4_nominal_model() -> ModelFile:
    """PX4's default-gain closed loops as first assumed (not identified): N, E
    1.71/(s^2+1.8s+1.71), D 4/(s^2+4s+4), 0.05 s delay each."""
    ne = AxisModel((1.71,), (1.0, 1.8, 1.71), 0.05)
    d = AxisModel((4.0,), (1.0, 4.0, 4.0), 0.05)
    return ModelFile(
        axes={"n": ne, "e": ne, "d": d},
        meta={"source": "PX4 default-gain closed loops (not identified)"},
    )


def parse_model(text: str) -> ModelFile:
    """A `ModelFile` from TOML text; ModelFileError naming the key on any problem."""
    if not isinstance(text, str):
        raise ModelFileError("<model>", "expected TOML text (str)")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError("<model>", f"not valid TOML: {exc}") from None
    unknown = set(doc) - {"format", "version", "meta", "axes"}
    if unknown:
        raise ModelFileError(
            sorted(unknown)[0], "unknown key; allowed: format, version, meta, axes"
        )
    if doc.get("format") != FORMAT:
        raise ModelFileError("format", f'expected "{FORMAT}", got {doc.get("format")!r}')
    if doc.get("version") != VERSION:
        raise ModelFileError("version", f"expected {VERSION}, got {doc.get('version')!r}")
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise ModelFileError("meta", "expected a table")
    for k, v in meta.items():
        if not isinstance(v, Scalar):
            raise ModelFileError(f"meta.{k}", "expected a number, string or boolean")
    axes_doc = doc.get("axes")
    if not isinstance(axes_doc, dict):
        raise ModelFileError("axes", "expected tables [axes.n], [axes.e], [axes.d]")
    axes = {}
    for name, table in axes_doc.items():
        key = f"axes.{name}"
        if name not in AXIS_NAMES:
            raise ModelFileError(key, "unknown axis; allowed: n, e, d")
        if not isinstance(table, dict):
            raise ModelFileError(key, "expected a table")
        for req in ("num", "den", "delay"):
            if req not in table:
                raise ModelFileError(f"{key}.{req}", "missing")
        fit = {k: v for k, v in table.items() if k not in ("num", "den", "delay")}
        for k, v in fit.items():
            if not isinstance(v, Scalar):
                raise ModelFileError(f"{key}.{k}", "expected a number, string or boolean")
        num = _coefficients(f"{key}.num", table["num"])
        den = _coefficients(f"{key}.den", table["den"])
        delay = table["delay"]
        if isinstance(delay, bool) or not isinstance(delay, int | float):
            raise ModelFileError(f"{key}.delay", f"expected a number in [0, {MAX_DELAY}] s")
        try:
            axes[name] = AxisModel(num, den, float(delay), fit)
        except ModelFileError as exc:
            raise ModelFileError(key + exc.key.removeprefix("axis"), exc.message) from None
    return ModelFile(axes={n: axes[n] for n in AXIS_NAMES if n in axes}, meta=meta)


def model_to_toml(model: ModelFile) -> str:
    """TOML text of `model`; `parse_model(model_to_toml(m)) == m`."""
    doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "meta": dict(model.meta)}
    doc["axes"] = {
        name: {
            "num": list(model.axes[name].num),
            "den": list(model.axes[name].den),
            "delay": model.axes[name].delay,
            **dict(model.axes[name].fit),
        }
        for name in AXIS_NAMES
    }
    return tomli_w.dumps(doc)


def _coefficients(key: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise ModelFileError(key, "expected a non-empty list of numbers")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ModelFileError(f"{key}[{i}]", f"expected a finite number, got {v!r}")
        out.append(float(v))
    return tuple(out)


def _check_axis(key: str, m: AxisModel) -> None:
    num = np.trim_zeros(np.asarray(m.num, dtype=float), "f")
    den = np.trim_zeros(np.asarray(m.den, dtype=float), "f")
    if not (np.all(np.isfinite(m.num)) and np.all(np.isfinite(m.den))):
        raise ModelFileError(f"{key}.num", "coefficients must be finite")
    if den.size < 2:
        raise ModelFileError(f"{key}.den", "needs degree >= 1 (a dynamic system)")
    if num.size == 0:
        raise ModelFileError(f"{key}.num", "must not be all zero")
    if num.size >= den.size:
        raise ModelFileError(f"{key}.num", "the transfer function must be strictly proper")
    poles = np.roots(den)
    if np.any(poles.real >= 0):
        raise ModelFileError(f"{key}.den", f"the closed loop must be stable, poles {poles}")
    if not (math.isfinite(m.delay) and 0 <= m.delay <= MAX_DELAY):
        raise ModelFileError(f"{key}.delay", f"expected a number in [0, {MAX_DELAY}] s")
