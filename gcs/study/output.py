"""What `gcs study` leaves on disk, all written by the client: each run's session, the failure
report of a failed run, and the comparison of a sweep (tables and figures).

A run's session is written from its returned data (`gcs.study.spec.RunResult`) into a hidden
temporary folder beside it and renamed into place, so a run folder is complete or absent;
`recorded_result` reads a complete one back for ``--resume``. Layout of a sweep in DIR::

    DIR/<run>/              the session of each run (`gcs.session`) + study.json (its summary)
    DIR/<run>.failed.txt    a failed run: where it ran, its swept values, seed, traceback and
                            configuration (removed once the run succeeds)
    DIR/comparison.md/.csv/.json, learning_curves.png/.svg, error_curves.png/.svg

A single run writes its session to DIR itself (and ``DIR.failed.txt`` beside it).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from gcs.study.spec import RunResult, RunSpec

SUMMARY_FILE = "study.json"
"""A run's summary in its session folder, written last: its presence marks a complete run."""


class RecordError(ValueError):
    """A run folder that is in the way: not a complete run of this study's configuration."""


# ---------------------------------------------------------------------- run sessions
def _tmp_prefix(out: Path) -> str:
    return f".{out.name}.tmp-"


def write_run(spec: RunSpec, result: RunResult) -> Path:
    """Write the session of a finished run at ``spec.out`` (which must not exist); returns it."""
    from gcs.session import Session
    from mission.config import load_config
    from mission.model_file import default_model, model_to_toml

    out = Path(spec.out)
    mode = load_config(spec.config_toml).trajectory.feedforward  # the default model of the mode
    model_toml = spec.model_toml or model_to_toml(default_model(mode))
    session = Session.create(
        out.parent, spec.config_toml, model_toml, name=f"{_tmp_prefix(out)}{os.getpid()}"
    )
    for record in result.records:
        session.write_trial(record)
    summary = result.summary
    session.set_final({k: v for k, v in summary.items() if k != "options"} | {"study": True})
    text = json.dumps(summary, indent=1, default=str) + "\n"
    (session.path / SUMMARY_FILE).write_text(text, encoding="utf-8")
    os.rename(session.path, out)
    failure_file(spec).unlink(missing_ok=True)
    return out


def remove_leftovers(spec: RunSpec) -> None:
    """Remove the temporary folders a run whose writing was cut short left beside it."""
    out = Path(spec.out)
    if out.parent.is_dir():
        for tmp in out.parent.glob(f"{_tmp_prefix(out)}*"):
            shutil.rmtree(tmp, ignore_errors=True)


def recorded_result(spec: RunSpec) -> dict[str, Any] | None:
    """The recorded summary of the run ``spec`` if its session is complete, None if it has no
    folder yet; RecordError if the folder holds something else (incomplete, another
    configuration or seed)."""
    from gcs.session import Session, SessionError

    out = Path(spec.out)
    if not out.exists():
        return None
    hint = "remove it or choose another output folder"
    try:
        session = Session.open(out)
        summary = json.loads((out / SUMMARY_FILE).read_text(encoding="utf-8"))
        same = (
            tomllib.loads(session.config_toml()) == tomllib.loads(spec.config_toml)
            and summary.get("options") == spec.options
            and summary.get("seed") == spec.seed
        )
    except (SessionError, OSError, ValueError) as exc:
        raise RecordError(f"{out}: not a complete run of this study ({exc}): {hint}") from None
    if not same:
        raise RecordError(
            f"{out}: recorded with another configuration or seed than run {spec.name}: {hint}"
        )
    return summary


def failure_file(spec: RunSpec) -> Path:
    out = Path(spec.out)
    return out.with_name(f"{out.name}.failed.txt")


def failure_report(spec: RunSpec, error: str, where: str) -> str:
    """The report of a failed run: what ran where, its swept values and seed, the traceback."""
    swept = ", ".join(f"{k} = {v!r}" for k, v in spec.swept.items()) or "(no sweep)"
    return (
        f"run {spec.name} failed on {where or 'an unknown worker'}\n"
        f"swept: {swept}; seed {spec.seed}\n\n{error.rstrip()}\n"
    )


def write_failure(spec: RunSpec, report: str) -> Path:
    """``<run>.failed.txt``: the report and the run's full configuration (TOML)."""
    import tomli_w

    path = failure_file(spec)
    path.parent.mkdir(parents=True, exist_ok=True)
    study = tomli_w.dumps({"study": spec.options})
    path.write_text(
        f"{report}\n# configuration of the run\n{study}\n{spec.config_toml}", encoding="utf-8"
    )
    return path


def trial_line(rec: Any) -> str:
    """One line per trial record (`gcs.session.TrialRecord`) of a run."""
    tag = " (floor)" if rec.meta.get("floor") else ""
    return (
        f"j={rec.j:<3d} e_pos={_fmt(rec.e_pos, 1e3, 2)} mm  "
        f"ratio={_fmt(rec.ratio, 100, 2)} %  update={_fmt(rec.update_ms, 1, 0)} ms  "
        f"{rec.status}{tag}"
    )


def result_line(r: dict[str, Any]) -> str:
    """One line per finished run: its headline numbers."""
    row = comparison_rows([r])[0]
    return (
        f"{r['name']}: N={r['N']}x{r['ny']} e_pos_0={row['e_pos_0_mm']} mm "
        f"j1={row['ratio_1_%']}% j2={row['ratio_2_%']}% j5={row['ratio_5_%']}% "
        f"last={row['ratio_last_%']}% converged={row['converged_mm']} mm "
        f"floor={row['floor_mm']} mm ({row['conv/floor']}x) update={row['update_ms']} ms "
        f"wall={row['wall_s']} s"
    )


def iterations_to(e_pos: list[float], threshold: float) -> int | None:
    """First j with e_pos_j <= threshold [m] (None if never)."""
    return next((j for j, x in enumerate(e_pos) if math.isfinite(x) and x <= threshold), None)


def _fmt(x: Any, scale: float = 1.0, digits: int = 1) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "-"
    return f"{x * scale:.{digits}f}"


def comparison_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per run: swept values and the headline numbers."""
    rows = []
    for r in results:
        ratio = r["ratio"]

        def at(j: int, ratio=ratio) -> float:
            return ratio[j] if j < len(ratio) else float("nan")

        row = {"run": r["name"]}
        row.update({k.rpartition(".")[2]: v for k, v in r["swept"].items()})
        row.update(
            {
                "N": r["N"],
                "e_pos_0_mm": _fmt(r["e_pos"][0] if r["e_pos"] else None, 1e3),
                "ratio_1_%": _fmt(at(1), 100),
                "ratio_2_%": _fmt(at(2), 100),
                "ratio_5_%": _fmt(at(5), 100),
                "ratio_last_%": _fmt(ratio[-1] if ratio else None, 100),
                "j_2%": "-" if r["j_2pct"] is None else r["j_2pct"],
                "converged_mm": _fmt(r["converged"], 1e3, 2),
                "floor_mm": _fmt(r["floor"], 1e3, 2),
                "conv/floor": _fmt(r["converged_over_floor"], 1, 2),
                "update_ms": _fmt(r["update_ms_median"], 1, 1),
                "wall_s": _fmt(r["wall_s"], 1, 0),
            }
        )
        rows.append(row)
    return rows


def learning_table(r: dict[str, Any]) -> list[dict[str, str]]:
    """Table 3.3 of a run: j, e_pos_j / e_pos_0 [%], relative change [%]."""
    from learner import metrics

    out = []
    for row in metrics.learning_table(r["e_pos"]):
        change = row.get("change")
        out.append(
            {
                "j": str(row["j"]),
                "e_pos_mm": _fmt(row["e_pos"], 1e3, 2),
                "ratio_%": _fmt(row["ratio"], 100, 1),
                "change_%": "-" if change is None else _fmt(change, 100, 1),
            }
        )
    return out


def markdown_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    cols = list(rows[0])
    for row in rows[1:]:
        cols += [c for c in row if c not in cols]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        lines.append("| " + " | ".join(str(row.get(c, "")) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def write_comparison(
    out: Path, results: list[dict[str, Any]], failed: dict[str, str] | None = None
) -> None:
    """comparison.md / .csv / .json and the learning-curve figures in `out`, of the `results`
    (run summaries) and the `failed` runs (name -> the last line of its error)."""
    rows = comparison_rows(results)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "comparison.csv", "w", newline="", encoding="utf-8") as f:
        cols = list(dict.fromkeys(c for row in rows for c in row))
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    parts = ["# Study comparison\n", markdown_table(rows)]
    if failed:
        parts.append("\n## Failed runs\n\n")
        parts.extend(f"- {name}: {why} (see {name}.failed.txt)\n" for name, why in failed.items())
    for r in results:
        parts.append(f"\n## {r['name']}: learning performance (like Table 3.3)\n\n")
        parts.append(markdown_table(learning_table(r)))
    parts.append("\n![learning curves](learning_curves.png)\n\n![errors](error_curves.png)\n")
    (out / "comparison.md").write_text("".join(parts), encoding="utf-8")
    (out / "comparison.json").write_text(json.dumps(results, indent=1, default=str))
    if results:
        plot_curves(out, results)


def plot_curves(out: Path, results: list[dict[str, Any]]) -> None:
    """Figures 3.23/3.24-style: e_pos_j / e_pos_0 [%] and e_pos_j [mm] over j, one line per
    run (log scale), with each run's non-repetitive floor dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for fname, key, scale, label in (
        ("learning_curves", "ratio", 100.0, "e_pos,j / e_pos,0 [%]"),
        ("error_curves", "e_pos", 1e3, "e_pos,j [mm]"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4.2))
        for i, r in enumerate(results):
            y = np.asarray(r[key], dtype=float) * scale
            line = ax.semilogy(np.arange(y.size), y, marker="o", ms=3, label=r["name"])[0]
            if key == "e_pos" and math.isfinite(r["floor"]):
                ax.axhline(r["floor"] * scale, ls="--", lw=0.8, color=line.get_color())
            del i
        ax.set_xlabel("iteration j")
        ax.set_ylabel(label)
        ax.set_title("Overall tracking 'average' position error (eq. 3.2)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        for ext in ("png", "svg"):
            fig.savefig(out / f"{fname}.{ext}", dpi=120)
        plt.close(fig)
