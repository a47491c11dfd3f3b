"""`gcs study`: learning campaigns on the in-process simulated vehicle, faster than real time.

The command line: the runs of the configuration and sweep (`gcs.study.spec`), their files read
here (`gcs.study.inputs`), flown by `gcs.study.study.fly_run` on an executor
(`gcs.study.executors`: `--executor local`, here or a pool of `--jobs` processes, or
`--executor dask --scheduler ADDRESS`, a dask.distributed cluster, one task per run; the
optional extra ``kilc-gcs[cluster]``) under the sweep's progress display (`gcs.study.sweep`),
and the results written here (`gcs.study.output`). A run is a `RunSpec` of plain data carrying
its seed and every file it needs, so workers need no shared filesystem and both executors give
the same numbers. Output: DIR is the session of a single run (`gcs report` works on it); with a
sweep every run is a session DIR/<run>/ and DIR holds `comparison.md` / `comparison.csv` (with
a Table 3.3 per run) and `learning_curves.png/.svg`, `error_curves.png/.svg` (like Figs
3.23/3.24). A run that fails is reported with its configuration and traceback while the others
go on; `--resume DIR` skips the runs whose sessions are complete.
"""

from __future__ import annotations

import argparse
import os
import sys
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.study.executors import CLUSTER_EXTRA
from gcs.study.spec import RunSpec, StudyError, parse_value, plan_runs

if TYPE_CHECKING:
    from gcs.study import sweep

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
"""Environment variable naming the Dask scheduler when `--scheduler` is not given."""


def add_study_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `study` subcommand to a `gcs` argparse subparsers object."""
    p = subparsers.add_parser(
        "study",
        help="learning studies on the in-process simulated vehicle (no MAVLink)",
        description="Fly learning campaigns in-process, faster than real time, with parameter "
        "sweeps, on this machine or a Dask cluster; writes sessions (gcs report works on them) "
        "and a comparison.",
        epilog="Exit codes: 0 every run flown, 1 a run failed, 2 bad input or set-up (nothing "
        "flown), 130 interrupted (--resume DIR flies the rest).",
    )
    p.add_argument("--config", metavar="FILE", help="TOML: mission tables, [study], [sweep]")
    p.add_argument("--iterations", type=int, metavar="N", help="trials after j = 0 (default 25)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", metavar="DIR", help="output folder (must not hold these runs)")
    where.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the study in DIR: give the same --config/--sweep/--set; runs whose "
        "sessions are complete are skipped, the others flown",
    )
    p.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="sweep a key over values (repeatable: Cartesian product), e.g. w_du=0.1,0.6,2",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a key for every run, e.g. study.initial_offset=0.2 or trajectory.axes=ne",
    )
    p.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="where runs are flown: local processes (default) or a Dask cluster, one task per "
        f"run (pip install '{CLUSTER_EXTRA}')",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help=f"Dask scheduler, e.g. tcp://10.0.0.5:8786 (default ${SCHEDULER_ENV})",
    )
    p.add_argument(
        "--jobs", type=int, metavar="N", help="local runs in parallel (default study.jobs, 2)"
    )
    p.add_argument("--quiet", action="store_true", help="no per-trial lines")
    p.set_defaults(func=run_study)
    return p


def _split_assignment(arg: str, what: str) -> tuple[str, str]:
    key, sep, value = arg.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise StudyError(f"--{what} {arg!r}: expected KEY=VALUE")
    return key.strip(), value.strip()


def parse_value_pair(kv: tuple[str, str]) -> tuple[str, Any]:
    return kv[0], parse_value(kv[1])


def _plan(args: argparse.Namespace) -> tuple[Path, list[RunSpec]]:
    """The output folder and the runs of the command line."""
    text = Path(args.config).read_text(encoding="utf-8") if args.config else None
    sweeps = {}
    for arg in args.sweep:
        key, value = _split_assignment(arg, "sweep")
        sweeps[key] = [parse_value(v.strip()) for v in value.split(",") if v.strip()]
    sets = dict(parse_value_pair(_split_assignment(a, "set")) for a in args.set)
    if args.iterations is not None and args.iterations < 0:
        raise StudyError(f"--iterations: must be >= 0, got {args.iterations}")
    out = Path(args.resume or args.out)
    return out, plan_runs(text, sets, sweeps, args.iterations, out)


def executor_options(args: argparse.Namespace, runs: list[RunSpec]) -> tuple[str, Any]:
    """("local", jobs) or ("dask", scheduler address) of the command line; StudyError for a
    bad combination."""
    if args.jobs is not None and args.jobs < 1:
        raise StudyError(f"--jobs: must be >= 1, got {args.jobs}")
    if args.executor == "local":
        if args.scheduler:
            raise StudyError("--scheduler: only with --executor dask")
        return "local", args.jobs or runs[0].options["jobs"]
    if args.jobs is not None:
        raise StudyError(
            "--jobs: only with --executor local (a Dask cluster flies as many runs at once as "
            "its workers have threads)"
        )
    address = args.scheduler or os.environ.get(SCHEDULER_ENV, "").strip()
    if not address:
        raise StudyError(
            f"--executor dask: no scheduler: give --scheduler ADDRESS or set {SCHEDULER_ENV} "
            "(start one with: dask scheduler)"
        )
    return "dask", address


def make_executor(kind: str, where: Any) -> Any:
    """The executor (`gcs.study.executors`) of `executor_options`; ExecutorError if it can't run."""
    from gcs.study.executors import DaskExecutor, LocalExecutor

    return LocalExecutor(where) if kind == "local" else DaskExecutor(where)


def _with_inputs(todo: list[RunSpec]) -> list[RunSpec] | None:
    """`gcs.study.inputs.with_inputs`, None (reported) when identification fails; StudyError
    passes."""
    from gcs.study.inputs import with_inputs

    try:
        return with_inputs(todo)
    except StudyError:
        raise
    except Exception as exc:
        print(f"gcs study: identification failed: {exc}", file=sys.stderr)
        return None


def run_study(args: argparse.Namespace) -> int:
    """Run `gcs study`; returns the exit code (0 ok, 1 a run failed, 2 bad input or set-up,
    130 interrupted)."""
    from gcs.study import sweep
    from gcs.study.executors import ExecutorError
    from gcs.study.output import (
        RecordError,
        comparison_rows,
        markdown_table,
        plot_curves,
        write_comparison,
    )
    from gcs.study.study import fly_run

    try:
        out, runs = _plan(args)
        kind, where = executor_options(args, runs)
        report = sweep.recorded(runs, bool(args.resume), out)
    except (OSError, StudyError, RecordError, tomllib.TOMLDecodeError) as exc:
        print(f"gcs study: {exc}", file=sys.stderr)
        return 2
    todo = [spec for i, spec in enumerate(runs) if i not in report.results]
    print(f"gcs study: {len(runs)} run(s) -> {out}", flush=True)
    if report.skipped:
        print(f"gcs study: {report.skipped} complete run(s) skipped, {len(todo)} to fly")
    executor = None
    try:
        if todo:
            executor = make_executor(kind, where)
            todo = _with_inputs(todo)
            if todo is None:
                return 1
            flown = iter(todo)  # with_inputs keeps the order of the runs to fly
            runs = [spec if i in report.results else next(flown) for i, spec in enumerate(runs)]
            lines = not args.quiet and len(runs) == 1
            sweep.fly(runs, report, executor, fly_run, trial_lines=lines)
    except (StudyError, ExecutorError) as exc:  # a file of a run, the cluster
        print(f"gcs study: {exc}", file=sys.stderr)
        return 2
    finally:
        if executor is not None:
            executor.close()
    _save_libraries(runs, report)
    results = report.ordered()
    failed = {runs[i].name: why for i, why in sorted(report.failed.items())}
    if len(runs) > 1:
        if results or failed:
            write_comparison(out, results, failed)
        print(markdown_table(comparison_rows(results)), end="")
    elif results:
        plot_curves(out, results)
    if report.failed:
        print(f"gcs study: {len(report.failed)} of {len(runs)} run(s) failed", file=sys.stderr)
    if report.interrupted:
        print(
            f"gcs study: interrupted: {len(results)} of {len(runs)} run(s) complete; "
            f"--resume {out} flies the rest",
            file=sys.stderr,
        )
        return 130
    return 1 if report.failed else 0


def _save_libraries(runs: list[RunSpec], report: sweep.SweepReport) -> None:
    """Add the corrections the flown runs learned to their `study.library`, in plan order."""
    from gcs.study.inputs import save_library

    by_path: dict[str, tuple[Any, list[Any]]] = {}
    for i in sorted(report.corrections):
        if report.corrections[i]:
            spec = runs[i]  # the library arrays it was given, read before the sweep
            entry = by_path.setdefault(spec.options["library"], (spec.library, []))
            entry[1].extend(report.corrections[i])
    for path, (arrays, corrections) in by_path.items():
        save_library(path, arrays, corrections)
