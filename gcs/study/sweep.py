"""The client side of a study: fly its runs on an executor (`gcs.study.executors`) under a progress
display (runs done and failed, elapsed time, ETA), write each run's session here as its result
arrives, report a failed run (where it ran, its swept values, seed, traceback, configuration)
while the others go on, and skip the runs an earlier invocation completed (``--resume``).

The numbers of a run depend only on its `gcs.study.spec.RunSpec` (its seed travels with it), so
the executor changes when and where a run is flown, never what it gives.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from gcs.study.output import (
    RecordError,
    failure_report,
    recorded_result,
    remove_leftovers,
    result_line,
    trial_line,
    write_failure,
    write_run,
)


@dataclass
class SweepReport:
    """What a study's runs gave, by index in the plan: the summaries of complete runs
    (recorded earlier or flown now), the corrections the flown ones learned, and the failed
    runs with the last line of their error."""

    results: dict[int, dict[str, Any]] = field(default_factory=dict)
    corrections: dict[int, list[Any]] = field(default_factory=dict)
    failed: dict[int, str] = field(default_factory=dict)
    skipped: int = 0
    interrupted: bool = False

    def ordered(self) -> list[dict[str, Any]]:
        return [self.results[i] for i in sorted(self.results)]


def recorded(runs: Sequence[Any], resume: bool, out: Path) -> SweepReport:
    """The runs already complete in their folders (only with `resume`: without it, a run
    folder that exists is a RecordError, as is one that is not a complete run of its spec)."""
    report = SweepReport()
    for i, spec in enumerate(runs):
        if not resume and Path(spec.out).exists():
            raise RecordError(
                f"{spec.out} exists: continue the study with --resume {out}, "
                "or choose another --out"
            )
        summary = recorded_result(spec) if resume else None
        if summary is not None:
            report.results[i] = summary
    report.skipped = len(report.results)
    return report


def _progress(console: Console) -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs, {task.fields[failed]} failed"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        redirect_stdout=sys.stdout.isatty(),
        redirect_stderr=sys.stderr.isatty(),
    )


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "failed"


def fly(
    runs: Sequence[Any],
    report: SweepReport,
    executor: Any,
    task: Callable[..., Any],
    *,
    trial_lines: bool = False,
    console: Console | None = None,
) -> SweepReport:
    """Fly the runs not in `report` with ``executor.run(task, specs)`` and add them to it.

    Each result's session is written here as it arrives (`write_run`) and its line printed;
    a failure is printed to stderr and written to ``<run>.failed.txt``. `trial_lines`: print
    one line per trial (live when the executor runs in this process). Ctrl-C stops the
    sweep with ``report.interrupted`` set: every session written so far stays."""
    todo = [i for i in range(len(runs)) if i not in report.results]
    specs = [runs[i] for i in todo]
    for spec in specs:
        remove_leftovers(spec)
    live = trial_lines and executor.in_process(len(specs))
    if live:
        task = functools.partial(task, on_trial=lambda rec: print(trial_line(rec), flush=True))
    console = console or Console(stderr=True)
    with _progress(console) as bar:
        bar_id = bar.add_task(executor.describe(len(specs)), total=len(specs), failed=0)
        try:
            for outcome in executor.run(task, specs):
                i = todo[outcome.index]
                spec = runs[i]
                error, where = outcome.error, outcome.where
                if error is None:
                    try:
                        write_run(spec, outcome.value)
                    except Exception as exc:  # e.g. a full disk: this run failed, here
                        error, where = f"writing its session: {exc!r}", "this client"
                if error is None:
                    result = outcome.value
                    if trial_lines and not live:
                        for rec in result.records:
                            print(trial_line(rec), flush=True)
                    report.results[i] = result.summary
                    report.corrections[i] = result.corrections
                    print(result_line(result.summary), flush=True)
                else:
                    text = failure_report(spec, error, where)
                    path = write_failure(spec, text)
                    report.failed[i] = _last_line(error)
                    body = "\n".join(f"  {ln}".rstrip() for ln in text.rstrip().splitlines())
                    print(
                        f"gcs study: {body.strip()}\n  configuration and traceback: {path}",
                        file=sys.stderr,
                        flush=True,
                    )
                bar.update(bar_id, advance=1, failed=len(report.failed))
        except KeyboardInterrupt:
            report.interrupted = True
    return report
