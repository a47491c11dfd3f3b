"""The command-line options every `gcs` command shares (light: imported by `gcs --help`)."""

from __future__ import annotations

import sys
import tomllib
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = ["add_set_argument", "parse_overrides", "print_warnings"]


def add_set_argument(parser, example: str = "learner.sigma=0.2") -> None:
    """The `--set KEY=VALUE` option (repeatable, into `overrides`) every command shares."""
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help=f"override one configuration key, e.g. {example}",
    )  # fmt: skip


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`["learner.sigma=0.2", "trajectory.axes=\\"ned\\""]` -> {"learner.sigma": 0.2, ...}.

    Values are TOML values; a bare word that is not valid TOML is taken as a string. A value
    TOML cannot convert (an integer of more than 4300 digits) is a ValueError naming `--set`
    and the key, the value cut short."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set: expected KEY=VALUE, got {_cut(item)}")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        except ValueError:  # int() beyond Python's digit limit, the message naming no key
            raise ValueError(f"--set {_cut(key)}: a number too long to read: {_cut(raw)}") from None
        out[key] = value
    return out


def _cut(text: str, limit: int = 40) -> str:
    """`text` for a message: cut to `limit` characters, with its length, when longer."""
    text = text.strip()
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


_PRINTED: set[str] = set()


def print_warnings(lines: Iterable[str]) -> None:
    """Each warning once per process on standard error, as one line ``warning: ...``."""
    for line in lines:
        if line not in _PRINTED:
            _PRINTED.add(line)
            print(f"warning: {line}", file=sys.stderr, flush=True)
