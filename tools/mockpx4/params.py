"""The parameter protocol (PARAM_SET / PARAM_REQUEST_READ / PARAM_REQUEST_LIST / PARAM_VALUE).

Values live in the simulator (``sim.params``, validated by ``sim.set_param``); this module names,
indexes and encodes them the way PX4 does: REAL32 as floats, INT32 bytewise (the int32's bytes
carried in the float field, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


def param_type_of(spec) -> int:
    """MAV_PARAM_TYPE of a ParamSpec-like object (``.type`` "int"/"float", a type, or a code)."""
    kind = getattr(spec, "type", float)
    if kind in (int, "int", "int32", "INT32", MAV_PARAM_TYPE_INT32):
        return MAV_PARAM_TYPE_INT32
    return MAV_PARAM_TYPE_REAL32


def encode_value(value: float, ptype: int) -> float:
    """The float carried in PARAM_VALUE.param_value."""
    if ptype == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", round(value)))[0]
    return float(value)


def decode_value(raw: float, ptype: int) -> float:
    """Inverse of encode_value for a PARAM_SET."""
    if ptype == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def param_name(raw: bytes | str) -> str:
    """PARAM_*.param_id as text (16 chars, NUL padded on the wire)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


@dataclass(frozen=True)
class ParamValue:
    """One PARAM_VALUE to send."""

    name: str
    value: float
    ptype: int
    count: int
    index: int

    def wire_value(self) -> float:
        """param_value field (bytewise for INT32)."""
        return encode_value(self.value, self.ptype)


class ParamStore:
    """Named, indexed view of the vehicle's parameters.

    ``specs`` maps name -> ParamSpec (``default``, ``min``, ``max``, ``type``); ``get(name)``
    reads a value and ``set(name, value)`` writes one, raising ValueError when out of range.
    """

    def __init__(
        self,
        specs: Mapping[str, object],
        get: Callable[[str], float],
        set: Callable[[str, float], None],
    ) -> None:
        self._specs = dict(specs)
        self.names = sorted(self._specs)
        self._index = {n: i for i, n in enumerate(self.names)}
        self._get = get
        self._set = set

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def value(self, name: str) -> ParamValue:
        """The PARAM_VALUE of ``name`` (KeyError if unknown)."""
        return ParamValue(
            name,
            float(self._get(name)),
            param_type_of(self._specs[name]),
            len(self.names),
            self._index[name],
        )

    def by_index(self, index: int) -> ParamValue | None:
        """The PARAM_VALUE at ``index``, or None when out of range."""
        if 0 <= index < len(self.names):
            return self.value(self.names[index])
        return None

    def all(self) -> list[ParamValue]:
        """Every parameter, in index order (PARAM_REQUEST_LIST)."""
        return [self.value(n) for n in self.names]

    def handle_set(self, name: str, raw: float, ptype: int) -> tuple[ParamValue | None, str]:
        """Apply a PARAM_SET; returns (the PARAM_VALUE to echo, log text).

        As ``src/modules/mavlink/mavlink_parameters.cpp``: unknown names and a ``param_type``
        other than the parameter's ("param types mismatch") give (None, reason): ignored, no
        echo. PX4 checks no range there: the store decides (the autopilot's table takes any
        finite value, ``ParamTable.set(check_range=False)``); a value the store refuses, or a
        non-finite one, echoes the old value.
        """
        if name not in self._index:
            return None, f"PARAM_SET of unknown parameter {name!r} ignored"
        ptype_own = param_type_of(self._specs[name])
        if ptype != ptype_own:
            return None, f"PARAM_SET {name} ignored: param types mismatch ({ptype} != {ptype_own})"
        value = decode_value(raw, ptype_own)
        if not math.isfinite(value):
            return self.value(name), f"PARAM_SET {name}={value} rejected: not finite"
        if ptype_own == MAV_PARAM_TYPE_INT32 and value != round(value):
            return self.value(name), f"PARAM_SET {name}={value:g} rejected: not an integer"
        try:
            self._set(name, value)
        except ValueError as exc:
            return self.value(name), f"PARAM_SET {name}={value:g} rejected: {exc}"
        return self.value(name), f"PARAM_SET {name}={value:g}"
