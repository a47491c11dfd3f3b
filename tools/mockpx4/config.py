"""The ``--config`` TOML file of mockpx4.

Tables ``[vehicle]``, ``[wind]``, ``[noise]``, ``[latency]``, ``[mocap]``, ``[controller]`` go
to ``tools.sim.SimConfig.from_dict``; ``[params]`` holds PX4 parameter overrides applied over
the ``--profile`` (controller gains go to the simulator, the commander/EKF2/land detector ones
of ``px4params.AUTOPILOT_PARAMS`` to the autopilot); mockpx4 adds ``[telemetry]`` (stream rates
in Hz by MAVLink message name, e.g. ``LOCAL_POSITION_NED = 100``). Example::

    [vehicle]
    preset = "micro270"
    [wind]
    steady = [0.5, 0.0, 0.0]
    [mocap]
    pos_std = 0.0005
    delay = 0.01
    [params]
    MIS_TAKEOFF_ALT = 1.0
    COM_DISARM_LAND = 1.0
    [telemetry]
    LOCAL_POSITION_NED = 50
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from tools.sim import SimConfig

from .px4params import AUTOPILOT_PARAMS, check_value
from .telemetry import telemetry_rates

SIM_TABLES = ("vehicle", "wind", "noise", "latency", "mocap", "controller", "params")
OWN_TABLES = ("telemetry",)


@dataclass(frozen=True)
class MockConfig:
    """Parsed configuration: the SimConfig, stream rates [Hz], autopilot parameter overrides."""

    sim: object
    telemetry: dict[str, float]
    autopilot_params: dict[str, float] = field(default_factory=dict)


def parse_config(data: dict) -> MockConfig:
    """Build a MockConfig from a parsed TOML dict; ValueError names a bad table or key."""
    for key, value in data.items():
        if key not in SIM_TABLES + OWN_TABLES:
            raise ValueError(
                f"config: unknown table [{key}] (known: {', '.join(SIM_TABLES + OWN_TABLES)})"
            )
        if not isinstance(value, dict):
            raise ValueError(f"config: {key!r} must be a table")
    sim_data = {k: v for k, v in data.items() if k in SIM_TABLES}
    params = dict(sim_data.get("params", {}))
    own = {}
    for name in [n for n in params if n in AUTOPILOT_PARAMS]:
        value = params.pop(name)
        try:
            own[name] = check_value(name, AUTOPILOT_PARAMS[name], value)
        except ValueError as exc:
            raise ValueError(f"[params]: {exc}") from None
    sim_data["params"] = params
    return MockConfig(
        sim=SimConfig.from_dict(sim_data),
        telemetry=telemetry_rates(data.get("telemetry", {})),
        autopilot_params=own,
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
