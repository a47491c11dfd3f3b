"""`gcs tui`: the operator console, a Textual view and command set on the campaign engine.

The console flies nothing itself: every key calls a `gcs.engine.campaign.Campaign` command and every
panel renders the engine's `CampaignState` snapshot, so the gate, the checks, the failsafes and
the session on disk are exactly those of `gcs fly`. `gcs tui` takes the same options as
`gcs fly` (`--sim`, `--trials`, `--config`, `--out`, `--resume`, ...), and `--serve
[HOST:]PORT` / `--token TOKEN` (overriding `live.serve` / `live.serve_token`) show it in web
browsers instead of this terminal (`gcs.tui.serve`: one operator, the others watch).

Only argparse plumbing lives here (cheap to import for `gcs --help`); the app is in
`gcs.tui.app`.
"""

from __future__ import annotations

import argparse

__all__ = ["add_tui_parser", "run_tui"]


def add_tui_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `tui` subcommand (the options of `gcs fly`) to `subparsers`."""
    from gcs.cli import add_fly_arguments

    p = subparsers.add_parser(
        "tui",
        help="operator console: fly a learning campaign from a terminal screen",
        description="Fly a learning campaign from an interactive terminal screen. Keys: t take "
        "off, n next trial, a auto-run, p pause, h hold, l land, k kill, e edit learner, q quit.",
    )
    add_fly_arguments(p)
    p.add_argument(
        "--serve",
        metavar="[HOST:]PORT",
        help="show the console in web browsers on http://HOST:PORT/ instead of this terminal "
        "(HOST defaults to 127.0.0.1; default: live.serve); the first browser is the "
        "operator, the others watch",
    )
    p.add_argument(
        "--token",
        metavar="TOKEN",
        help="the token a browser must give (http://HOST:PORT/?token=TOKEN; default: "
        "live.serve_token); needed for any HOST but this computer. It is sent in the clear",
    )
    return p


def run_tui(args: argparse.Namespace) -> int:
    """Run the console for parsed `gcs tui` arguments; returns the exit code (0 on a normal
    quit, 3 when some trial aborted, 1 after an engine error)."""
    from gcs.cli import fly_options

    options = fly_options(args)  # validated like `gcs fly`
    served = _served(args, options)
    if served is not None:
        from gcs.tui.serve import serve_console

        host, port, token = served
        return serve_console(options, host, port, token, _log_levels())
    from gcs.tui.app import run_console

    return run_console(options)


def _served(args: argparse.Namespace, options) -> tuple[str, int, str] | None:
    """(host, port, token) the console is to be served on (`--serve` / `--token` over
    `live.serve` / `live.serve_token`), None for this terminal. The configuration check
    refuses a HOST beyond loopback without a token (ConfigError naming live.serve)."""
    from gcs.runner import load_effective_config
    from mission.config import ConfigError, parse_bind

    live = {}
    if getattr(args, "serve", None) is not None:
        live["serve"] = args.serve
    if getattr(args, "token", None) is not None:
        live["serve_token"] = args.token
    cfg = load_effective_config(options, {"live": live} if live else None)
    if not cfg.live.serve:
        if getattr(args, "token", None):
            raise ConfigError("--token", "only with --serve (or live.serve): nothing is served")
        return None
    host, port = parse_bind(cfg.live.serve, "live.serve")
    return host, port, cfg.live.serve_token


def _log_levels() -> dict[str, int]:
    """Logger name -> level of this process, for the served console's process."""
    import logging

    names = ("", "gcs", "gcs.engine.events", "mission", "learner")
    return {name: logging.getLogger(name or None).level for name in names}
