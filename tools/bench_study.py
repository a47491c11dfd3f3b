"""Benchmark of `gcs study`: the learning figures of the README, each from one `gcs study` run.

Runs `gcs study` (a subprocess per experiment, like a user) and prints, per experiment, the
comparison table it wrote and the headline numbers:

- reference case (figure-eight s = 3 m, omega = 1 rad/s, f_ILC = 20 Hz, N-E-D): ratio at
  j = 5 (target <= 2 %), converged error over the non-repetitive floor (target <= 1.5x), wall
  time of 25 iterations (target < 5 min on 2 cores);
- w_du sweep (Fig. 3.23) and sigma/eta sweep (Fig. 3.24);
- sigma_j schedule: constant vs exponential;
- random initial offsets up to 20 cm with and without the initial-state correction;
- reuse across speeds: learn at 0.5 rad/s, start 1 rad/s from the time-scaled correction,
  iterations to reach 1.2x the converged error against starting from scratch;
- long trajectory (24 eights, N >= 3000 per axis): update time.

With ``--sweep``: one sweep of 8 runs (the reference case, `SWEEP_ARGS`) flown by
`gcs study --executor local --jobs 1`, `--executor local --jobs 2` and `--executor dask` on a
2-worker `dask.distributed.LocalCluster` (processes, 1 thread each, on loopback; started
before the timing, as a running cluster would be), printing the wall times, the speed-ups over
`--jobs 1`, whether the three gave identical numbers, and the load average.

Usage: python tools/bench_study.py [--out DIR] [--only NAME ...] [--quick] [--sweep]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

EXPERIMENTS: dict[str, list[str]] = {
    "reference": [],
    "w_du": ["--sweep", "w_du=0.1,0.3,0.6"],
    "sigma_eta": ["--iterations", "12", "--set", "learner.sigma_schedule=constant",
                  "--sweep", "sigma_eta=1,10,100"],
    "schedule": ["--iterations", "12", "--sweep", "learner.sigma_schedule=constant,exponential"],
    "offsets": ["--iterations", "10", "--sweep", "study.initial_offset=0,0.2",
                "--sweep", "learner.initial_state_correction=true,false"],
    "reuse": ["--iterations", "8", "--sweep", "study.pretrain_omega=0,0.5"],
    "long": ["--iterations", "3", "--set", "trajectory.loops=24", "--set",
             "study.floor_trials=0", "--jobs", "1"],
}  # fmt: skip


SWEEP_ARGS = ["--iterations", "4", "--set", "study.floor_trials=2", "--quiet",
              "--sweep", "w_du=0.1,0.6", "--sweep", "study.seed=1,2,3,4"]  # fmt: skip
"""8 runs of the reference case: 4 iterations + 2 floor trials each."""
TIMING = ("wall_s", "update_ms_median", "update_ms_max")


def study(out: Path, args: list[str]) -> float:
    """Wall time [s] of one `gcs study` process writing to `out`."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "gcs", "study", "--out", str(out), *args]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def numbers(out: Path) -> list[dict]:
    results = json.loads((out / "comparison.json").read_text())
    return [{k: v for k, v in r.items() if k not in TIMING} for r in results]


def bench_sweep(out: Path) -> int:
    if str(REPO) not in sys.path:  # the cluster's workers import this checkout's gcs
        sys.path.insert(0, str(REPO))
    from dask.distributed import LocalCluster

    load0 = os.getloadavg()[0]
    walls: dict[str, float] = {}
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, silence_logs=logging.CRITICAL,
    ) as cluster:  # fmt: skip
        cases = {
            "local --jobs 1": ["--jobs", "1"],
            "local --jobs 2": ["--jobs", "2"],
            "dask, 2 workers": ["--executor", "dask", "--scheduler", cluster.scheduler_address],
        }
        for name, args in cases.items():
            target = out / name.replace(" ", "_").replace(",", "").replace("-", "")
            walls[name] = study(target, [*SWEEP_ARGS, *args])
            same = numbers(target) == numbers(out / "local_jobs_1")
            print(
                f"  {name:<16} {walls[name]:6.1f} s  speed-up "
                f"{walls['local --jobs 1'] / walls[name]:4.2f}x  "
                f"numbers {'identical to' if same else 'DIFFER from'} local --jobs 1",
                flush=True,
            )
    print(
        f"8 runs (4 iterations + 2 floor trials each, the reference case) on {os.cpu_count()} "
        f"CPUs; load average {load0:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    return 0


def run(name: str, out: Path, extra: list[str]) -> tuple[float, list[dict]]:
    target = out / name
    cmd = [sys.executable, "-m", "gcs", "study", "--out", str(target), *EXPERIMENTS[name], *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    cj = target / "comparison.json"
    results = (
        json.loads(cj.read_text())
        if cj.exists()
        else [json.loads((target / "study.json").read_text())]
    )
    return wall, results


def iterations_to(e: list[float], threshold: float) -> int | None:
    return next((j for j, x in enumerate(e) if x <= threshold), None)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-study", help="output folder")
    ap.add_argument("--only", nargs="*", choices=sorted(EXPERIMENTS), help="experiments to run")
    ap.add_argument("--quick", action="store_true", help="5 iterations everywhere")
    ap.add_argument("--sweep", action="store_true", help="8 runs: local pool vs Dask cluster")
    args = ap.parse_args()
    out = Path(args.out)
    if args.sweep:
        return bench_sweep(out / "sweep")
    extra = ["--iterations", "5"] if args.quick else []
    for name in args.only or list(EXPERIMENTS):
        wall, results = run(name, out, extra)
        print(f"\n== {name}: {len(results)} run(s), {wall:.0f} s wall")
        for r in results:
            ratio = r["ratio"]
            j5 = ratio[5] if len(ratio) > 5 else float("nan")
            print(
                f"  {r['name']:<40} N={r['N']}x{r['ny']} e0={1e3 * r['e_pos'][0]:.0f} mm "
                f"j1={100 * ratio[1]:.1f}% j5={100 * j5:.2f}% "
                f"conv={1e3 * r['converged']:.2f} mm floor={1e3 * r['floor']:.2f} mm "
                f"({r['converged_over_floor']:.2f}x) update={r['update_ms_median']:.0f} ms "
                f"(max {r['update_ms_max']:.0f}) wall={r['wall_s']:.0f} s"
            )
        if name == "reuse" and len(results) == 2:
            scratch, reuse = results
            thr = 1.2 * scratch["converged"]
            a, b = iterations_to(scratch["e_pos"], thr), iterations_to(reuse["e_pos"], thr)
            print(f"  iterations to {1e3 * thr:.1f} mm: scratch {a}, reuse {b}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
