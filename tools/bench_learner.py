"""Benchmark of the K-ILC update (3 axes) with and without binding bounds, against baselines.

The problem: 3 decoupled axes, each the nominal closed-loop position response
1.71/(s^2 + 1.8 s + 1.71) with 0.05 s delay at f_ILC = 20 Hz; the desired path repeats a
figure-eight (N samples per axis); each trial's output comes from a mismatched plant (gain,
time constant, extra delay) with a repetitive disturbance and 3 mm noise; Table 3.1 weights and
Kalman parameters. Constraint sets:

- ``table3.1``: |u| <= 4 m, |du/dt| <= 25 m/s, |d2u/dt2| <= 20 m/s^2 (Table 3.1): no bound
  binds, every update is the equality-only optimum (one sparse LU solve);
- ``pinned``: Table 3.1 with |d2u/dt2| <= 1 m/s^2 and U(0), U(N-1) pinned to the start and end
  of the path as `gcs` pins them: the bound binds over tens to hundreds of samples per axis;
- ``tight``: |u| <= 0.9 m, |du/dt| <= 0.8 m/s, |d2u/dt2| <= 1.5 m/s^2: binding over most samples.

Each case is a campaign of ``--iterations`` updates of one learner (each trial flies the last
input), as `gcs` runs one, repeated ``--repeats`` times on the same data (the answers must be
identical); per update the least wall time and the least process CPU time over the repeats are
kept, which leaves out what other processes on a shared machine added as far as one repeat
escaped it. Timed per update, in one process, on the same data:

- ``seq``: the campaign's learner (factor and Clarabel solver set up at its first update, then
  only ``q`` and ``b`` change): the figure the targets are about (median and slowest of the
  updates after the first; ``cpu``: the same updates' process time);
- ``fresh`` (baseline): a new learner loaded from the same state, so the update pays the set-up
  (factorisation, Clarabel's symbolic analysis) again: ``fresh/seq`` is what persistence saves;
- ``slsqp`` (baseline, table3.1 at N <= ``--slsqp-max`` only, first repeat): the same QP, dense,
  solved by ``scipy.optimize.minimize(method="SLSQP")`` (the fmincon-like way).

Also printed: the binding rows of the last update (rows of |u|, du, d2u bounds with slack
<= 1e-7 m (per sample) plus the pinned equalities) and the largest difference from the fresh
learner's answer (both paths must agree to solver accuracy).

Usage: ``python -m tools.bench_learner [--sizes 300 1000 3000] [--iterations 6]
[--cases table3.1 pinned tight] [--threads 1] [--slsqp-max 300] [--repeats 3]``

Measured (2-core AMD EPYC VM, load average 1.7 at the start, other work running; defaults;
median / slowest update after the first [ms], wall = process CPU time here; binding rows):

    N = 300 x 3   table3.1 1.3 / 1.3 (0);  pinned 14.0 / 14.4 (216);  tight 16.4 / 19.1 (571)
    N = 3000 x 3  table3.1 3.3 / 3.5 (0);  pinned 150.6 / 156.8 (304);
                  tight 159.9 / 192.2 (5756)
    SLSQP at N = 300 x 3 (table3.1): 2457x the median update; fresh/seq 1.5-1.7 (binding)

Under heavier load (load average 4-5) `tight` at N = 300 x 3 reached 21.5 ms of CPU time.
Clarabel's solve is about 85 % of a binding update at N = 300 x 3 and 95 % at N = 3000 x 3
(about 14 interior-point iterations per axis, each costing about linearly in the KKT rows).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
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
CASES = {
    "table3.1": InputConstraints(u_abs=4.0, du_dt=25.0, d2u_dt2=20.0),
    "pinned": InputConstraints(u_abs=4.0, du_dt=25.0, d2u_dt2=1.0),  # + first/last per N
    "tight": InputConstraints(u_abs=0.9, du_dt=0.8, d2u_dt2=1.5),
}
TARGETS = {300: 0.020, 3000: 0.300}  # [s] per update, bounds binding


def loop(wn2_scale: float, gain: float, delay: float) -> tuple:
    wn2 = 1.71 * wn2_scale
    return ([gain * wn2], [1.0, 1.8 * np.sqrt(wn2_scale), wn2], delay)


def problem(N: int) -> tuple[LiftedModel, LiftedModel, np.ndarray, np.ndarray]:
    """Model, plant, desired output (N, 3) and repetitive disturbance (N, 3)."""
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
    dist = np.column_stack([0.1 * np.sin(0.3 * t), 0.05 * np.sin(0.7 * t), 0.03 * np.cos(t)])
    return model, plant, Yd, dist


def constraints_of(case: str, Yd: np.ndarray) -> InputConstraints:
    cons = CASES[case]
    return dataclasses.replace(cons, first=Yd[0], last=Yd[-1]) if case == "pinned" else cons


def kilc(model, Yd, cons, threads=1) -> KalmanILC:
    return KalmanILC(model, Yd, weights=WEIGHTS, kalman=KALMAN, constraints=cons, threads=threads)


def binding_rows(U: np.ndarray, cons: InputConstraints) -> int:
    """Bound rows (|u|, du, d2u, each side counted once) with slack <= 1e-7 m, plus equalities."""
    d1, d2 = np.diff(U, axis=0), np.diff(U, n=2, axis=0)
    n = 0
    for value, bound in ((U, cons.u_abs), (d1, cons.du_dt * DT), (d2, cons.d2u_dt2 * DT**2)):
        n += int(np.count_nonzero(np.abs(value) >= bound - 1e-7))
    return n + 2 * U.shape[1] * (cons.first is not None)


def slsqp_update(ilc: KalmanILC, U: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """The same K-ILC update with its QP (dense cost and bound rows) handed to SLSQP."""
    model, cons = ilc.model, ilc.constraints
    N, nu = U.shape
    z = (Y - ilc.y_desired) - model.predict(U - ilc.u_nom)
    D_hat = ilc.filter.update(z)  # the Kalman step, as in KalmanILC.update
    c = (D_hat - model.predict(ilc.u_nom)).reshape(-1)
    F = model.F
    H = 2.0 * (F.T @ F + WEIGHTS.du**2 * np.eye(N * nu))
    f = 2.0 * (F.T @ c) - 2.0 * WEIGHTS.du**2 * U.reshape(-1)
    rows, h = [], []
    for i in range(nu):
        E = np.zeros((N, N * nu))
        E[np.arange(N), np.arange(N) * nu + i] = 1.0
        for M, bound in ((E, cons.u_abs), (np.diff(E, axis=0), cons.du_dt * DT),
                         (np.diff(E, n=2, axis=0), cons.d2u_dt2 * DT**2)):  # fmt: skip
            rows += [M, -M]
            h += [np.full(2 * M.shape[0], bound)]
    G, hv = np.vstack(rows), np.concatenate(h)
    res = optimize.minimize(
        lambda x: 0.5 * x @ H @ x + f @ x,
        U.reshape(-1),
        jac=lambda x: H @ x + f,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: hv - G @ x, "jac": lambda x: -G}],
        options={"maxiter": 500, "ftol": 1e-10},
    )
    return res.x.reshape(N, nu)


def campaign(N: int, case: str, iterations: int, threads: int, slsqp: bool) -> dict:
    """Times [s] per update of one campaign (see the module docstring) and its checks."""
    model, plant, Yd, dist = problem(N)
    cons = constraints_of(case, Yd)
    x0 = plant.equilibrium_state(Yd[0])
    rng = np.random.default_rng(1)
    kilc(model, Yd, cons).update(Yd, plant.predict(Yd, x0=x0))  # warm-up: imports, caches
    seq = kilc(model, Yd, cons, threads)
    out = {"seq": [], "cpu": [], "fresh": [], "slsqp": float("nan"), "dU": 0.0}
    out["dU_slsqp"] = float("nan")
    U = seq.initial_input()
    for j in range(iterations):
        Y = plant.predict(U, x0=x0) + dist + rng.normal(0.0, 0.003, (N, 3))
        state = seq.state_dict()
        t0, c0 = time.perf_counter(), time.process_time()
        U_next = seq.update(U, Y)
        out["seq"].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)
        viol = max(constraint_violation(U_next, cons, DT, U).values())
        if viol > 1e-6:
            raise SystemExit(f"constraint violated by {viol:g} at N={N}, update {j}")
        fresh = kilc(model, Yd, cons, threads)
        fresh.load_state_dict(state)
        t0 = time.perf_counter()
        U_fresh = fresh.update(U, Y)
        out["fresh"].append(time.perf_counter() - t0)
        out["dU"] = max(out["dU"], float(np.max(np.abs(U_fresh - U_next))))
        if slsqp and j == iterations - 1:
            other = kilc(model, Yd, cons)
            other.load_state_dict(state)
            t0 = time.perf_counter()
            U_sl = slsqp_update(other, U, Y)
            out["slsqp"] = time.perf_counter() - t0
            out["dU_slsqp"] = float(np.max(np.abs(U_sl - U_next)))
        U = U_next
    out["binding"] = binding_rows(U, cons)
    out["U"] = U
    return out


def best_of(runs: list[dict]) -> dict:
    """Per update, the least time over repeated campaigns (same data, same answers): the time
    other processes on the machine added is left out as far as a repeat avoided it."""
    for r in runs[1:]:
        if not np.array_equal(r["U"], runs[0]["U"]):
            raise SystemExit("repeated campaigns gave different inputs")
    out = dict(runs[0])
    for key in ("seq", "cpu", "fresh"):
        out[key] = list(np.min([r[key] for r in runs], axis=0))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000])
    ap.add_argument("--iterations", type=int, default=6, help="updates per campaign (>= 2)")
    ap.add_argument("--cases", choices=sorted(CASES), nargs="+", default=list(CASES))
    ap.add_argument("--threads", type=int, default=1, help="threads for the per-axis QPs")
    ap.add_argument("--slsqp-max", type=int, default=300, help="largest N for SLSQP (table3.1)")
    ap.add_argument("--repeats", type=int, default=3, help="campaigns per case; least time kept")
    args = ap.parse_args(argv)
    if args.iterations < 2:
        ap.error("--iterations: need at least 2 updates")
    if args.repeats < 1:
        ap.error("--repeats: need at least 1")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"K-ILC update, 3 axes; {args.iterations} updates per campaign, least of "
        f"{args.repeats} campaigns per update; times [ms] (cpu: process time); "
        f"{platform.processor() or platform.machine()}, cpus={os.cpu_count()}, "
        f"threads={args.threads}, load average (1 min) at start {load:.1f}"
    )
    worst: dict[tuple[str, int], tuple[float, float]] = {}
    for case in args.cases:
        print(f"\n{case}: {CASES[case]}" + (" + first/last pinned" if case == "pinned" else ""))
        print(
            f"{'N/axis':>7} {'binding':>8} {'first':>8} {'median':>8} {'slowest':>8} "
            f"{'cpu med':>8} {'cpu max':>8} {'fresh':>8} {'fresh/seq':>9} {'slsqp':>9} "
            f"{'slsqp/seq':>9} {'|dU| fresh':>10} {'|dU| slsqp':>10}"
        )
        for N in args.sizes:
            slsqp = case == "table3.1" and args.slsqp_max >= N
            runs = [campaign(N, case, args.iterations, args.threads, slsqp and k == 0)
                    for k in range(args.repeats)]  # fmt: skip
            r = best_of(runs)
            later, cpu = r["seq"][1:], r["cpu"][1:]
            med, slow = statistics.median(later), max(later)
            fresh = statistics.median(r["fresh"][1:])
            worst[case, N] = slow, max(cpu)
            print(
                f"{N:>7} {r['binding']:>8} {1e3 * r['seq'][0]:>8.1f} {1e3 * med:>8.1f} "
                f"{1e3 * slow:>8.1f} {1e3 * statistics.median(cpu):>8.1f} {1e3 * max(cpu):>8.1f} "
                f"{1e3 * fresh:>8.1f} {fresh / med:>9.2f} "
                f"{1e3 * r['slsqp']:>9.0f} {r['slsqp'] / med:>9.0f} {r['dU']:>10.1e} "
                f"{r['dU_slsqp']:>10.1e}",
                flush=True,
            )
    print("\ntargets (slowest update after the first, bounds binding; wall, then cpu):")
    for (case, N), (slow, slow_cpu) in worst.items():
        if N in TARGETS and case != "table3.1":
            verdict = "ok" if slow <= TARGETS[N] else "MISS"
            print(
                f"  {case:>8} N={N}x3 <= {1e3 * TARGETS[N]:.0f} ms: {1e3 * slow:.1f} ms {verdict}"
                f" (cpu {1e3 * slow_cpu:.1f} ms)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
