"""`gcs tui`: the operator console, a Textual view and command set on the campaign engine.

The console flies nothing itself: every key calls a `gcs.engine.campaign.Campaign` command and every
panel renders the engine's `CampaignState` snapshot, so the gate, the checks, the failsafes and
the session on disk are exactly those of `gcs fly`. `gcs tui` takes the same options as
`gcs fly` (`--sim`, `--trials`, `--config`, `--out`, `--resume`, ...).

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
    return p


def run_tui(args: argparse.Namespace) -> int:
    """Run the console for parsed `gcs tui` arguments; returns the exit code (0 on a normal
    quit, 3 when some trial aborted, 1 after an engine error)."""
    from gcs.cli import fly_options

    options = fly_options(args)  # validated like `gcs fly`
    from gcs.tui.app import run_console

    return run_console(options)
