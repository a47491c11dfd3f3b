"""The ``--config`` TOML file of mockpx4.

Tables ``[vehicle]``, ``[wind]``, ``[noise]``, ``[latency]``, ``[mocap]``, ``[controller]`` go
to ``tools.sim.SimConfig.from_dict``; ``[params]`` holds PX4 parameter overrides applied over
the ``--profile`` (controller gains go to the simulator, the commander/EKF2/land detector ones
of ``px4params.AUTOPILOT_PARAMS`` to the autopilot; every value is checked against PX4's
range, ``check_params``); mockpx4 adds ``[telemetry]`` (stream rates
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

from tools.sim import PX4_PARAMS, SimConfig

from .px4params import AUTOPILOT_PARAMS, ParamError, check_value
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
    own, params = check_params(sim_data.get("params", {}))
    sim_data["params"] = params
    return MockConfig(
        sim=SimConfig.from_dict(sim_data),
        telemetry=telemetry_rates(data.get("telemetry", {})),
        autopilot_params=own,
    )


def check_params(params: dict) -> tuple[dict[str, float], dict[str, float]]:
    """``[params]`` checked and split: (the autopilot's, ``AUTOPILOT_PARAMS``; the simulator's,
    ``tools.sim.PX4_PARAMS``). ParamError ``[params] NAME: why`` for a name the mock does not
    know or a value that is not a number, not whole for an INT32, or outside PX4's range (the
    message names the value and the range)."""
    own: dict[str, float] = {}
    sim: dict[str, float] = {}
    for name, value in params.items():
        spec = AUTOPILOT_PARAMS.get(name) or PX4_PARAMS.get(name)
        if spec is None:
            raise ParamError(
                str(name), "unknown parameter: mockpx4 does not simulate it", "[params]"
            )
        try:
            v = check_value(name, spec, value)
        except ParamError as exc:
            raise ParamError(exc.name, exc.why, "[params]") from None
        (own if name in AUTOPILOT_PARAMS else sim)[name] = v
    return own, sim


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
