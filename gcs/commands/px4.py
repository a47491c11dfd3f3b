"""`gcs px4 check | setup | restore | logs`: is the vehicle ready for mocap flight, make it so,
undo; download its flight logs.

  gcs px4 check   [--sim] [--config FILE] [--set K=V ...]
  gcs px4 setup   [--sim] [--config FILE] [--set K=V ...] [--apply] [--yes] [--backup FILE]
  gcs px4 restore FILE [--sim] [--config FILE] [--set K=V ...]
  gcs px4 logs    SESSION [--url URL] [--last N]   (gcs.px4.logs)

`check` connects (vehicle and mocap, forwarding mocap as a flight does), sets the EKF origin
when there is none, reads the parameters and prints the table (item, value, required, status,
why); exit 0 only when the vehicle is ready. `setup` shows the changes; `--apply` writes them
(after a confirmation unless `--yes`), saving the previous values to `--backup FILE` (default
`px4-params-<date-time>.json` here) first and rebooting the autopilot when a parameter needs
it. `restore FILE` writes a backup back. Exit codes: 0 ready / done, 1 error, 2 bad
configuration, 4 not ready.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

from gcs.options import add_set_argument
from gcs.px4.logs import add_logs_parser, run_logs

__all__ = ["add_px4_parser", "run_px4"]

NOT_READY = 4


def add_px4_parser(sub) -> None:
    p = sub.add_parser("px4", help="check, set up and restore the autopilot's parameters")
    s = p.add_subparsers(dest="px4_command", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--config", metavar="FILE", help="TOML configuration file")
        q.add_argument("--sim", action="store_true", help="the embedded simulated vehicle")
        add_set_argument(q)

    common(s.add_parser("check", help="is the vehicle ready for mocap flight (exit 0: ready)"))
    setup = s.add_parser("setup", help="show (and with --apply write) the parameter changes")
    common(setup)
    setup.add_argument("--apply", action="store_true", help="write the changes")
    setup.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    setup.add_argument(
        "--backup", metavar="FILE", help="previous values go here (default px4-params-<date>.json)"
    )
    restore = s.add_parser("restore", help="write the values of a backup back")
    restore.add_argument("file", metavar="FILE", help="a backup written by `gcs px4 setup`")
    common(restore)
    add_logs_parser(s)


def run_px4(args: argparse.Namespace) -> int:
    if args.px4_command == "logs":
        return run_logs(args)
    return asyncio.run(_run(args))


async def _connected(campaign, wait_s: float = 10.0) -> None:
    """Connect and wait for mocap and the autopilot's telemetry (a few seconds)."""
    await campaign.connect()
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        st = campaign.vehicle.status
        if campaign.mocap.latest is not None and st.t_position == st.t_position:
            break
        await asyncio.sleep(0.1)
    await asyncio.sleep(1.0)  # a second of forwarded mocap: EKF2 fuses it, rates settle


async def _run(args: argparse.Namespace) -> int:
    from gcs.px4 import checks, setup
    from gcs.runner import FlyOptions, open_campaign, parse_overrides

    cmd = args.px4_command
    if cmd == "restore":
        setup.read_backup(Path(args.file))  # a bad file is an error before anything connects
    options = FlyOptions(config=args.config, sim=args.sim, trials=1, record=False,
                         overrides=parse_overrides(args.overrides))  # fmt: skip
    async with open_campaign(options) as campaign:
        from gcs.engine.campaign import CampaignError

        try:
            await _connected(campaign)
        except CampaignError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        vehicle, cfg = campaign.vehicle, campaign.cfg
        if cmd == "check":
            rep = await checks.run_check(vehicle, campaign.mocap, cfg)
            print(rep.table())
            print("ready" if rep.ready else f"NOT READY: {rep.summary()}")
            return 0 if rep.ready else NOT_READY
        if cmd == "restore":
            await setup.restore(vehicle, Path(args.file))
            print("restored")
            return 0
        latency = await checks.measure_latency_ms(vehicle, campaign.mocap, cfg.mocap.forward_rate)
        values, changes = await setup.plan_changes(vehicle, latency)
        if not changes:
            print("nothing to change: the parameters are set for mocap flight")
            return 0
        print("changes:")
        for name, new in changes.items():
            print(f"  {name}: {values.get(name)} -> {new}")
        if not args.apply:
            print("(shown only; run with --apply to write them)")
            return 0
        if not args.yes:
            answer = input("write these parameters? [y/N] ").strip().lower()
            if answer not in ("y", "yes"):
                print("nothing written")
                return 1
        backup = Path(args.backup) if args.backup else setup.default_backup_path()
        await setup.apply_changes(vehicle, values, changes, backup)
        print(f"done; undo with: gcs px4 restore {backup}")
        return 0
