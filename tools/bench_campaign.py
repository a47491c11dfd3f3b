"""Learning benchmark: `gcs fly --sim` on the default figure-eight (s = 1 m, omega = 1 rad/s, 2D),
e_pos_j in m and e_pos_j / e_pos_0, with the shipped defaults (acceleration feed-forward), with
position setpoints only, and with the `reference` preset (Table 3.1, position-only as the
reference flew; every other key, e.g. the equality constraints, as shipped), each campaign
against its own seeded mockpx4 over real UDP MAVLink and Zenoh. Targets: position-only
<= 12 % at j = 1, <= 5 % at j = 2 (the reference's own flight, Table 4.5: 100 / 14.8 / 7.3 %);
the shipped defaults an e_pos at every j no larger than position-only's. The ratios of the
modes do not compare: feed-forward starts about 9 times closer (e_pos_0 8 cm, not 73 cm).

    python tools/bench_campaign.py [--trials 3] [--seeds 0,1,2] [--set KEY=VALUE ...]

About 1 minute per campaign (three per seed). Prints each campaign's Table-4.5-like table, then
a summary: e_pos per trial and the ratios, whole trajectory and figure-eight only. The README
("Performance") quotes the latest run.

On a busy computer the mock falls behind the wall clock now and then ("physics ... behind the
wall clock: skipping" in its log): a trial flown through such a stall carries a one-off error
that the learner partly learns, e.g. 10-15 % at j = 1 in a run at load average ~6 on 2 CPUs.
Pass `--logs DIR` and check the logs before quoting figures.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile

from gcs.engine.campaign import CampaignError, final_table
from gcs.engine.runtime import flight_runtime
from gcs.runner import FlyOptions, open_campaign, parse_overrides

POSITION_ONLY = {"trajectory.feedforward": "none", "trajectory.interpolation": "linear"}
CONFIGURATIONS = (
    ("shipped defaults", {}),
    ("position-only", POSITION_ONLY),
    ("reference preset", {"learner.preset": "reference", **POSITION_ONLY}),
)


async def campaign(trials: int, overrides: dict, out: str, log: str | None):
    """The trials flown and the error that stopped the campaign early ("" if none)."""
    opts = FlyOptions(sim=True, trials=trials, out=out, overrides=overrides, sim_log=log)
    with flight_runtime():  # as `gcs fly` runs
        return await _campaign(opts)


async def _campaign(opts: FlyOptions):
    error = ""
    async with open_campaign(opts) as c:
        try:
            await c.connect()
            await c.run()
        except CampaignError as exc:
            error = f"campaign stopped: {exc}"
    return c.results, error


def pct(x) -> str:
    return "  -  " if x is None else f"{100 * x:5.1f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--seeds", default="0", help="comma-separated sim seeds (default 0)")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--logs", default=None, help="folder for the mocks' logs (default: none)")
    args = p.parse_args()
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    user = parse_overrides(args.overrides)
    rows = []
    with tempfile.TemporaryDirectory() as out:
        for seed in seeds:
            for name, extra in CONFIGURATIONS:
                overrides = {"sim.seed": seed, **user, **extra}
                log = f"{args.logs}/mockpx4-{name.split()[0]}-{seed}.log" if args.logs else None
                results, error = asyncio.run(campaign(args.trials, overrides, out, log))
                print(f"\n== {name}, seed {seed}\n{final_table(results)}", flush=True)
                if error:
                    print(error, flush=True)
                rows.append((name, seed, results, error))
    print("\nsummary: e_pos_j [m], whole trajectory")
    print(
        f"{'configuration':<18}{'seed':>5}"
        + "".join(f"{'j=' + str(j):>9}" for j in range(args.trials))
    )
    for name, seed, res, _ in rows:
        cells = "".join(f"{r.e_pos:9.4f}" if r.e_pos is not None else f"{'-':>9}" for r in res)
        print(f"{name:<18}{seed:>5}{cells}")
    js = range(1, args.trials)
    print("\nsummary: e_pos_0 [m] and e_pos_j / e_pos_0 [%], whole trajectory | figure-eight only")
    head = "".join(f"{'j=' + str(j):>7}" for j in js)
    print(f"{'configuration':<18}{'seed':>5}{'e_pos_0':>9}{head}  |{'e_pos_0':>8}{head}  status")
    for name, seed, res, error in rows:
        first = res[0] if res else None
        whole = "".join(f"{pct(res[j].ratio) if len(res) > j else '  -  ':>7}" for j in js)
        win = "".join(f"{pct(res[j].ratio_window) if len(res) > j else '  -  ':>7}" for j in js)
        e0 = f"{first.e_pos:.4f}" if first and first.e_pos is not None else "-"
        e0w = f"{first.e_pos_window:.4f}" if first and first.e_pos_window is not None else "-"
        bad = [f"j={r.j}: {r.status}" for r in res if not r.ok]
        notes = [f"j={r.j}: {r.learner_note}" for r in res if r.learner_note]
        status = "; ".join(bad + notes + ([error] if error else [])) or "all ok"
        print(f"{name:<18}{seed:>5}{e0:>9}{whole}  |{e0w:>8}{win}  {status}")


if __name__ == "__main__":
    main()
