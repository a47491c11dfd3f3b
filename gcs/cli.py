"""Command line entry point: ``gcs`` (and ``python -m gcs``)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    fly = sub.add_parser("fly", help="fly a learning campaign")
    fly.add_argument("--sim", action="store_true", help="fly the embedded simulated vehicle")
    fly.add_argument("--trials", type=int, default=3)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    print(f"gcs {args.command}: the campaign engine is not built yet", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
