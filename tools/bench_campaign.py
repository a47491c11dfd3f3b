"""Learning benchmark: `gcs fly --sim` on the default figure-eight (s = 1 m, omega = 1 rad/s),
e_pos_j / e_pos_0 at j = 1 and j = 2, with the shipped defaults and with the `reference` preset
(Table 3.1), each against its own mockpx4 (seeded). Targets (shipped defaults): <= 12 % at j = 1,
<= 5 % at j = 2; the reference's own flight (Table 4.5): 100 / 14.8 / 7.3 %.

    python tools/bench_campaign.py [--trials 3] [--seed 0] [--set KEY=VALUE ...]

About 1 minute per campaign.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile

from gcs.campaign import final_table
from gcs.runner import FlyOptions, open_campaign, parse_overrides


async def campaign(trials: int, overrides: dict, out: str):
    opts = FlyOptions(sim=True, trials=trials, out=out, overrides=overrides)
    async with open_campaign(opts) as c:
        await c.connect()
        await c.run()
    return c.results


def pct(x) -> str:
    return "   -  " if x is None else f"{100 * x:5.1f}%"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args()
    base = {"sim.seed": args.seed, **parse_overrides(args.overrides)}
    rows = []
    with tempfile.TemporaryDirectory() as out:
        for name, extra in (
            ("shipped defaults", {}),
            ("reference preset", {"learner.preset": "reference"}),
        ):
            results = asyncio.run(campaign(args.trials, {**base, **extra}, out))
            print(f"\n== {name}\n{final_table(results)}", flush=True)
            rows.append((name, results))
    print("\nsummary (whole trajectory; figure-eight only in brackets)")
    print(f"{'configuration':<20}{'e_pos_0 [m]':>12}{'j=1':>16}{'j=2':>16}")
    for name, res in rows:
        e0 = res[0].e_pos if res and res[0].e_pos is not None else float("nan")
        cells = []
        for j in (1, 2):
            r = res[j] if len(res) > j else None
            cells.append(
                "      -       " if r is None else f"{pct(r.ratio)} ({pct(r.ratio_window)})"
            )
        print(f"{name:<20}{e0:>12.4f}{cells[0]:>16}{cells[1]:>16}")


if __name__ == "__main__":
    main()
