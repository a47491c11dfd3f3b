"""`gcs px4 check | setup | restore | logs`: is the vehicle ready for mocap flight, make it so,
undo; download its flight logs.

  gcs px4 check   [--sim | --sitl] [--config FILE] [--set K=V ...]
  gcs px4 setup   [--sim | --sitl] [--config FILE] [--set K=V ...] [--apply] [--yes]
                  [--backup FILE] [--wait S]
  gcs px4 restore FILE [--sim | --sitl] [--config FILE] [--set K=V ...] [--wait S]
  gcs px4 logs    SESSION [--url URL] [--last N]   (gcs.px4.logs)

`check` connects (vehicle and mocap, forwarding mocap as a flight does), sets the EKF origin
when there is none, reads the parameters and prints the table (item, value, required, status,
why); exit 0 only when the vehicle is ready. `setup` shows the changes; `--apply` writes them
(after a confirmation unless `--yes`), saving the previous values to `--backup FILE` (default
`px4-params-<date-time>.json` here) first, reads every value back, and restarts the autopilot
when a parameter needs it (`gcs.px4.setup`: a refused reboot asks for a power cycle and waits
up to `--wait S`). `restore FILE` writes a backup back the same way. Exit codes
(`gcs.exits`): 0 ready / done (also when a power cycle is still to be done: the message says
so), 1 the autopilot refused or lost, a value not written or not kept, the backup not
written for a full disk, 2 bad input, 4 not ready (`check`), 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
import time
from pathlib import Path

from gcs.exits import Exit
from gcs.options import add_set_argument
from gcs.px4.logs import add_logs_parser, run_logs

__all__ = ["add_px4_parser", "run_px4"]


def _wait_s(text: str) -> float:
    """`--wait S`: seconds, > 0 and finite."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not 0.0 < value < 1e6:
        raise argparse.ArgumentTypeError(f"expected 0 < S < 1e6 seconds, got {text!r}")
    return value


def add_px4_parser(sub) -> None:
    p = sub.add_parser("px4", help="check, set up and restore the autopilot's parameters")
    s = p.add_subparsers(dest="px4_command", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--config", metavar="FILE", help="TOML configuration file")
        vehicle = q.add_mutually_exclusive_group()
        vehicle.add_argument("--sim", action="store_true", help="the embedded simulated vehicle")
        vehicle.add_argument("--sitl", action="store_true", help="PX4 SITL ([sitl], gcs.sitl)")
        add_set_argument(q)

    def wait(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--wait", metavar="S", type=_wait_s, default=120.0,
            help="when the autopilot refuses to reboot: wait this long for a power cycle "
            "(default %(default)g s)",
        )  # fmt: skip

    common(s.add_parser("check", help="is the vehicle ready for mocap flight (exit 0: ready)"))
    setup = s.add_parser("setup", help="show (and with --apply write) the parameter changes")
    common(setup)
    wait(setup)
    setup.add_argument("--apply", action="store_true", help="write the changes")
    setup.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    setup.add_argument(
        "--backup", metavar="FILE", help="previous values go here (default px4-params-<date>.json)"
    )
    restore = s.add_parser("restore", help="write the values of a backup back")
    restore.add_argument("file", metavar="FILE", help="a backup written by `gcs px4 setup`")
    common(restore)
    wait(restore)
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
    from gcs.engine.campaign import CampaignError
    from gcs.link.status import VehicleError
    from gcs.px4 import setup
    from gcs.runner import FlyOptions, open_campaign, parse_overrides

    if args.px4_command == "restore":
        setup.read_backup(Path(args.file))  # a bad file is an error before anything connects
    options = FlyOptions(config=args.config, sim=args.sim, sitl=args.sitl, trials=1, record=False,
                         overrides=parse_overrides(args.overrides))  # fmt: skip
    async with open_campaign(options) as campaign:
        try:
            await _connected(campaign)
            return await _command(args, campaign)
        except (CampaignError, VehicleError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return Exit.FAILED
        except setup.BackupError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return Exit.FAILED if exc.storage else Exit.BAD_INPUT


async def _command(args: argparse.Namespace, campaign) -> int:
    from gcs.px4 import checks, setup

    cmd = args.px4_command
    vehicle, cfg = campaign.vehicle, campaign.cfg
    if cmd == "check":
        rep = await checks.run_check(vehicle, campaign.mocap, cfg)
        print(rep.table())
        print("ready" if rep.ready else f"NOT READY: {rep.summary()}")
        return Exit.OK if rep.ready else Exit.NOT_READY
    if cmd == "restore":
        with _stop_on_signals() as stop:
            report = await setup.restore(vehicle, Path(args.file), wait_s=args.wait, stop=stop)
        return _outcome(report, "restored", f"restoring {args.file}")
    latency = await checks.measure_latency_ms(vehicle, campaign.mocap, cfg.mocap.forward_rate)
    values, changes = await setup.plan_changes(vehicle, latency, cfg.mocap.timestamp)
    if not changes:
        print("nothing to change: the parameters are set for mocap flight")
        return Exit.OK
    print("changes:")
    for name, new in changes.items():
        print(f"  {name}: {values.get(name)} -> {new}")
    if not args.apply:
        print("(shown only; run with --apply to write them)")
        return Exit.OK
    if not args.yes:
        try:
            answer = input("write these parameters? [y/N] ").strip().lower()
        except EOFError:
            answer = ""
        if answer not in ("y", "yes"):
            print("nothing written")
            return Exit.FAILED
    backup = Path(args.backup) if args.backup else setup.default_backup_path()
    if getattr(args, "sitl", False):  # PX4 on POSIX denies MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
        print("PX4 SITL cannot reboot itself: when asked to power-cycle, restart PX4 SITL (with "
              "sitl.work_dir set, the next `--sitl` command starts PX4 from its saved "
              "parameters; without it each start has PX4's defaults)")  # fmt: skip
    with _stop_on_signals() as stop:
        report = await setup.apply_changes(
            vehicle, values, changes, backup, wait_s=args.wait, stop=stop
        )
    done = f"done; undo with: gcs px4 restore {backup}"
    return _outcome(report, done, f"the previous values are in {backup}")


def _outcome(report, done: str, undo: str) -> int:
    """The last line and exit code of a `setup --apply` or `restore` (`setup.WriteReport`)."""
    if report.failed:
        names = "; ".join(f"{name} {why}" for name, why in report.failed.items())
        print(f"error: {names} ({undo})", file=sys.stderr)
        return Exit.FAILED
    if report.restart == "failed":
        print(f"error: {report.restart_error}; the values are written: power-cycle the "
              f"vehicle, then run `gcs px4 check` ({undo})", file=sys.stderr)  # fmt: skip
        return Exit.FAILED
    if report.restart == "interrupted":
        return Exit.INTERRUPTED
    print(done)
    return Exit.OK


@contextlib.contextmanager
def _stop_on_signals():
    """An asyncio.Event set by Ctrl-C or SIGTERM while inside (the writes and the wait for a
    power cycle end early; `gcs.px4.setup`)."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    try:
        yield stop
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
