"""Benchmark of one K-ILC update (3 axes, all inequality constraints) against baselines.

The problem: 3 decoupled axes, each the nominal closed-loop position response
1.71/(s^2 + 1.8 s + 1.71) with 0.05 s delay at f_ILC = 20 Hz; the desired path repeats a
figure-eight (N samples per axis); the measured output comes from a mismatched plant (gain,
time constant, extra delay) with a repetitive disturbance and 3 mm noise; Table 3.1 weights,
Kalman parameters and constraints (|u| <= 4 m, |du/dt| <= 25 m/s, |d2u/dt2| <= 20 m/s^2), plus
a tight-constraint variant in which the bounds bind.

Timed, in one process and on the same data:
- ``sparse``: ``KalmanILC.update`` with the sparse QP; ``cold`` = the first update of a fresh
  learner (built outside the timing; the update factorises / sets up its solvers), ``warm`` = a
  later update of the same learner on the same data (factorisations, solver setup and the
  active bounds of the last optimum reused: the steady state of a campaign, at its best);
- ``dense``: the same update with the dense lifted formulation (capped by ``--dense-max``);
- ``slsqp``: the same QP (the identical cost and constraint rows) solved by
  ``scipy.optimize.minimize(method="SLSQP")``, the fmincon-like baseline (one run, capped by
  ``--slsqp-max``; 300 for the Table 3.1 set, 100 for the tight one, which SLSQP solves far
  slower). ``|dU|`` columns: largest difference of the dense / SLSQP input from the sparse one.

Prints medians [ms], ratios to the sparse cold update, the growth exponent of the sparse update
time in N (least-squares slope of log t against log N) and the targets of issue 2.

Sequential updates with binding bounds (``--sequential``, on by default): a K-ILC campaign of
``--iterations`` updates on the mismatched plant (each trial flies the last input), as `gcs`
runs one, with bounds that bind: ``pinned`` - U(0) and U(N-1) pinned to the start and end
of the path as `gcs` pins them, |d2u/dt2| <= 1 m/s^2 binding over tens to a hundred samples per
axis; ``tight`` - the tight set above, binding over most samples. Timed per update, on the same
data: ``seq`` - the campaign's one learner (factor, cached columns and the last active rows
reused); ``fresh`` - a new learner loaded from the same state; ``ip`` - the same with
``active_set_rounds=0`` (Clarabel whenever a bound binds: the baseline without the active-set
step). Columns: the first update, median and max of the later ones, ratios to ``seq``, the
largest input difference from ``ip`` (solver tolerance) and how the per-axis QPs ended
(e = equality optimum, a = active-set rounds, i = interior point) with the most rounds taken.

Usage: ``python -m tools.bench_learner [--sizes 300 1000 3000] [--repeats 5] [--threads 1]
[--iterations 6] [--no-sequential]``

Measured (2 cores, other work running, load average 1.2-1.7; medians [ms] at N = 300 / 1000 /
3000 per axis, two runs):

    table3.1 cold        8 / 11-15 / 24-29   exponent 0.48-0.57; SLSQP at 300: 786-923x slower
    tight cold          67-72 / 61-124 / 192-261
    sequential pinned   seq 24-57 / 52-98 / 75-108, slowest update at 3000: 218-229;
                        ip (Clarabel only) / seq = 0.8-1.1 / 1.4-1.8 / 2.8-3.8
    sequential tight    seq 23-63 / 55-59 / 171-179, slowest at 3000: 224-272;
                        ip / seq = 0.7-1.4 / 1.5-1.7 / 1.6-1.8

Before the dual active-set rounds (same script and machine): tight warm at 3000 27.7 s (held
rows of a relative multiplier threshold: SuperLU fill ~350x), tight cold 621 ms.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

import numpy as np
from scipy import optimize

from learner import InputConstraints, KalmanILC, KalmanParams, LiftedModel, Weights
from learner.qp import constraint_violation

DT = 0.05
NOMINAL = ([1.71], [1.0, 1.8, 1.71], 0.05)
WEIGHTS = Weights(e=1.0, du=0.6)
KALMAN = KalmanParams(p0=100.0, sigma=0.1, eta=0.01)
CONSTRAINTS = {
    "table3.1": InputConstraints(u_abs=4.0, du_dt=25.0, d2u_dt2=20.0),
    "tight": InputConstraints(u_abs=0.9, du_dt=0.8, d2u_dt2=1.5),
}


def loop(wn2_scale: float, gain: float, delay: float) -> tuple:
    wn2 = 1.71 * wn2_scale
    return ([gain * wn2], [1.0, 1.8 * np.sqrt(wn2_scale), wn2], delay)


def problem(N: int, seed: int = 0) -> tuple[LiftedModel, np.ndarray, np.ndarray, np.ndarray]:
    """Model, desired output, initial input U0 and measured output Y0 for N samples per axis."""
    model = LiftedModel.from_transfer_functions([NOMINAL] * 3, dt=DT, n_samples=N)
    plant = LiftedModel.from_transfer_functions(
        [loop(1 / 1.3**2, 1.2, 0.10), loop(1 / 0.7**2, 0.8, 0.10), loop(1 / 0.7**2, 1.1, 0.15)],
        dt=DT,
        n_samples=N,
    )
    t = (np.arange(N) + 1) * DT
    w = 2 * np.pi / 12.0  # one figure-eight every 12 s, repeated
    ramp = np.clip(t / 2.0, 0.0, 1.0) * np.clip((t[-1] - t) / 2.0, 0.0, 1.0)
    Yd = np.column_stack(
        [0.5 * np.sin(2 * w * t) * ramp, (np.cos(w * t) - 1.0) * ramp, -1.5 + 0.2 * np.sin(w * t)]
    )
    rng = np.random.default_rng(seed)
    U0 = Yd.copy()
    x0 = plant.equilibrium_state(U0[0])
    dist = np.column_stack([0.1 * np.sin(0.3 * t), 0.05 * np.sin(0.7 * t), 0.03 * np.cos(t)])
    Y0 = plant.predict(U0, x0=x0) + dist + rng.normal(0.0, 0.003, (N, 3))
    return model, Yd, U0, Y0


def kilc(model, Yd, cons, formulation="auto", threads=1, **kw) -> KalmanILC:
    return KalmanILC(
        model,
        Yd,
        weights=WEIGHTS,
        kalman=KALMAN,
        constraints=cons,
        formulation=formulation,
        threads=threads,
        **kw,
    )


def slsqp_update(model: LiftedModel, Yd, U0, Y0, cons: InputConstraints) -> np.ndarray:
    """The same K-ILC update with the QP handed to SLSQP (dense cost and constraint rows)."""
    N, nu = U0.shape
    ilc = kilc(model, Yd, cons)
    # the Kalman step of the update, as in KalmanILC.update
    z = (Y0 - Yd) - model.predict(U0 - ilc.u_nom)
    D_hat = ilc.filter.update(z)
    c = (D_hat - model.predict(ilc.u_nom)).reshape(-1)
    F = model.F
    we2 = ilc.qp.we2.reshape(-1)
    wd2 = (ilc.qp.wdu2 + ilc.qp.wu2 + ilc.qp.wv2).reshape(-1)
    H = 2.0 * (F.T @ (we2[:, None] * F) + np.diag(wd2))
    f = 2.0 * (F.T @ (we2 * c)) - 2.0 * (ilc.qp.wdu2 * U0 + ilc.qp.wv2 * ilc.u_nom).reshape(-1)
    # each per-axis part's rows act on its axis's samples of the row-major lifted input
    h = np.concatenate([part.h for _, part in ilc.qp.parts])
    G_full = np.zeros((h.size, N * nu))
    row = 0
    for axes, part in ilc.qp.parts:
        G_full[row : row + part.G.shape[0], np.arange(N) * nu + axes[0]] = part.G.toarray()
        row += part.G.shape[0]
    res = optimize.minimize(
        lambda x: 0.5 * x @ H @ x + f @ x,
        U0.reshape(-1),
        jac=lambda x: H @ x + f,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: h - G_full @ x, "jac": lambda x: -G_full}],
        options={"maxiter": 500, "ftol": 1e-10},
    )
    return res.x.reshape(N, nu)


def first_update_time(model, Yd, U0, Y0, cons, repeats, **kw) -> tuple[float, np.ndarray]:
    """Median time of the first update of a fresh learner (built outside the timing)."""
    times, U = [], None
    for _ in range(repeats):
        ilc = kilc(model, Yd, cons, **kw)
        t0 = time.perf_counter()
        U = ilc.update(U0, Y0)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), U


def bench_size(N: int, cons: InputConstraints, args, slsqp_max: int) -> tuple:
    model, Yd, U0, Y0 = problem(N)
    kilc(model, Yd, cons).update(U0, Y0)  # warm-up: Markov parameters, imports, caches
    t_cold, U_sp = first_update_time(model, Yd, U0, Y0, cons, args.repeats, threads=args.threads)
    viol = max(constraint_violation(U_sp, cons, DT).values())
    if viol > 1e-6:
        raise SystemExit(f"constraint violated by {viol:g} at N={N}")
    warm = kilc(model, Yd, cons, threads=args.threads)
    warm.update(U0, Y0)
    state = warm.state_dict()
    times = []
    for _ in range(args.repeats):
        warm.load_state_dict(state)  # same data every repeat; the solver structure is kept
        t0 = time.perf_counter()
        warm.update(U0, Y0)
        times.append(time.perf_counter() - t0)
    t_warm = statistics.median(times)
    t_dense = t_sl = d_de = d_sl = float("nan")
    if args.dense_max >= N:
        _ = model.F  # the dense lifted matrix belongs to the model and is built once
        t_dense, U_de = first_update_time(
            model, Yd, U0, Y0, cons, max(1, args.repeats // 2), formulation="dense"
        )
        d_de = float(np.max(np.abs(U_de - U_sp)))
    if slsqp_max >= N:
        t0 = time.perf_counter()
        U_sl = slsqp_update(model, Yd, U0, Y0, cons)
        t_sl = time.perf_counter() - t0
        d_sl = float(np.max(np.abs(U_sl - U_sp)))
    return t_cold, t_warm, t_dense, t_sl, d_de, d_sl


SEQUENTIAL = {
    "pinned": InputConstraints(u_abs=4.0, du_dt=25.0, d2u_dt2=1.0),  # + first/last per N
    "tight": CONSTRAINTS["tight"],
}


def sequential_size(N: int, cname: str, iterations: int, threads: int) -> dict:
    """Times [s] and agreement of the updates of one campaign (see the module docstring)."""
    model, Yd, U0, _ = problem(N)
    plant = LiftedModel.from_transfer_functions(
        [loop(1 / 1.3**2, 1.2, 0.10), loop(1 / 0.7**2, 0.8, 0.10), loop(1 / 0.7**2, 1.1, 0.15)],
        dt=DT,
        n_samples=N,
    )
    t = (np.arange(N) + 1) * DT
    dist = np.column_stack([0.1 * np.sin(0.3 * t), 0.05 * np.sin(0.7 * t), 0.03 * np.cos(t)])
    cons = SEQUENTIAL[cname]
    if cname == "pinned":
        cons = dataclasses.replace(cons, first=Yd[0], last=Yd[-1])
    x0 = plant.equilibrium_state(U0[0])
    rng = np.random.default_rng(1)
    seq = kilc(model, Yd, cons, threads=threads)
    kilc(model, Yd, cons).update(U0, plant.predict(U0, x0=x0))  # warm-up (imports, caches)
    out = {"seq": [], "fresh": [], "ip": [], "dU": 0.0, "paths": "", "rounds": 0}
    U = seq.initial_input()
    for j in range(iterations):
        Y = plant.predict(U, x0=x0) + dist + rng.normal(0.0, 0.003, (N, 3))
        state = seq.state_dict()
        t0 = time.perf_counter()
        U_next = seq.update(U, Y)
        out["seq"].append(time.perf_counter() - t0)
        if j:
            out["paths"] += "".join(p.last_path[0] for _, p in seq.qp.parts) + " "
            out["rounds"] = max(
                [out["rounds"]] + [p.last_stats["active_set_rounds"] for _, p in seq.qp.parts]
            )
        viol = max(constraint_violation(U_next, cons, DT, U).values())
        if viol > 1e-6:
            raise SystemExit(f"constraint violated by {viol:g} at N={N}, update {j}")
        for name, kw in (("fresh", {}), ("ip", {"active_set_rounds": 0})):
            other = kilc(model, Yd, cons, threads=threads, **kw)
            other.load_state_dict(state)
            t0 = time.perf_counter()
            U_other = other.update(U, Y)
            out[name].append(time.perf_counter() - t0)
            if name == "ip":
                out["dU"] = max(out["dU"], float(np.max(np.abs(U_other - U_next))))
        U = U_next
    return out


def sequential_table(args) -> None:
    print(
        f"\nsequential updates with binding bounds: {args.iterations} updates of one campaign; "
        "first / median / max of the later ones [ms]"
    )
    for cname in args.sequential_cases:
        print(
            f"\nconstraints: {cname} {SEQUENTIAL[cname]}" + (" + first/last" * (cname == "pinned"))
        )
        print(
            f"{'N/axis':>7} {'first':>8} {'seq med':>8} {'seq max':>8} {'fresh':>8} {'ip':>8} "
            f"{'fresh/seq':>9} {'ip/seq':>7} {'|dU| ip':>8} {'rounds':>6}  paths (updates 1..)"
        )
        med = {}
        worst = {}
        for N in args.sizes:
            r = sequential_size(N, cname, args.iterations, args.threads)
            later = r["seq"][1:]
            m_seq = statistics.median(later)
            m_fr = statistics.median(r["fresh"][1:])
            m_ip = statistics.median(r["ip"][1:])
            med[N], worst[N] = m_seq, max(r["seq"])
            print(
                f"{N:>7} {1e3 * r['seq'][0]:>8.1f} {1e3 * m_seq:>8.1f} {1e3 * max(later):>8.1f} "
                f"{1e3 * m_fr:>8.1f} {1e3 * m_ip:>8.1f} {m_fr / m_seq:>9.2f} {m_ip / m_seq:>7.2f} "
                f"{r['dU']:>8.1e} {r['rounds']:>6}  {r['paths'].strip()}",
                flush=True,
            )
        if len(med) >= 2:
            ns = np.array(sorted(med))
            slope = np.polyfit(np.log(ns), np.log([med[n] for n in ns]), 1)[0]
            print(f"growth exponent (seq median, log t vs log N): {slope:.2f}")
        big = [n for n in worst if n >= 3000]
        for n in big:
            ok = "ok" if worst[n] < 1.0 else "MISS"
            print(f"  every update at N={n}x3 < 1000 ms: slowest {1e3 * worst[n]:.1f} ms  {ok}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dense-max", type=int, default=1000, help="largest N for the dense path")
    ap.add_argument(
        "--slsqp-max",
        type=int,
        default=300,
        help="largest N for SLSQP (table3.1; the tight set, which SLSQP solves far slower, <= 100)",
    )
    ap.add_argument("--threads", type=int, default=1, help="threads for the per-axis QPs")
    ap.add_argument(
        "--constraints", choices=sorted(CONSTRAINTS), nargs="+", default=["table3.1", "tight"]
    )
    ap.add_argument("--iterations", type=int, default=6, help="updates of a sequential campaign")
    ap.add_argument(
        "--no-sequential", dest="sequential", action="store_false", help="skip the campaigns"
    )
    ap.add_argument(
        "--sequential-cases", choices=sorted(SEQUENTIAL), nargs="+", default=["pinned", "tight"]
    )
    args = ap.parse_args(argv)
    if args.iterations < 2:
        ap.error("--iterations: need at least 2 updates")

    print("one K-ILC update, 3 axes, |u|, du/dt, d2u/dt2 bounds; times are medians [ms]")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"repeats={args.repeats} threads={args.threads} cpus={os.cpu_count()} "
        f"load average (1 min) at start={load:.1f}"
    )
    summary: dict[str, dict[int, float]] = {}
    for cname in args.constraints:
        cons = CONSTRAINTS[cname]
        print(f"\nconstraints: {cname} {cons}")
        print(
            f"{'N/axis':>7} {'cold':>9} {'warm':>9} {'dense':>9} {'slsqp':>10} "
            f"{'dense/cold':>10} {'slsqp/cold':>10} {'|dU| sp-de':>10} {'|dU| sp-sl':>10}"
        )
        cold_times = {}
        for N in args.sizes:
            row = bench_size(
                N,
                cons,
                args,
                slsqp_max=args.slsqp_max if cname == "table3.1" else min(args.slsqp_max, 100),
            )
            t_cold, t_warm, t_dense, t_sl, d_de, d_sl = row
            cold_times[N] = t_cold
            print(
                f"{N:>7} {1e3 * t_cold:>9.1f} {1e3 * t_warm:>9.1f} {1e3 * t_dense:>9.1f} "
                f"{1e3 * t_sl:>10.1f} {t_dense / t_cold:>10.1f} {t_sl / t_cold:>10.0f} "
                f"{d_de:>10.1e} {d_sl:>10.1e}",
                flush=True,
            )
            summary.setdefault(cname, {})[N] = t_cold
            summary.setdefault(cname + ":warm", {})[N] = t_warm
            if np.isfinite(t_sl):
                summary.setdefault(cname + ":slsqp_ratio", {})[N] = t_sl / t_cold
        if len(cold_times) >= 2:
            ns = np.array(sorted(cold_times))
            ts = np.array([cold_times[n] for n in ns])
            slope = np.polyfit(np.log(ns), np.log(ts), 1)[0]
            print(f"growth exponent (cold, log t vs log N): {slope:.2f}")
            summary.setdefault(cname + ":exponent", {})[0] = slope

    if "table3.1" in summary:
        s = summary["table3.1"]
        print("\ntargets (table3.1 constraints, cold update):")
        for n, limit in ((300, 0.020), (3000, 0.300)):
            if n in s:
                verdict = "ok" if s[n] <= limit else "MISS"
                print(f"  N={n}x3 <= {1e3 * limit:.0f} ms: {1e3 * s[n]:.1f} ms  {verdict}")
        if "table3.1:exponent" in summary:
            e = summary["table3.1:exponent"][0]
            print(f"  exponent <= 1.2   : {e:.2f}  {'ok' if e <= 1.2 else 'MISS'}")
        r = summary.get("table3.1:slsqp_ratio", {}).get(300)
        if r is not None:
            print(f"  >= 100x SLSQP at N=300x3: {r:.0f}x  {'ok' if r >= 100 else 'MISS'}")
    if args.sequential:
        sequential_table(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
