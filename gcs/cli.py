"""Command line entry point: ``gcs`` (and ``python -m gcs``).

  gcs fly [--config FILE] [--out DIR] [--sim | --sitl] [--trials N] [--resume DIR]
          [--land-between-trials] [--set KEY=VALUE ...]
  gcs config show [--config FILE] [--set KEY=VALUE ...]

`gcs fly` flies a learning campaign headless and prints one line per trial (j, e_pos,
e_pos_j/e_pos_0, change, update time, status) and the final table. `--trials N` is the total
number of trials of the campaign: with `--resume DIR` the remaining ones are flown. Ctrl-C (or
SIGTERM) ends the running trial, lands, disarms and keeps every completed trial.
A trial aborted by a transient cause (link outage, gust, mocap glitch) is flown again up to
`safety.max_retries` times. Exit codes: 0 every trial learned, 1 error (a refused preflight
prints PX4's readiness table), 2 bad configuration, 3 some trial aborted for good,
130 interrupted.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys

from gcs.exits import Exit
from gcs.options import add_set_argument

log = logging.getLogger(__name__)

__all__ = ["build_parser", "main"]


def build_parser(extras: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The `gcs` parser with fly, config and the further commands `extras` (None: all of them;
    each one imported to add its parser)."""
    parser = argparse.ArgumentParser(
        prog="gcs", description="Ground control station for K-ILC learning campaigns on PX4."
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True)

    fly = sub.add_parser("fly", help="fly a learning campaign (headless)")
    add_fly_arguments(fly)

    config = sub.add_parser("config", help="configuration")
    config_sub = config.add_subparsers(dest="config_command", required=True)
    show = config_sub.add_parser("show", help="print the effective configuration (TOML)")
    show.add_argument("--config", metavar="FILE", help="TOML configuration file")
    add_set_argument(show, "learner.sigma=0.2")
    for name in EXTRA_COMMANDS if extras is None else extras:
        _extra(name, "add_{}_parser")(sub)
    return parser


COMMAND_MODULES = {
    "tui": "gcs.tui",
    "identify": "gcs.identify",
    "report": "gcs.report.report",
    "study": "gcs.study.command",
    "mocap": "gcs.commands.mocap_echo",
    "export": "gcs.report.export_mcap",
    "px4": "gcs.commands.px4",
}
"""Further subcommands: the module of each, with `add_<name>_parser(subparsers)` and
`run_<name>(args) -> int` (imported only when the command runs, so `gcs fly` starts fast)."""
EXTRA_COMMANDS = tuple(COMMAND_MODULES)


def _extra(name: str, pattern: str):
    import importlib

    return getattr(importlib.import_module(COMMAND_MODULES[name]), pattern.format(name))


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    """The options `gcs fly` and `gcs tui` share."""
    p.add_argument("--config", metavar="FILE", help="TOML configuration file")
    p.add_argument("--out", metavar="DIR", help="session root folder (default: session.root)")
    vehicle = p.add_mutually_exclusive_group()
    vehicle.add_argument(
        "--sim",
        action="store_true",
        help="fly the embedded simulated vehicle (mockpx4 on free loopback ports)",
    )
    vehicle.add_argument(
        "--sitl",
        action="store_true",
        help="fly PX4 SITL with mocap from its ground truth ([sitl] table, gcs.sitl)",
    )
    p.add_argument(
        "--trials", type=int, default=3, metavar="N", help="trials of the campaign (default 3)"
    )
    p.add_argument("--resume", metavar="DIR", help="continue the campaign recorded in DIR")
    p.add_argument(
        "--land-between-trials",
        action="store_true",
        help="fly each trial as a full take-off-to-landing mission",
    )
    add_set_argument(p, "trajectory.omega=0.8")
    p.add_argument(
        "--sim-fault",
        dest="sim_faults",
        action="append",
        default=[],
        metavar="SPEC",
        help=argparse.SUPPRESS,
    )
    p.add_argument("--sim-log", metavar="FILE", help=argparse.SUPPRESS)
    p.add_argument(
        "--foxglove",
        metavar="[HOST:]PORT",
        help="stream the flight to Foxglove on this WebSocket address (live.foxglove; HOST "
        "defaults to 127.0.0.1)",
    )


def fly_options(args: argparse.Namespace):
    from gcs.runner import FlyOptions, parse_overrides
    from mission.config import check_trials

    check_trials(args.trials)  # [1, MAX_TRIALS]: ConfigError naming --trials
    return FlyOptions(
        config=args.config,
        out=args.out,
        sim=args.sim,
        sitl=args.sitl,
        trials=args.trials,
        resume=args.resume,
        land_between_trials=args.land_between_trials,
        overrides=_with_foxglove(parse_overrides(args.overrides), args),
        sim_faults=tuple(args.sim_faults),
        sim_log=args.sim_log,
    )


def _with_foxglove(overrides: dict, args: argparse.Namespace) -> dict:
    """`--foxglove` as the override of `live.foxglove` it is (checked with the config)."""
    if getattr(args, "foxglove", None) is not None:
        overrides = {**overrides, "live.foxglove": args.foxglove}
    return overrides


async def fly(args: argparse.Namespace) -> int:
    """`gcs fly` under `gcs.engine.runtime.flight_runtime` (frozen heap, young-generation garbage
    collection only, short GIL switch interval): no full collection stalls the setpoint stream
    or the mocap forwarding while the vehicle flies."""
    from gcs.engine.runtime import flight_runtime

    with flight_runtime():
        return await _fly(args)


async def _fly(args: argparse.Namespace) -> int:
    from gcs.engine.campaign import CampaignError, final_table
    from gcs.runner import open_campaign

    options = fly_options(args)
    interrupted = False
    async with open_campaign(options) as campaign:
        loop = asyncio.get_running_loop()

        def stop() -> None:
            nonlocal interrupted
            interrupted = True
            campaign.request_stop()

        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop)

        def show(event) -> None:
            if event.kind == "trial_result":
                print(event.message, flush=True)
            elif (
                event.level != "info"
                or event.kind in ("campaign", "preflight")
                or (
                    "version" in event.data  # the autopilot connected: PX4's version
                )
            ):
                print(f"[{event.level}] {event.message}", file=sys.stderr, flush=True)
            elif args.verbose and event.kind in ("phase", "gate", "link", "vehicle"):
                print(f"[{event.kind}] {event.message}", file=sys.stderr, flush=True)

        campaign.events.add_listener(show)
        if campaign.session is not None:
            print(f"session: {campaign.session.path}", flush=True)
        for event in campaign.events.history:  # said before this listener: the live view
            if "foxglove" in event.data:
                print(f"foxglove: {event.data['foxglove']}", flush=True)
        if campaign.next_j >= campaign.n_trials:
            print(f"all {campaign.n_trials} trials already flown", flush=True)
            return 0
        lost = False
        try:
            if not interrupted:
                await campaign.connect()
            if not interrupted:
                before = await _px4_logs_now(campaign)  # the campaign's log: what appears
                campaign.on_landed.append(lambda c: _fetch_px4_logs(c, before))
                await campaign.run()
        except CampaignError as exc:
            if not interrupted:
                print(f"error: {exc}", file=sys.stderr, flush=True)
                return Exit.FAILED
        finally:
            lost = campaign.flight.lost
            if campaign.results:
                print("", flush=True)
                print(final_table(campaign.results), flush=True)
    if interrupted:
        return Exit.INTERRUPTED
    if lost:  # the link never came back: PX4's own failsafe has the vehicle
        print("error: vehicle lost: no telemetry since the link was lost; PX4's own failsafe "
              "flies it (see the Safety section)", file=sys.stderr, flush=True)  # fmt: skip
        return Exit.FAILED
    if not campaign.all_learned:
        return Exit.NOT_LEARNED
    return Exit.OK


async def _px4_logs_now(campaign):
    """PX4's log list before the campaign flies (None when it cannot be read): the campaign's
    logs are those that appear or grow (`gcs.px4.logs.pick_flight_logs`)."""
    from gcs.px4.logs import LogDownloadError, list_logs

    system = getattr(campaign.vehicle, "_system", None)
    if system is None or campaign.session is None:
        return None
    try:
        return await list_logs(system, timeout_s=10.0)
    except LogDownloadError:
        return None


async def _fetch_px4_logs(campaign, before=None) -> None:
    """PX4's logs of the campaign's flights into SESSION/px4/ (gcs.px4.logs), once landed and
    disarmed at the campaign's end; never fatal. `before`: `_px4_logs_now` at connect."""
    from gcs.px4.logs import LogDownloadError, fetch_campaign_logs

    try:
        files = await fetch_campaign_logs(campaign, before)
    except LogDownloadError as exc:
        print(f"[warning] PX4 logs not downloaded: {exc}", file=sys.stderr, flush=True)
        return
    if files:
        print(f"PX4 logs: {', '.join(str(f) for f in files)}", flush=True)


def config_show(args: argparse.Namespace) -> int:
    from gcs.runner import FlyOptions, load_effective_config, parse_overrides
    from mission.config import config_to_toml

    cfg = load_effective_config(
        FlyOptions(config=args.config, overrides=parse_overrides(args.overrides))
    )
    print(config_to_toml(cfg), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # import only the command that runs (each further command pulls in its own libraries)
    first = argv[0] if argv else ""
    extras = () if first in ("fly", "config") else (first,) if first in COMMAND_MODULES else None
    args = build_parser(extras).parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.verbose < 2:
        logging.getLogger("gcs.engine.events").setLevel(logging.WARNING + 10)
    from mission.config import ConfigError

    try:
        if args.command == "fly":
            return asyncio.run(fly(args))
        if args.command == "config":
            return config_show(args)
        if args.command in EXTRA_COMMANDS:
            return int(_extra(args.command, "run_{}")(args) or 0)
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        return Exit.BAD_INPUT
    except ValueError as exc:  # SessionError, a bad file or flag: named in the message
        print(f"error: {exc}", file=sys.stderr)
        return Exit.BAD_INPUT
    except KeyboardInterrupt:
        return Exit.INTERRUPTED
    except Exception as exc:  # never a traceback: one line (the traceback with -vv)
        from gcs.simproc import SimError

        log.debug("%s failed", args.command, exc_info=True)
        what = "simulator error" if isinstance(exc, SimError) else "error"
        print(f"{what}: {_one_line(exc)}", file=sys.stderr)
        return Exit.FAILED
    return Exit.FAILED


def _one_line(exc: BaseException) -> str:
    """`exc` as one line for the operator: its message (its type when it has none)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 500 else text[:500] + " ..."


if __name__ == "__main__":
    raise SystemExit(main())
