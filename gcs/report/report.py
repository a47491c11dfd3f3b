"""`gcs report SESSION`: figures and tables of a recorded campaign, bundled in one ``report.md``.

Written under ``SESSION/report/`` (or ``--out DIR``), everything relative so the folder opens
offline in any Markdown viewer:

- ``paths_ne.{png,svg}``: N-E paths of every trial over the desired path, the whole trajectory
  and the figure-eight window only (the reference's Figures 4.5 and 4.11);
- ``axis_<n|e|d>.{png,svg}``: input U_j, output Y_j and desired position over time per axis for
  the first trials and the last one, the main-shape window shaded (Figures 3.18-3.20);
- ``learning_curve.{png,svg}``: e_pos_j and e_pos_j / e_pos_0 per trial, whole trajectory and
  window (Figure 3.22);
- ``disturbance.{png,svg}``: the Kalman disturbance estimate D_hat_j per axis (when the learner
  kept one);
- ``learning.md`` / ``learning.csv``: the learning table for the whole trajectory and the window
  only (Tables 3.3 and 4.5).

The change column is (e_pos_j - e_pos_{j-1}) / e_pos_{j-1}: the reference's Table 4.5 uses this
(its Table 3.3 header divides by e_pos_j, but its numbers follow e_pos_{j-1}). The whole
trajectory rows are ``summary.json`` as the campaign wrote it; the window rows are recomputed
from the stored Y_j and the desired path with ``learner.metrics``.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

AXIS_NAMES = "NED"
_COLORS = ["#1f5fbf", "#2ca02c", "#d62728", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]


class ReportError(RuntimeError):
    """The session cannot be reported; the message says why."""


@dataclass(frozen=True)
class TrialData:
    """One trial on the ILC grid: ``U``, ``Y`` (N, ny) NED metres on the learning axes,
    ``D_hat`` (N, ny) or None, summary row values and status."""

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
        return self.status == "ok"

    @property
    def has_path(self) -> bool:
        return self.Y is not None and self.U is not None


@dataclass(frozen=True)
class ReportData:
    """What a report needs: grid times ``t_y`` (N,) s, ``y_desired`` (N, ny), ``window`` (N,)
    bool, learning ``axes`` (NED indices), the trials in order, and the summary as stored."""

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


# ------------------------------------------------------------------------------------- tables


def learning_rows(data: ReportData) -> list[dict]:
    """Rows of the learning table: trajectory ("whole" | "window"), j, e_pos [m], ratio and
    change (fractions or None), status. Whole rows come from the stored summary."""
    from learner import metrics

    rows: list[dict] = []
    for tr in data.trials:
        rows.append(
            dict(
                trajectory="whole",
                j=tr.j,
                e_pos=tr.e_pos,
                ratio=tr.ratio,
                change=tr.change,
                status=tr.status,
            )
        )
    e_win = [
        metrics.position_error(tr.Y, data.y_desired, window=data.window)
        if tr.ok and tr.Y is not None
        else None
        for tr in data.trials
    ]
    base = next((e for e in e_win if e is not None), None)
    prev = None
    for tr, e in zip(data.trials, e_win, strict=True):
        ratio = e / base if e is not None and base else None
        change = (e - prev) / prev if e is not None and prev else None
        rows.append(
            dict(trajectory="window", j=tr.j, e_pos=e, ratio=ratio, change=change, status=tr.status)
        )
        if e is not None:
            prev = e
    return rows


def _pct(x: float | None, signed: bool = False) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{100 * x:+.1f}" if signed else f"{100 * x:.1f}"


def table_markdown(rows: Sequence[dict]) -> str:
    """The learning table as Markdown (percentages with one decimal, like Table 4.5)."""
    out = [
        "| Trajectory | Iteration | e_pos [m] | e_pos_j / e_pos_0 [%] | change [%] | status |",
        "|---|---|---|---|---|---|",
    ]
    label = {"whole": "whole trajectory", "window": "main shape only"}
    for r in rows:
        e = "-" if r["e_pos"] is None else f"{r['e_pos']:.4f}"
        out.append(
            f"| {label[r['trajectory']]} | j = {r['j']} | {e} | {_pct(r['ratio'])} | "
            f"{_pct(r['change'], signed=True)} | {r['status']} |"
        )
    return "\n".join(out) + "\n"


def table_csv(rows: Sequence[dict]) -> str:
    """The learning table as CSV: trajectory, j, e_pos_m, ratio, change, status (fractions)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["trajectory", "j", "e_pos_m", "ratio", "change", "status"])
    for r in rows:
        w.writerow(
            [r["trajectory"], r["j"]]
            + ["" if r[k] is None else repr(float(r[k])) for k in ("e_pos", "ratio", "change")]
            + [r["status"]]
        )
    return buf.getvalue()


# ------------------------------------------------------------------------------------ figures


def _color(k: int) -> str:
    return _COLORS[k % len(_COLORS)]


def figure_paths(data: ReportData) -> Figure | None:
    """N-E paths of every trial over the desired path: whole trajectory and window only."""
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


def _shade_window(ax, t: np.ndarray, window: np.ndarray) -> None:
    idx = np.flatnonzero(window)
    if idx.size:
        ax.axvspan(t[idx[0]], t[idx[-1]], color="#fff2b3", alpha=0.6, lw=0, zorder=0)


def figure_axis(data: ReportData, axis: int) -> Figure | None:
    """Input, output and desired position over time on NED axis ``axis`` for shown trials
    (None when no trial recorded a path)."""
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
    """e_pos_j [m] and e_pos_j / e_pos_0 [%] per trial, whole trajectory and window."""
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
    """The Kalman disturbance estimate D_hat_j per learning axis over time."""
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


# ------------------------------------------------------------------------------------- report


def _save(fig: Figure, out: Path, stem: str) -> list[str]:
    names = []
    for ext in ("png", "svg"):
        path = out / f"{stem}.{ext}"
        tmp = out / f".{stem}.tmp.{ext}"
        fig.savefig(tmp, dpi=120, format=ext, metadata={"Date": None} if ext == "svg" else None)
        tmp.replace(path)
        names.append(path.name)
    return names


def write_report(data: ReportData, out: Path) -> dict[str, list[str]]:
    """Write figures, tables and ``report.md`` for ``data`` into ``out``; returns the files
    written by kind ("figures", "tables", "report")."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = learning_rows(data)
    figures: list[tuple[str, str, str]] = []  # (stem, title, caption)
    written: dict[str, list[str]] = {"figures": [], "tables": [], "report": []}

    def add(fig: Figure | None, stem: str, title: str, caption: str) -> None:
        if fig is None:
            return
        written["figures"] += _save(fig, out, stem)
        figures.append((stem, title, caption))

    add(
        figure_paths(data),
        "paths_ne",
        "N-E paths",
        "Measured paths of every trial over the desired path (dashed); right: main shape only.",
    )
    for axis in data.axes:
        add(
            figure_axis(data, axis),
            f"axis_{AXIS_NAMES[axis].lower()}",
            f"{AXIS_NAMES[axis]} position",
            "Input (red), output (blue) and desired (dashed) position; shaded: main-shape window.",
        )
    add(
        figure_learning_curve(rows, data.name),
        "learning_curve",
        "Learning curve",
        "Mean Euclidean position error per trial (eq. 3.2) and its ratio to trial 0.",
    )
    add(
        figure_disturbance(data),
        "disturbance",
        "Disturbance estimate",
        "The iteration-domain Kalman filter's disturbance estimate after each trial.",
    )

    md_table = table_markdown(rows)
    (out / "learning.md").write_text(md_table)
    (out / "learning.csv").write_text(table_csv(rows))
    written["tables"] = ["learning.md", "learning.csv"]

    lines = [f"# Campaign report: {data.name}", ""]
    n_ok = sum(tr.ok for tr in data.trials)
    lines.append(
        f"{len(data.trials)} trial(s), {n_ok} completed without abort; learning axes "
        f"{''.join(AXIS_NAMES[a] for a in data.axes)}; ILC grid of {data.t_y.size} samples at "
        f"{1.0 / (data.t_y[1] - data.t_y[0]):.0f} Hz."
        if data.t_y.size > 1
        else f"{len(data.trials)} trial(s)."
    )
    if data.format_version is not None:
        lines.append(f"Session format version {data.format_version}.")
    lines += [""] + [f"> {n}" for n in data.notes] + ([""] if data.notes else [])
    lines += [
        "## Learning performance",
        "",
        md_table,
        "Ratios are relative to trial 0; change is relative to the previous trial. "
        "Tables as CSV: [learning.csv](learning.csv).",
        "",
    ]
    if data.parameters:
        lines += ["## Parameters", "", "| Key | Value |", "|---|---|"]
        lines += [f"| `{k}` | {v} |" for k, v in data.parameters] + [""]
    for stem, title, caption in figures:
        lines += [
            f"## {title}",
            "",
            f"![{title}]({stem}.png)",
            "",
            f"{caption} ([SVG]({stem}.svg))",
            "",
        ]
    (out / "report.md").write_text("\n".join(lines))
    written["report"] = ["report.md"]
    return written


# --------------------------------------------------------------------------------- loading


def load_session(path: Path) -> ReportData:
    """Read a session folder for the report; ReportError says why it cannot."""
    from gcs import session as gs

    path = Path(path)
    try:
        sess = gs.Session.open(path)
    except Exception as exc:  # the session module's errors name the problem
        raise ReportError(f"cannot read session {path}: {exc}") from exc
    return _from_session(sess, path)


SUPPORTED_VERSIONS = (1,)
"""Session format versions this report reads."""


def _from_session(sess, path: Path) -> ReportData:
    version = int(sess.format_version)
    if version not in SUPPORTED_VERSIONS:
        raise ReportError(
            f"cannot read session {path}: format_version {version}; this report reads "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))}"
        )
    try:
        records = sess.trials()
        summary = sess.summary()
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


def _parameters(sess) -> list[tuple[str, str]]:
    """The campaign's main parameters (like the reference's Table 4.3) and the model's source."""
    out: list[tuple[str, str]] = []
    try:
        cfg = sess.config()
    except Exception:
        return out
    for table, keys in _PARAMETER_KEYS.items():
        for key in keys:
            if key in cfg.get(table, {}):
                out.append((f"{table}.{key}", str(cfg[table][key])))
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


def _desired_from_config(sess, path: Path, notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Desired path and window rebuilt from the session's configuration (for sessions whose
    trials do not store them)."""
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


# ---------------------------------------------------------------------------------------- CLI


def add_report_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``report`` subcommand to ``gcs``'s subparsers."""
    p = subparsers.add_parser(
        "report",
        help="figures and tables of a recorded session (report.md, PNG, SVG, CSV)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("session", type=Path, help="session folder written by gcs fly")
    p.add_argument("--out", type=Path, help="output folder (default SESSION/report)")
    return p


def run_report(args: argparse.Namespace) -> int:
    """Run ``gcs report``; returns the process exit code."""
    from gcs.report.px4_overlay import append_px4_section

    try:
        data = load_session(args.session)
        out = args.out if args.out is not None else Path(args.session) / "report"
        written = write_report(data, out)
        written["figures"] += append_px4_section(args.session, out)  # SESSION/px4/*.ulg
    except (ReportError, OSError) as exc:
        print(f"gcs report: error: {exc}", file=sys.stderr)
        return 2
    print(table_markdown(learning_rows(data)))
    print(f"report: {len(written['figures'])} figure files, tables and {out / 'report.md'}")
    return 0
