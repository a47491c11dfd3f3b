"""Injected faults: the ``--fault`` grammar, the JSON control commands and their schedule.

Grammar of ``--fault SPEC`` (one fault per flag, the flag may repeat)::

    SPEC  := NAME [":" KEY "=" VALUE ("," KEY "=" VALUE)*]
    NAME  := hover_offset | mocap_dropout | mavlink_outage | wind_gust
           | deny_offboard | param_echo_off | battery_low | rc_loss
           | setpoint_loss | deny_reboot | param_save_fail
    VALUE := a decimal number

Common keys: ``at`` (start, seconds of simulated time since the autopilot booted - a reboot
starts it again at 0; default 0 from ``--fault``, "now" from the control channel) and
``duration`` (seconds; default forever).
Fault-specific keys (all SI units):

- ``hover_offset``: ``n``, ``e``, ``d`` [m] added to the position the vehicle holds after a
  takeoff and in Hold, so that it does not hover where it was told to.
- ``mocap_dropout``: no mocap poses are published.
- ``mavlink_outage``: every MAVLink packet is dropped, both ways.
- ``wind_gust``: ``n``, ``e``, ``d`` [m/s] of extra wind.
- ``deny_offboard``: switching to OFFBOARD is DENIED.
- ``param_echo_off``: PARAM_SET is applied but no PARAM_VALUE is sent back.
- ``battery_low``: ``level`` (0..1, default 0.15) reported battery remaining.
- ``rc_loss``: the RC link (``--rc``) is lost.
- ``setpoint_loss``: incoming offboard setpoints are dropped (the GCS's stream stops
  reaching the autopilot while the rest of the link works).
- ``deny_reboot``: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN is DENIED, as PX4 on POSIX (SITL) denies
  it (no board reset); ``restart_after`` [s], when > 0: that long after a denial the vehicle
  is power-cycled (as an operator would do): silent, then back with its saved parameters.
- ``param_save_fail``: parameters written are used and read back but not saved (a failing
  parameter storage): the next reboot brings back the values saved before.

Examples: ``mocap_dropout:at=5,duration=2``, ``wind_gust:at=3,duration=1.5,n=2``,
``hover_offset:n=0.3,e=-0.2``.

The control channel (Zenoh key ``<parent of mocap key>/control``) takes JSON objects with the
same keys, e.g. ``{"fault": "mocap_dropout", "duration": 2.0}``; ``{"fault": "clear"}`` ends
every fault, ``{"fault": "clear", "name": "deny_offboard"}`` the faults of one name.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

#: Allowed keys per fault name (besides ``at`` and ``duration``) with their defaults.
FAULT_KEYS: dict[str, dict[str, float]] = {
    "hover_offset": {"n": 0.0, "e": 0.0, "d": 0.0},
    "mocap_dropout": {},
    "mavlink_outage": {},
    "wind_gust": {"n": 0.0, "e": 0.0, "d": 0.0},
    "deny_offboard": {},
    "param_echo_off": {},
    "battery_low": {"level": 0.15},
    "rc_loss": {},
    "setpoint_loss": {},
    "deny_reboot": {"restart_after": 0.0},
    "param_save_fail": {},
}


class FaultError(ValueError):
    """A fault specification or control command that cannot be understood."""


@dataclass(frozen=True)
class Fault:
    """One injected fault, active on ``[at, at + duration)`` of simulated time [s]."""

    name: str
    at: float = 0.0
    duration: float = math.inf
    values: dict[str, float] = field(default_factory=dict)

    def active(self, t: float) -> bool:
        """True while the fault is in force at simulated time ``t`` [s]."""
        return self.at <= t < self.at + self.duration

    def describe(self) -> str:
        """One-line text for the log."""
        extra = ",".join(f"{k}={v:g}" for k, v in self.values.items())
        end = "forever" if math.isinf(self.duration) else f"for {self.duration:g} s"
        return f"{self.name}({extra}) at t={self.at:.3f} s {end}"


def _build(name: str, raw: dict[str, float], default_at: float, where: str) -> Fault:
    if name not in FAULT_KEYS:
        raise FaultError(f"{where}: unknown fault {name!r} (known: {', '.join(FAULT_KEYS)})")
    allowed = FAULT_KEYS[name]
    values = dict(allowed)
    at, duration = default_at, math.inf
    for key, value in raw.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FaultError(f"{where}: key {key!r} of {name!r} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise FaultError(f"{where}: key {key!r} of {name!r} must be finite")
        if key == "at":
            at = value
        elif key == "duration":
            if value <= 0.0:
                raise FaultError(f"{where}: key 'duration' of {name!r} must be > 0")
            duration = value
        elif key in allowed:
            values[key] = value
        else:
            keys = ", ".join(["at", "duration", *allowed])
            raise FaultError(f"{where}: unknown key {key!r} for {name!r} (allowed: {keys})")
    if name == "battery_low" and not 0.0 <= values["level"] <= 1.0:
        raise FaultError(f"{where}: key 'level' of 'battery_low' must be within [0, 1]")
    if name == "deny_reboot" and values["restart_after"] < 0.0:
        raise FaultError(f"{where}: key 'restart_after' of 'deny_reboot' must be >= 0")
    return Fault(name=name, at=at, duration=duration, values=values)


def parse_fault(spec: str) -> Fault:
    """Parse one ``--fault`` SPEC (see the module docstring); raises FaultError."""
    name, _, rest = spec.strip().partition(":")
    raw: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise FaultError(f"--fault {spec!r}: expected KEY=VALUE, got {item!r}")
        try:
            raw[key.strip()] = float(value)
        except ValueError:
            raise FaultError(
                f"--fault {spec!r}: key {key.strip()!r} needs a number, got {value!r}"
            ) from None
    return _build(name.strip(), raw, 0.0, f"--fault {spec!r}")


@dataclass(frozen=True)
class Clear:
    """Control command ending the active faults named ``name`` (all faults when None)."""

    name: str | None = None


def parse_control(payload: bytes | str, now: float) -> Fault | Clear:
    """Parse one JSON control command (a Fault, or a Clear); raises FaultError."""
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise FaultError(f"control: not JSON: {exc}") from None
    if not isinstance(obj, dict) or not isinstance(obj.get("fault"), str):
        raise FaultError('control: expected an object like {"fault": "mocap_dropout", ...}')
    name = obj.pop("fault")
    if name == "clear":
        target = obj.pop("name", None)
        if obj or (target is not None and target not in FAULT_KEYS):
            raise FaultError(f'control: "clear" takes only "name" (one of {", ".join(FAULT_KEYS)})')
        return Clear(target)
    return _build(name, obj, now, "control")


class FaultSet:
    """The faults of a run; query by name at a simulated time."""

    def __init__(self, faults: list[Fault] | None = None) -> None:
        self._faults: list[Fault] = list(faults or [])

    def add(self, fault: Fault) -> None:
        """Schedule one more fault."""
        self._faults.append(fault)

    def clear(self, t: float, name: str | None = None) -> None:
        """End the faults ``name`` (all when None) active at ``t``; drop those not started."""
        kept = []
        for f in self._faults:
            if name is not None and f.name != name:
                kept.append(f)
            elif f.at <= t:
                kept.append(Fault(f.name, f.at, min(f.duration, max(t - f.at, 1e-9)), f.values))
        self._faults = kept

    def active(self, name: str, t: float) -> Fault | None:
        """The most recently scheduled fault ``name`` active at ``t``, or None."""
        for f in reversed(self._faults):
            if f.name == name and f.active(t):
                return f
        return None

    def __iter__(self):
        return iter(list(self._faults))
