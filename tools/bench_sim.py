"""Benchmark: real-time factor of the in-process physics + controller core (tools.sim).

Flies the reference figure-eight (position setpoints at 50 Hz) for a few seconds per repeat and
reports the median cost of one controller tick (physics RK4 + cascade) and the real-time factor
(simulated seconds per wall second; target >= 4 on a 2-core machine). As a baseline in the same
process it times one physics step with rotorpy's own `Multirotor.step` (solve_ivp per step) and
with this package's RK4, and prints the ratio.

    python tools/bench_sim.py [--preset micro270|sih] [--seconds 10] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from rotorpy.vehicles.multirotor import Multirotor

from tools.sim import SimConfig, Simulator


def flight_rtf(preset: str, seconds: float, repeats: int, turbulence: bool) -> list[float]:
    """Wall time per simulated second for each repeat of a figure-eight flight."""
    cfg = {"vehicle": {"preset": preset}}
    if turbulence:
        cfg["wind"] = {"dryden_sigma": [0.2, 0.2, 0.05]}
        cfg["noise"] = {"pos_std": 0.001, "vel_std": 0.005}
    sim = Simulator(SimConfig.from_dict(cfg), seed=0)
    out = []
    for _ in range(repeats):
        sim.reset()
        sim.arm()
        sim.set_target(pos=(0.0, 1.0, -1.5))
        sim.step(3.0)
        dt = 0.02
        n = int(seconds / dt)
        t0 = time.perf_counter()
        for k in range(n):
            t = k * dt
            sim.set_target(pos=(0.5 * np.sin(2 * t), np.cos(t), -1.5))
            sim.step(dt)
        out.append((time.perf_counter() - t0) / (n * dt))
    return out


def physics_step_costs(preset: str, n: int) -> tuple[float, float]:
    """Median seconds per 4 ms physics step: rotorpy Multirotor.step vs our RK4."""
    sim = Simulator(SimConfig.from_dict({"vehicle": {"preset": preset}}), seed=0)
    model = sim.model
    dyn = sim.dynamics
    ref = Multirotor(model.to_rotorpy(), aero=True, enable_ground=False)
    w_cmd = np.full(4, model.w_max * np.sqrt(model.hover_throttle))
    state = {
        "x": np.array([0.0, 0.0, 1.5]),
        "v": np.zeros(3),
        "q": np.array([0.0, 0.0, 0.0, 1.0]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": w_cmd.copy(),
    }
    s = np.zeros(17)
    s[2] = -1.5
    s[6] = 1.0
    s[13:] = w_cmd
    wind = np.zeros(3)
    t_ref, t_ours = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        state = ref.step(state, {"cmd_motor_speeds": w_cmd}, sim.dt)
        t1 = time.perf_counter()
        s = dyn.rk4(s, w_cmd, wind, sim.dt)
        t2 = time.perf_counter()
        t_ref.append(t1 - t0)
        t_ours.append(t2 - t1)
    return statistics.median(t_ref), statistics.median(t_ours)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=["micro270", "sih"], default=None)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    presets = [args.preset] if args.preset else ["micro270", "sih"]
    for preset in presets:
        rate = Simulator(SimConfig.from_dict({"vehicle": {"preset": preset}})).dt
        t_ref, t_ours = physics_step_costs(preset, 500)
        print(
            f"[{preset}] physics step ({rate * 1e3:.0f} ms): rotorpy Multirotor.step "
            f"{t_ref * 1e6:.0f} us, tools.sim RK4 {t_ours * 1e6:.0f} us, "
            f"ratio {t_ref / t_ours:.1f}x"
        )
        for turb in (False, True):
            costs = flight_rtf(preset, args.seconds, args.repeats, turb)
            med = statistics.median(costs)
            label = "turbulence+noise" if turb else "calm"
            print(
                f"[{preset}] figure-eight {label}: median tick (physics + controller) "
                f"{med * rate * 1e6:.0f} us, real-time factor {1.0 / med:.1f}x "
                f"(min {1.0 / max(costs):.1f}x, max {1.0 / min(costs):.1f}x, "
                f"{args.repeats} x {args.seconds:.0f} s, target >= 4x)"
            )


if __name__ == "__main__":
    main()
