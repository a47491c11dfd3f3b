"""Aggressive-flight benchmark: learning on the figure-eight (s = 1 m) at omega in {1, 1.5, 2}
rad/s with each feed-forward mode ("none", "velocity", "velocity+acceleration"), flown both on
`gcs fly --sim` (the mock PX4 over MAVLink, real time) and in `gcs study` (the same
configuration in-process, faster than real time).

Each case is the shipped configuration with `trajectory.omega` and `trajectory.feedforward`
set (position-only keeps its historical linear interpolation, the baseline); the study gets the
effective configuration of the flight (`config_to_toml`) plus `[study]` iterations = trials - 1,
no floor trials, model = "config" (the shipped model of the mode, as `gcs fly` uses). Printed:
e_pos at j = 0..5 in m and in % of j = 0, aborted trials, and the ratio of e_pos at the last j
to position-only at the same omega and source (the baseline, run in the same process).

    python tools/bench_aggressive.py                      # the whole table (about 25 min)
    python tools/bench_aggressive.py --study-only         # study only (about 2 min)
    python tools/bench_aggressive.py --omegas 2 --modes velocity+acceleration
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mission.config import config_to_toml, load_config  # noqa: E402

MODES = ("none", "velocity", "velocity+acceleration")
OMEGAS = (1.0, 1.5, 2.0)


def case_overrides(omega: float, mode: str) -> dict:
    """The keys a case changes in the shipped configuration."""
    out = {"trajectory.omega": omega, "trajectory.feedforward": mode}
    if mode == "none":
        out["trajectory.interpolation"] = "linear"
    return out


def _gcs(*args: str, timeout: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], cwd=REPO, env=env, capture_output=True,
        text=True, timeout=timeout,
    )  # fmt: skip


def _rows(summary: dict) -> list[dict]:
    rows = summary.get("final", {}).get("trials") or summary.get("trials") or []
    return [r for r in rows if not r.get("floor")]


def fly_case(omega: float, mode: str, trials: int, out: Path) -> dict:
    """One `gcs fly --sim` campaign; {"e": [e_pos per j], "aborted": n, "wall": s}."""
    sets = []
    for k, v in case_overrides(omega, mode).items():
        sets += ["--set", f"{k}={json.dumps(v)}"]
    t0 = time.perf_counter()
    p = _gcs("fly", "--sim", "--trials", str(trials), "--out", str(out), *sets,
             timeout=120.0 + 90.0 * trials)  # fmt: skip
    wall = time.perf_counter() - t0
    sessions = sorted(d for d in out.iterdir() if d.is_dir()) if out.exists() else []
    if not sessions:
        raise RuntimeError(f"gcs fly wrote no session: {p.stderr[-2000:]}")
    summary = json.loads((sessions[-1] / "summary.json").read_text())
    rows = _rows(summary)
    ok = [r for r in rows if r.get("status") == "ok"]
    return {
        "e": [r["e_pos"] for r in ok],
        "aborted": len(rows) - len(ok),
        "wall": wall,
        "rc": p.returncode,
    }


def study_case(omega: float, mode: str, trials: int, out: Path) -> dict:
    """The same case in `gcs study`; {"e": [...], "aborted": n, "wall": s}."""
    cfg = load_config(None, case_overrides(omega, mode))
    text = config_to_toml(cfg) + (
        f'\n[study]\niterations = {trials - 1}\nfloor_trials = 0\nmodel = "config"\njobs = 1\n'
    )
    out.mkdir(parents=True, exist_ok=True)
    conf = out / "study.toml"
    conf.write_text(text)
    t0 = time.perf_counter()
    p = _gcs("study", "--config", str(conf), "--out", str(out / "run"), "--quiet", timeout=900.0)
    wall = time.perf_counter() - t0
    files = sorted((out / "run").rglob("summary.json"))
    if p.returncode != 0 or not files:
        raise RuntimeError(f"gcs study failed: {p.stderr[-2000:]}")
    rows = _rows(json.loads(files[0].read_text()))
    ok = [r for r in rows if r.get("status", "ok") == "ok" and r.get("e_pos") is not None]
    return {"e": [r["e_pos"] for r in ok], "aborted": len(rows) - len(ok), "wall": wall, "rc": 0}


def table(results: dict, trials: int) -> str:
    """The benchmark table: one row per (omega, mode, source)."""
    js = range(trials)
    head = (
        f"{'omega':>5} {'feed-forward':<22} {'run':<6}"
        + "".join(f"{'j=' + str(j):>8}" for j in js)
        + "   " + " ".join(f"{'%' + str(j):>5}" for j in js)
        + f" {'abort':>5} {'vs none':>8}"
    )  # fmt: skip
    lines = [head, "-" * len(head)]
    for (omega, mode, src), r in results.items():
        e = r["e"]
        e0 = e[0] if e else float("nan")
        cells = "".join(f"{x:8.4f}" for x in e) + " " * 8 * (trials - len(e))
        pct = " ".join(f"{100 * x / e0:5.1f}" for x in e) + " " * 6 * (trials - len(e))
        base = results.get((omega, "none", src))
        vs = "-"
        if base and base["e"] and e and mode != "none":
            vs = f"{e[-1] / base['e'][-1]:.2f}"
        lines.append(f"{omega:5.1f} {mode:<22} {src:<6}{cells}   {pct} {r['aborted']:5d} {vs:>8}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--omegas", type=float, nargs="+", default=list(OMEGAS))
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--trials", type=int, default=6, help="trials per campaign (j = 0..5)")
    ap.add_argument("--study-only", action="store_true")
    ap.add_argument("--fly-only", action="store_true")
    ap.add_argument("--out", type=Path, help="folder for the sessions (default: a temp dir)")
    ap.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = ap.parse_args(argv)
    root = args.out or Path(tempfile.mkdtemp(prefix="bench_aggressive-"))
    sources = [s for s in ("study", "fly") if not (
        (s == "fly" and args.study_only) or (s == "study" and args.fly_only))]  # fmt: skip
    modes = list(args.modes)
    if "none" not in modes:
        modes.insert(0, "none")  # the baseline
    results: dict = {}
    for src in sources:
        for omega in args.omegas:
            for mode in modes:
                where = root / f"{src}-w{omega:g}-{mode.replace('+', '_')}"
                run = fly_case if src == "fly" else study_case
                try:
                    r = run(omega, mode, args.trials, where)
                except (RuntimeError, subprocess.TimeoutExpired) as exc:
                    r = {"e": [], "aborted": args.trials, "wall": float("nan"), "error": str(exc)}
                results[(omega, mode, src)] = r
                print(
                    f"{src:<5} omega={omega:g} {mode:<22} e_pos="
                    + " ".join(f"{x:.4f}" for x in r["e"])
                    + f"  aborted={r['aborted']}  {r['wall']:.0f} s",
                    flush=True,
                )
    print()
    print(table(results, args.trials))
    print(f"\nsessions in {root}")
    if args.json:
        args.json.write_text(json.dumps(
            [{"omega": o, "mode": m, "run": s, **r} for (o, m, s), r in results.items()],
            indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
