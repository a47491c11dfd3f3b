"""The fit of `gcs identify`: one transfer function per axis from setpoint to position
(:func:`learner.identification.fit_axis`), its table, the model file (:mod:`mission.model_file`,
the file ``[model] file`` of ``gcs fly`` loads) and the current model's error on the same data.
"""

from __future__ import annotations

from collections.abc import Sequence

from gcs.identify.data import AXES, Experiment, IdentifyError, axis_segments
from learner import identification as idf

__all__ = [
    "compare_current", "fit_experiments", "fit_table", "fitted_meta", "model_mode", "model_toml",
]  # fmt: skip


def fit_experiments(
    experiments: Sequence[Experiment],
    axes: str = AXES,
    structure: str = "second",
    dt: float = 0.02,
    delay_max: float = 0.5,
) -> dict[str, idf.TransferFunctionFit]:
    """Fit every axis in ``axes`` (letters of "ned") on segments resampled every ``dt`` s, the
    delay searched up to ``delay_max`` s; raises IdentifyError for an unexcited axis."""
    fits = {}
    for name in axes:
        i = AXES.index(name)
        ts, us, ys = axis_segments(experiments, i, dt)
        if not ts:
            raise IdentifyError(
                f"axis {name.upper()}: no experiment moves its setpoint (need a step of >= 5 cm)"
            )
        fits[name] = idf.fit_axis(ts, us, ys, structure=structure, delay_max=delay_max)
    return fits


def fit_table(fits: dict[str, idf.TransferFunctionFit]) -> str:
    """A plain-text table of the fits: one line per axis (gain, rad/s, s)."""
    lines = [f"{'axis':<5}{'K':>7}{'wn':>8}{'zeta':>7}{'tau':>7}{'delay':>8}{'NRMSE':>8}{'VAF':>8}"]
    for name, f in fits.items():
        p = f.params

        def col(key: str, width: int, p: dict = p) -> str:
            return f"{p[key]:>{width}.3f}" if key in p else f"{'-':>{width}}"

        lines.append(
            f"{name.upper():<5}{col('K', 7)}{col('wn', 8)}{col('zeta', 7)}{col('tau', 7)}"
            f"{f.delay:>8.3f}{f.nrmse:>8.3f}{f.vaf:>7.1f}%"
        )
    return "\n".join(lines)


def model_toml(
    fits: dict[str, idf.TransferFunctionFit],
    source: str,
    base_text: str | None = None,
    feedforward: str = "none",
) -> str:
    """The model file text (``mission.model_file``) for ``fits`` identified in the mode
    ``feedforward`` (``meta.feedforward``); axes not fitted keep the model of ``base_text`` (a
    model file of the same mode) or the default model of the mode. Fit metadata per axis:
    structure, nrmse, vaf, n_samples, dt and the physical parameters."""
    from mission import model_file as mf

    base = mf.parse_model(base_text) if base_text else mf.default_model(feedforward)
    if len(fits) < 3:
        mf.check_mode(base, feedforward)
    axes = dict(base.axes)
    for name, fit in fits.items():
        info = dict(fitted_meta(fit))
        axes[name] = mf.AxisModel(fit.num, fit.den, fit.delay, info)
    meta = {
        "source": f"gcs identify from {source}",
        "fitted_axes": "".join(fits),
        "kept_axes_from": "" if len(fits) == 3 else str(base.meta.get("source", "default")),
        "feedforward": feedforward,
    }
    return mf.model_to_toml(mf.ModelFile(axes=axes, meta=meta))


def fitted_meta(fit: idf.TransferFunctionFit) -> dict[str, float | int | str]:
    """Scalar metadata of one fit for the model file."""
    info: dict[str, float | int | str] = {
        "structure": fit.structure,
        "nrmse": round(fit.nrmse, 6),
        "vaf": round(fit.vaf, 4),
        "n_samples": fit.n_samples,
        "dt": round(fit.dt, 9),
    }
    info.update({k: round(v, 6) for k, v in fit.params.items()})
    return info


def compare_current(
    experiments: Sequence[Experiment],
    fits: dict[str, idf.TransferFunctionFit],
    base_text: str | None,
    dt: float,
    feedforward: str = "none",
) -> str:
    """One line: the NRMSE of the current model (``base_text``, or the default model of the
    mode ``feedforward``) on the same data resampled every ``dt`` s, per fitted axis."""
    from mission import model_file as mf

    base = mf.parse_model(base_text) if base_text else mf.default_model(feedforward)
    parts = []
    for name in fits:
        ts, us, ys = axis_segments(experiments, AXES.index(name), dt)
        pred = [
            idf.predict(base.axes[name].tf, t, u, y[0]) for t, u, y in zip(ts, us, ys, strict=True)
        ]
        parts.append(f"{name.upper()} {idf.nrmse(ys, pred):.3f}")
    return f"current model ({base.meta.get('source', 'model file')}): NRMSE " + ", ".join(parts)


def model_mode(model_text: str) -> str:
    """The feed-forward mode a model file was identified in."""
    from mission import model_file as mf

    return mf.parse_model(model_text).feedforward
