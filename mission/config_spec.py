"""What one configuration key accepts: `Spec` (type, range or choices, bounded sizes), the
dataclass field helpers the tables are declared with, and `ConfigError`.

Every message names the key and what is allowed, and shows a wrong value cut short (`shown`):
a 100 kB string or a 5000-digit number is never echoed in full.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "CUT_CHARS",
    "MAX_INT",
    "MAX_STR_CHARS",
    "ConfigError",
    "Spec",
    "shown",
]

CUT_CHARS = 40
"""A wrong value longer than this is shown cut to it in messages, with its length [characters]."""
MAX_STR_CHARS = 4096
"""Longest string any key accepts [characters]: a path (PATH_MAX), a URL, a key expression."""
MAX_INT = 2**63
"""Largest magnitude of any number a key accepts (a bound before any conversion)."""


KEY_CHARS = 400
"""Longest key (or "--config PATH") a message shows in full [characters]."""


def shown(value: Any) -> str:
    """`value` as a message shows it: its repr, cut to CUT_CHARS characters with its length when
    longer; an integer of more than CUT_CHARS digits by its number of digits only."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**CUT_CHARS:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"
    try:
        text = repr(value)
    except ValueError:  # a list holding an integer beyond Python's conversion limit
        return f"a {type(value).__name__} holding an integer too long to show"
    if len(text) <= CUT_CHARS:
        return text
    if isinstance(value, str):
        return f"{text[:CUT_CHARS]}... ({len(value)} characters)"
    if isinstance(value, list | tuple | dict):
        return f"{text[:CUT_CHARS]}... ({len(value)} items)"
    return f"{text[:CUT_CHARS]}... ({len(text)} characters)"


def _shown_key(key: str) -> str:
    """A key as messages name it: a dotted key, or a file's path ("--config PATH"), in full up
    to KEY_CHARS characters; a hostile one longer than that is cut like a value."""
    limit = KEY_CHARS
    return key if len(key) <= limit else f"{key[:limit]}... ({len(key)} characters)"


class ConfigError(ValueError):
    """A configuration value is wrong: `key` is the dotted key, `message` says what is allowed."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{_shown_key(str(key))}: {message}")
        self.key = key
        self.message = message


# --------------------------------------------------------------------------------------------
# field specifications


@dataclass(frozen=True)
class Spec:
    """What a key accepts. kind: float | int | bool | str | choice | floats | ints | strs |
    numtable (NAME = number) | heading ("entry", "follow" or degrees); lo, hi bound numbers (and
    each item of a list of `length` items), open ends with lo_open / hi_open. Strings hold at
    most MAX_STR_CHARS characters, numbers at most MAX_INT in magnitude."""

    kind: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    length: int | None = None
    nonempty: bool = False
    allow_inf: bool = False

    def describe(self) -> str:
        """What the key accepts, in words, for messages ("a number in (0, 10]")."""
        if self.kind == "choice":
            return "one of " + ", ".join(f'"{c}"' for c in self.choices)
        if self.kind in ("float", "int", "floats", "ints"):
            left = "(" if self.lo_open else "["
            right = ")" if self.hi_open else "]"
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            what = "a number" if self.kind == "float" else "an integer"
            if self.kind in ("floats", "ints"):
                what = f"a list of {self.length} {'numbers' if self.kind == 'floats' else 'ints'}"
                return f"{what}, each in {left}{lo}, {hi}{right}"
            extra = " (inf disables it)" if self.allow_inf else ""
            return f"{what} in {left}{lo}, {hi}{right}{extra}"
        if self.kind == "bool":
            return "true or false"
        if self.kind == "numtable":
            return "a table of numbers (NAME = value)"
        if self.kind == "heading":
            return '"entry", "follow" or a heading in degrees in [-360, 360]'
        if self.kind == "strs":
            return "a list of strings" + (" (at least one)" if self.nonempty else "")
        return "a string" + (" (not empty)" if self.nonempty else "")

    def check(self, key: str, value: Any) -> Any:
        """The validated value (floats as float, lists as tuples) or ConfigError."""
        k = self.kind
        if k == "heading":
            if value in ("entry", "follow"):
                return value
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(key, f"expected {self.describe()}, got {shown(value)}")
            return Spec("float", -360.0, 360.0)._scalar(key, value, self)
        if k == "numtable":
            if not isinstance(value, dict):
                raise ConfigError(key, f"expected {self.describe()}, got {shown(value)}")
            out = {}
            for name, v in value.items():
                if not (
                    isinstance(name, str)
                    and 0 < len(name) <= 16
                    and name.isascii()
                    and name.replace("_", "").isalnum()
                ):
                    raise ConfigError(
                        f"{key}.{name}", "expected a parameter name like MPC_XY_P (16 at most)"
                    )
                out[name] = Spec("float", allow_inf=False)._scalar(f"{key}.{name}", v, self)
            return out
        if k in ("floats", "ints", "strs"):
            if not isinstance(value, list | tuple):
                raise ConfigError(key, f"expected {self.describe()}, got {shown(value)}")
            if self.length is not None and len(value) != self.length:
                raise ConfigError(key, f"expected {self.describe()}, got {len(value)} items")
            if self.nonempty and len(value) == 0:
                raise ConfigError(key, f"expected {self.describe()}, got an empty list")
            item = Spec(
                {"floats": "float", "ints": "int", "strs": "str"}[k],
                self.lo,
                self.hi,
                self.lo_open,
                self.hi_open,
                nonempty=k == "strs",
            )
            return tuple(item._scalar(f"{key}[{i}]", v, self) for i, v in enumerate(value))
        return self._scalar(key, value, self)

    def _scalar(self, key: str, value: Any, outer: Spec) -> Any:
        """One validated scalar; messages describe `outer` (the list or table it belongs to)."""
        k = self.kind
        if k == "bool":
            if not isinstance(value, bool):
                raise ConfigError(key, f"expected true or false, got {shown(value)}")
            return value
        if k in ("str", "choice"):
            if not isinstance(value, str):
                raise ConfigError(key, f"expected {outer.describe()}, got {shown(value)}")
            if k == "choice" and value not in self.choices:
                raise ConfigError(key, f"expected {self.describe()}, got {shown(value)}")
            if len(value) > MAX_STR_CHARS:
                raise ConfigError(
                    key, f"expected at most {MAX_STR_CHARS} characters, got {shown(value)}"
                )
            if self.nonempty and not value.strip():
                raise ConfigError(key, f"expected {outer.describe()}, got an empty string")
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"expected {outer.describe()}, got {shown(value)}")
        if isinstance(value, int) and abs(value) > MAX_INT:  # before float(): no OverflowError
            raise ConfigError(key, f"expected {outer.describe()}, got {shown(value)}")
        if k == "int":
            if not isinstance(value, int):
                raise ConfigError(key, f"expected {outer.describe()}, got {shown(value)}")
        else:
            value = float(value)
            if math.isnan(value):
                raise ConfigError(key, f"expected {outer.describe()}, got nan")
            if math.isinf(value) and not (self.allow_inf and value > 0):
                raise ConfigError(key, f"expected {outer.describe()}, got {value!r}")
        if math.isinf(value):
            return value
        lo_bad = self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo)
        hi_bad = self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi)
        if lo_bad or hi_bad:
            raise ConfigError(key, f"expected {outer.describe()}, got {shown(value)}")
        return value


def _f(
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_inf: bool = False,
) -> Any:
    """A float field in [lo, hi] (open ends with lo_open / hi_open; allow_inf: +inf too)."""
    return field(metadata={"spec": Spec("float", lo, hi, lo_open, hi_open, allow_inf=allow_inf)})


def _i(lo: int | None = None, hi: int | None = None) -> Any:
    """An int field in [lo, hi]."""
    return field(metadata={"spec": Spec("int", lo, hi)})


def _b() -> Any:
    """A bool field."""
    return field(metadata={"spec": Spec("bool")})


def _s(nonempty: bool = False) -> Any:
    """A str field (not blank if `nonempty`)."""
    return field(metadata={"spec": Spec("str", nonempty=nonempty)})


def _c(*choices: str) -> Any:
    """A str field, one of `choices`."""
    return field(metadata={"spec": Spec("choice", choices=choices)})


def _fl(
    length: int, lo: float | None = None, hi: float | None = None, lo_open: bool = False
) -> Any:
    """A list of `length` floats, each in [lo, hi]."""
    return field(metadata={"spec": Spec("floats", lo, hi, lo_open=lo_open, length=length)})


def _il(length: int, lo: int | None = None, hi: int | None = None) -> Any:
    """A list of `length` ints, each in [lo, hi]."""
    return field(metadata={"spec": Spec("ints", lo, hi, length=length)})


def _sl(nonempty: bool = False) -> Any:
    """A list of strings (at least one if `nonempty`)."""
    return field(metadata={"spec": Spec("strs", nonempty=nonempty)})
