"""The ``--config`` TOML file of mockpx4.

Tables ``[vehicle]``, ``[wind]``, ``[noise]``, ``[latency]``, ``[mocap]``, ``[controller]`` and
``[params]`` (PX4 parameter overrides) go to ``tools.sim.SimConfig.from_dict``; mockpx4 adds
``[telemetry]`` (stream rates in Hz by MAVLink message name, e.g. ``LOCAL_POSITION_NED = 100``)
and ``[commander]`` (timings of ``CommanderConfig``). Example::

    [vehicle]
    preset = "micro270"
    [wind]
    steady = [0.5, 0.0, 0.0]
    [mocap]
    pos_std = 0.0005
    delay = 0.01
    [params]
    MIS_TAKEOFF_ALT = 1.0
    EKF2_EV_CTRL = 0          # fly without external vision
    [telemetry]
    LOCAL_POSITION_NED = 50
    [commander]
    failsafe_hold_s = 2.0
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from tools.sim import SimConfig

from .commander import CommanderConfig
from .telemetry import telemetry_rates

SIM_TABLES = ("vehicle", "wind", "noise", "latency", "mocap", "controller", "params")
OWN_TABLES = ("telemetry", "commander")


@dataclass(frozen=True)
class MockConfig:
    """Parsed configuration: the SimConfig, stream rates [Hz] and commander timings."""

    sim: object
    telemetry: dict[str, float]
    commander: CommanderConfig


def parse_config(data: dict) -> MockConfig:
    """Build a MockConfig from a parsed TOML dict; ValueError names a bad table or key."""
    for key, value in data.items():
        if key not in SIM_TABLES + OWN_TABLES:
            raise ValueError(
                f"config: unknown table [{key}] (known: {', '.join(SIM_TABLES + OWN_TABLES)})"
            )
        if not isinstance(value, dict):
            raise ValueError(f"config: {key!r} must be a table")
    sim = SimConfig.from_dict({k: v for k, v in data.items() if k in SIM_TABLES})
    return MockConfig(
        sim=sim,
        telemetry=telemetry_rates(data.get("telemetry", {})),
        commander=CommanderConfig.from_dict(data.get("commander", {})),
    )


def load_config(path: str | Path | None) -> MockConfig:
    """Read ``path`` (None: all defaults); ValueError on unreadable TOML or bad keys."""
    if path is None:
        return parse_config({})
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"--config: cannot read {path}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"--config: {path} is not valid TOML: {exc}") from None
    return parse_config(data)
