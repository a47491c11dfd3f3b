"""The matplotlib figures of ``gcs report`` and how they are saved (PNG and SVG).

Times are seconds from u(0) on the ILC grid, positions NED [m]; figures are built on
``matplotlib.figure.Figure`` (no pyplot, no display needed).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from gcs.report.data import AXIS_NAMES, ReportData, TrialData

_COLORS = ["#1f5fbf", "#2ca02c", "#d62728", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]


def _color(k: int) -> str:
    return _COLORS[k % len(_COLORS)]


def save_figure(fig: Figure, out: Path, stem: str) -> list[str]:
    """Save ``fig`` as ``out/<stem>.png`` (120 dpi) and ``.svg`` (no date, so reproducible),
    each through a temporary file; returns the file names written."""
    names = []
    for ext in ("png", "svg"):
        path = out / f"{stem}.{ext}"
        tmp = out / f".{stem}.tmp.{ext}"
        fig.savefig(tmp, dpi=120, format=ext, metadata={"Date": None} if ext == "svg" else None)
        tmp.replace(path)
        names.append(path.name)
    return names


def figure_paths(data: ReportData) -> Figure | None:
    """N-E paths of every trial over the desired path: whole trajectory and window only (None
    unless both N and E are learning axes)."""
    if not {0, 1} <= set(data.axes):
        return None
    i_n, i_e = data.axes.index(0), data.axes.index(1)
    fig = Figure(figsize=(11, 5), layout="constrained")
    for ax, sel, title in (
        (fig.add_subplot(1, 2, 1), np.ones_like(data.window, dtype=bool), "whole trajectory"),
        (fig.add_subplot(1, 2, 2), data.window, "main shape only"),
    ):
        ax.plot(data.y_desired[sel, i_e], data.y_desired[sel, i_n], "k--", lw=1.5, label="desired")
        for k, tr in enumerate(data.trials):
            if tr.Y is None:
                continue
            style = "-" if tr.ok else ":"
            ax.plot(
                tr.Y[sel, i_e],
                tr.Y[sel, i_n],
                style,
                color=_color(k),
                lw=1.2,
                label=f"j = {tr.j}" + ("" if tr.ok else " (aborted)"),
            )
        ax.set_xlabel("East [m]")
        ax.set_ylabel("North [m]")
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    fig.axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{data.name}: N-E paths")
    return fig


def _shown_trials(trials: Sequence[TrialData], first: int = 4) -> list[TrialData]:
    """The first ``first`` trials and the last one (the reference's Figures 3.18-3.20)."""
    shown = list(trials[:first])
    if len(trials) > first:
        shown.append(trials[-1])
    return shown


def _shade_window(ax: Axes, t: np.ndarray, window: np.ndarray) -> None:
    """Shade the span of ``t`` (N,) [s] where ``window`` (N,) bool is set."""
    idx = np.flatnonzero(window)
    if idx.size:
        ax.axvspan(t[idx[0]], t[idx[-1]], color="#fff2b3", alpha=0.6, lw=0, zorder=0)


def figure_axis(data: ReportData, axis: int) -> Figure | None:
    """Input, output and desired position over time on NED axis ``axis`` (0 N, 1 E, 2 D; one of
    ``data.axes``) for the shown trials (None when no trial recorded a path). The input is
    drawn at its times u(0..N-1), one sample before the outputs y(1..N)."""
    col = data.axes.index(axis)
    shown = _shown_trials([tr for tr in data.trials if tr.has_path])
    if not shown:
        return None
    fig = Figure(figsize=(10, 2.1 * len(shown) + 0.6), layout="constrained")
    axs = fig.subplots(len(shown), 1, sharex=True, squeeze=False)[:, 0]
    for ax, tr in zip(axs, shown, strict=True):
        _shade_window(ax, data.t_y, data.window)
        t_u = data.t_y - (data.t_y[1] - data.t_y[0] if data.t_y.size > 1 else 0.0)
        ax.plot(t_u, tr.U[:, col], color="#d62728", lw=1.1, label="input U_j")
        ax.plot(data.t_y, tr.Y[:, col], color="#1f5fbf", lw=1.1, label="output Y_j")
        ax.plot(data.t_y, data.y_desired[:, col], "k--", lw=1.0, label="desired")
        ax.set_ylabel(f"{AXIS_NAMES[axis]} [m]")
        ax.set_title(f"j = {tr.j}" + ("" if tr.ok else f" ({tr.status})"), fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
    axs[0].legend(loc="upper right", fontsize=8, ncols=3)
    axs[-1].set_xlabel("time from u(0) [s] (shaded: main-shape window)")
    fig.suptitle(f"{data.name}: {AXIS_NAMES[axis]} position over the trials")
    return fig


def figure_learning_curve(rows: Sequence[dict], name: str) -> Figure:
    """e_pos_j [m] and e_pos_j / e_pos_0 [%] per trial, whole trajectory and window, from the
    rows of the learning table (``gcs.report.report.learning_rows``)."""
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for traj, style, label in (("whole", "o-", "whole trajectory"), ("window", "s--", "window")):
        rs = [r for r in rows if r["trajectory"] == traj and r["e_pos"] is not None]
        js = [r["j"] for r in rs]
        ax1.plot(js, [r["e_pos"] for r in rs], style, label=label)
        ax2.plot(
            js,
            [100 * r["ratio"] if r["ratio"] is not None else np.nan for r in rs],
            style,
            label=label,
        )
    ax1.set_ylabel("e_pos [m]")
    ax2.set_ylabel("e_pos_j / e_pos_0 [%]")
    for ax in (ax1, ax2):
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel("iteration j")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.xaxis.get_major_locator().set_params(integer=True)
    fig.suptitle(f"{name}: learning curve (mean position error, eq. 3.2)")
    return fig


def figure_disturbance(data: ReportData) -> Figure | None:
    """The Kalman disturbance estimate D_hat_j [m] per learning axis over time (None when no
    trial kept one)."""
    trials = [tr for tr in data.trials if tr.D_hat is not None]
    if not trials:
        return None
    fig = Figure(figsize=(10, 2.2 * len(data.axes) + 0.6), layout="constrained")
    axs = fig.subplots(len(data.axes), 1, sharex=True, squeeze=False)[:, 0]
    for c, (ax, axis) in enumerate(zip(axs, data.axes, strict=True)):
        _shade_window(ax, data.t_y, data.window)
        for k, tr in enumerate(trials):
            ax.plot(data.t_y, tr.D_hat[:, c], color=_color(k), lw=1.1, label=f"after j = {tr.j}")
        ax.set_ylabel(f"D_hat {AXIS_NAMES[axis]} [m]")
        ax.grid(True, alpha=0.3)
    axs[0].legend(loc="upper right", fontsize=8, ncols=min(4, len(trials)))
    axs[-1].set_xlabel("time from u(0) [s] (shaded: main-shape window)")
    fig.suptitle(f"{data.name}: Kalman disturbance estimate")
    return fig
