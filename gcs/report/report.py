"""`gcs report SESSION`: figures and tables of a recorded campaign, bundled in one ``report.md``.

Written under ``SESSION/report/`` (or ``--out DIR``, outside the session folder), everything
relative so the folder opens offline in any Markdown viewer; a file of a report already there
is overwritten only with ``--force`` (`gcs.session.outputs`):

- ``paths_ne.{png,svg}``: N-E paths of every trial over the desired path, the whole trajectory
  and the figure-eight window only (the reference's Figures 4.5 and 4.11);
- ``axis_<n|e|d>.{png,svg}``: input U_j, output Y_j and desired position over time per axis for
  the first trials and the last one, the main-shape window shaded (Figures 3.18-3.20);
- ``learning_curve.{png,svg}``: e_pos_j and e_pos_j / e_pos_0 per trial, whole trajectory and
  window (Figure 3.22);
- ``disturbance.{png,svg}``: the Kalman disturbance estimate D_hat_j per axis (when the learner
  kept one);
- ``learning.md`` / ``learning.csv``: the learning table for the whole trajectory and the window
  only (Tables 3.3 and 4.5);
- ``px4_estimate.{png,svg}``: PX4's own estimate from its ULog over the mocap path, with a table
  of their distance (when ``SESSION/px4/`` holds logs; gcs.report.px4_overlay).

The change column is (e_pos_j - e_pos_{j-1}) / e_pos_{j-1}: the reference's Table 4.5 uses this
(its Table 3.3 header divides by e_pos_j, but its numbers follow e_pos_{j-1}). The whole
trajectory rows are ``summary.json`` as the campaign wrote it; the window rows are recomputed
from the stored Y_j and the desired path with ``learner.metrics``.

This module holds the tables, ``report.md`` and the command; gcs.report.data reads the session,
gcs.report.figures draws the figures.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from matplotlib.figure import Figure

from gcs.report.data import (
    AXIS_NAMES,
    SUPPORTED_VERSIONS,
    ReportData,
    ReportError,
    TrialData,
    load_session,
)
from gcs.report.figures import (
    figure_axis,
    figure_disturbance,
    figure_learning_curve,
    figure_paths,
    save_figure,
)
from gcs.report.px4_overlay import append_px4_section
from gcs.session import SessionError
from gcs.session.outputs import REPORT_DIR, check_output_dir, write_replacing

__all__ = [  # with the data and figure names, so callers of this module find them here
    "AXIS_NAMES",
    "SUPPORTED_VERSIONS",
    "ReportData",
    "ReportError",
    "TrialData",
    "add_report_parser",
    "figure_axis",
    "figure_disturbance",
    "figure_learning_curve",
    "figure_paths",
    "learning_rows",
    "load_session",
    "report_files",
    "run_report",
    "table_csv",
    "table_markdown",
    "write_report",
]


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


# ------------------------------------------------------------------------------------- report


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
        written["figures"] += save_figure(fig, out, stem)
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
    write_replacing(out / "learning.md", md_table)
    write_replacing(out / "learning.csv", table_csv(rows))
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
    write_replacing(out / "report.md", "\n".join(lines))
    written["report"] = ["report.md"]
    return written


# ---------------------------------------------------------------------------------------- CLI


def add_report_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``report`` subcommand to ``gcs``'s subparsers."""
    p = subparsers.add_parser(
        "report",
        help="figures and tables of a recorded session (report.md, PNG, SVG, CSV)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("session", type=Path, help="session folder written by gcs fly")
    p.add_argument(
        "--out", type=Path,
        help="output folder outside the session (default SESSION/report)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite the files of a report there")
    return p


def report_files(data: ReportData) -> list[str]:
    """The names of every file a report of ``data`` may write (figures, tables, report.md)."""
    stems = ["paths_ne", *(f"axis_{AXIS_NAMES[a].lower()}" for a in data.axes),
             "learning_curve", "disturbance", "px4_estimate"]  # fmt: skip
    return [f"{s}.{ext}" for s in stems for ext in ("png", "svg")] + [
        "learning.md", "learning.csv", "report.md",
    ]  # fmt: skip


def run_report(args: argparse.Namespace) -> int:
    """Run ``gcs report``; returns the process exit code (2: bad input, nothing written):
    refused when the output folder is inside the session (but its ``report/``) or holds a
    report's file already and ``--force`` is not given."""
    session = Path(args.session)
    out = args.out if args.out is not None else session / REPORT_DIR
    force = bool(getattr(args, "force", False))
    try:
        check_output_dir(out, session, (), "--out", force)
        data = load_session(session)
        check_output_dir(out, session, report_files(data), "--out", force)
        written = write_report(data, out)
        written["figures"] += append_px4_section(session, out)  # SESSION/px4/*.ulg
    except (ReportError, SessionError, OSError) as exc:
        print(f"gcs report: error: {exc}", file=sys.stderr)
        return 2
    print(table_markdown(learning_rows(data)))
    print(f"report: {len(written['figures'])} figure files, tables and {out / 'report.md'}")
    return 0
