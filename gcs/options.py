"""The command-line options every `gcs` command shares (light: imported by `gcs --help`)."""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from typing import Any

__all__ = ["add_set_argument", "parse_overrides"]


def add_set_argument(parser, example: str = "learner.sigma=0.2") -> None:
    """The `--set KEY=VALUE` option (repeatable, into `overrides`) every command shares."""
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help=f"override one configuration key, e.g. {example}",
    )  # fmt: skip


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`["learner.sigma=0.2", "trajectory.axes=\\"ned\\""]` -> {"learner.sigma": 0.2, ...}.

    Values are TOML values; a bare word that is not valid TOML is taken as a string."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key] = value
    return out
