"""Benchmark of `gcs study`: the learning figures of issue 7, each from one `gcs study` run.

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

Usage: python tools/bench_study.py [--out DIR] [--only NAME ...] [--quick]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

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
    args = ap.parse_args()
    out = Path(args.out)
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
