"""The configuration: one TOML file on top of the shipped `mission/defaults.toml`, validated
completely before anything connects.

`load_config(text, overrides)` layers the shipped defaults, the user's TOML text and a dict of
overrides (nested `{"learner": {"sigma": 0.2}}` or dotted `{"learner.sigma": 0.2}`), checks
every key (type, range or choices, unknown keys) and the values against each other (the
trajectory inside the geofence, step bound, ...), and returns a `Config` of frozen dataclasses,
one per TOML table. Errors are `ConfigError(key, message)` naming the dotted key and the allowed
range or choices. `config_to_toml(cfg)` writes the effective configuration back (round-trips).
The tables are defined in `mission.config_schema`, what a key accepts and `ConfigError` in
`mission.config_spec`, the checks between keys in `mission.config_checks`; every public name is
importable from here. `config_warnings(cfg)` lists what a valid configuration accepts but should
not be left as it is (a MAVLink link beyond this computer), one line each.

Learner presets: `learner.preset` supplies the keys of `PRESET_KEYS`; a key set explicitly in the
user text or the overrides wins over the preset. `"reference"` is Table 3.1 of the reference
exactly; `"default"` is Table 3.1 with w_du = 0.1 instead of 0.6 (with the shipped identified
model and the equality constraints on, it learns the default figure-eight on the simulated vehicle
to about 5 % of e_pos_0 at j = 1 and 1-3 % at j = 2, where Table 3.1 gives about 38 % and 19 %;
`tools/bench_campaign.py` measures both).
"""

from __future__ import annotations

import dataclasses
import functools
import re
import tomllib
from importlib import resources
from typing import Any

import tomli_w

from mission.config_checks import (
    check_consistency,
    config_warnings,
    is_loopback,
    parse_bind,
    parse_vehicle_url,
)
from mission.config_schema import (
    TABLES,
    URL_SCHEMES,
    ZENOH_PROTOCOLS,
    Config,
    ConfigError,
    GateConfig,
    GeofenceConfig,
    LearnerConfig,
    MocapConfig,
    ModelConfig,
    SafetyConfig,
    SessionConfig,
    SimConfig,
    Spec,
    TrajectoryConfig,
    VehicleConfig,
    fence_key,
)
from mission.config_spec import shown

__all__ = [
    "FEEDFORWARD_PRESETS",
    "MAX_CONFIG_BYTES",
    "MAX_NESTING",
    "MAX_TRIALS",
    "PRESETS",
    "PRESET_KEYS",
    "REFERENCE_PRESET",
    "TABLES",
    "URL_SCHEMES",
    "ZENOH_PROTOCOLS",
    "Config",
    "ConfigError",
    "GateConfig",
    "GeofenceConfig",
    "LearnerConfig",
    "MocapConfig",
    "ModelConfig",
    "SafetyConfig",
    "SessionConfig",
    "SimConfig",
    "Spec",
    "TrajectoryConfig",
    "VehicleConfig",
    "check_trials",
    "config_to_dict",
    "config_to_toml",
    "config_warnings",
    "default_toml",
    "fence_key",
    "is_loopback",
    "load_config",
    "parse_bind",
    "parse_vehicle_url",
    "without_secrets",
]

# --------------------------------------------------------------------------------------------
# learner presets

PRESET_KEYS = (
    "p0", "sigma", "eta", "w_e", "w_du", "w_u", "w_v", "w_acc", "u_abs", "du_dt", "d2u_dt2",
    "sigma_schedule", "initial_state_correction",
)  # fmt: skip
REFERENCE_PRESET = {
    "sigma": 0.1,
    "eta": 0.01,
    "p0": 100.0,
    "w_e": 1.0,
    "w_du": 0.6,
    "w_u": 0.0,
    "w_v": 0.0,
    "w_acc": 0.0,
    "u_abs": 4.0,
    "du_dt": 25.0,
    "d2u_dt2": 20.0,
    "sigma_schedule": "constant",
    "initial_state_correction": False,
}
"""Table 3.1 (and 4.3) of the reference; w_u = w_v = 0 as there (the table lists no such term);
a constant sigma and no initial-state correction, as the reference flew."""
PRESETS: dict[str, dict[str, Any]] = {
    "reference": REFERENCE_PRESET,
    "default": {
        **REFERENCE_PRESET,
        "w_du": 0.1,
        "sigma_schedule": "exponential",
        "initial_state_correction": True,
    },
}
"""`default`: Table 3.1 except w_du (see the module docstring), with the iteration-varying
sigma_j and the initial-state correction that `gcs study` shows are better (README, "Learning
beyond the reference")."""
FEEDFORWARD_PRESETS: dict[str, dict[str, Any]] = {
    "velocity": {"w_acc": 0.01},
    "velocity+acceleration": {"w_acc": 0.03},
}
"""What `default` changes per `trajectory.feedforward` mode (README, "Aggressive flight"): with
feed-forward PX4 is sent the acceleration of U_j, and the learner's update is damped where it is
fast (w_acc [s^2], `learner.qp`), since an update that asks for a kick of several m/s^2 excites
what the lifted model does not hold. The values were chosen in `gcs study` at omega = 1, 1.5
and 2 (w_acc 0.003 to 0.3, with w_du 0.1 to 0.6 and eta 0.01, 0.1),
`tools/bench_aggressive.py` measures them."""


# --------------------------------------------------------------------------------------------
# loading


@functools.cache
def default_toml() -> str:
    """The text of the shipped `mission/defaults.toml` (package data, read once)."""
    return resources.files("mission").joinpath("defaults.toml").read_text(encoding="utf-8")


MAX_CONFIG_BYTES = 1 << 20
"""Largest configuration text accepted [bytes of UTF-8]."""
MAX_NESTING = 16
"""Deepest nesting of arrays / inline tables accepted (the schema needs 2)."""
MAX_TRIALS = 1000
"""Most trials one campaign may fly (`--trials`)."""


def check_trials(n: int, key: str = "--trials") -> int:
    """`n` if it is an integer in [1, MAX_TRIALS], else ConfigError naming `key`."""
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_TRIALS:
        raise ConfigError(key, f"expected an integer in [1, {MAX_TRIALS}], got {shown(n)}")
    return n


def load_config(
    text: str | None = None, overrides: dict | None = None, *, source: str = "<config>"
) -> Config:
    """The validated configuration: shipped defaults <- TOML `text` <- `overrides`.

    Args:
        text: a user TOML document (str), only the keys it changes; None for the defaults.
        overrides: nested `{table: {key: value}}` or dotted `{"table.key": value}` values.
        source: where `text` came from, for messages (e.g. "--config lab.toml").

    Raises:
        ConfigError naming the dotted key (unknown table or key, wrong type, out of range,
        inconsistent values) and what is allowed.
    """
    base = _parse("defaults.toml", default_toml())
    user = _parse(source, text) if text is not None else {}
    over = _nest(overrides or {})
    for layer in (user, over):
        _check_known(layer)
    merged: dict[str, dict[str, Any]] = {name: dict(base.get(name, {})) for name in TABLES}
    for layer in (user, over):
        for table, values in layer.items():
            merged[table].update(values)
    preset = _spec(LearnerConfig, "preset").check(
        "learner.preset", merged["learner"].get("preset", "default")
    )
    explicit = set(user.get("learner", {})) | set(over.get("learner", {}))
    values = dict(PRESETS[preset])
    if preset == "default":
        values.update(FEEDFORWARD_PRESETS.get(merged["trajectory"].get("feedforward"), {}))
    for key in PRESET_KEYS:
        if key not in explicit:
            merged["learner"][key] = values[key]
    tables = {name: _build(name, cls, merged[name]) for name, cls in TABLES.items()}
    cfg = Config(**tables)
    check_consistency(cfg)
    return cfg


def config_to_toml(cfg: Config) -> str:
    """The configuration as a TOML document; `load_config(config_to_toml(cfg)) == cfg`."""
    doc = {}
    for name in TABLES:
        table = getattr(cfg, name)
        doc[name] = {
            f.name: list(v) if isinstance(v, tuple) else v
            for f in dataclasses.fields(table)
            for v in [getattr(table, f.name)]
        }
    return tomli_w.dumps(doc)


def without_secrets(cfg: Config) -> Config:
    """`cfg` as a session keeps it on disk: no `live.serve_token` (a secret), and so no
    `live.serve` either (a bind beyond loopback needs the token; serving the console is no part
    of the flight's record)."""
    return dataclasses.replace(cfg, live=dataclasses.replace(cfg.live, serve="", serve_token=""))


def config_to_dict(cfg: Config) -> dict[str, dict[str, Any]]:
    """The configuration as plain nested dicts (lists for tuples), e.g. for JSON or a sim."""
    return tomllib.loads(config_to_toml(cfg))


def _parse(where: str, text: str) -> dict:
    """The TOML document `text`, its size and nesting bounded before it is parsed (messages
    name `where` and the position, never the content)."""
    if not isinstance(text, str):
        raise ConfigError(where, f"expected TOML text (str), got {type(text).__name__}")
    if len(text) > MAX_CONFIG_BYTES:
        raise ConfigError(where, f"larger than {MAX_CONFIG_BYTES} bytes")
    if "\x00" in text:
        raise ConfigError(where, "not a text file (NUL bytes)")
    depth, line = _nesting(text)
    if depth > MAX_NESTING:
        raise ConfigError(where, f"nested {depth} deep at line {line}, more than {MAX_NESTING}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(where, f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(where, "nested too deeply") from None
    except ValueError:  # an integer beyond Python's conversion limit (4300 digits)
        raise ConfigError(where, _long_number(text)) from None


def _long_number(text: str) -> str:
    """Where `text` holds an integer too long to read: its line and key, never the digits."""
    m = re.search(r"[0-9][0-9_]{999,}", text)
    if m is None:
        return "not valid TOML: a value Python cannot convert"
    line = text.count("\n", 0, m.start()) + 1
    start = text.rfind("\n", 0, m.start()) + 1
    key = text[start : m.start()].split("=", 1)[0].strip()
    name = f"{key} = " if key and len(key) <= 64 and key.isprintable() else ""
    return f"line {line}: {name}an integer of {m.end() - m.start()} digits, too long to read"


def _nesting(text: str) -> tuple[int, int]:
    """(deepest nesting of [ ] and { } outside strings and comments, its line) of TOML text.
    Table headers count like arrays ([[a.b]] is 2), which is harmless for the bound."""
    depth = best = 0
    line = best_line = 1
    quote = ""
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            if quote in ('"', "'"):
                quote = ""  # a basic / literal string cannot span lines (tomllib says so)
        elif quote:
            if c == "\\" and quote in ('"', '"""'):
                i += 1
            elif text.startswith(quote, i):
                i += len(quote) - 1
                quote = ""
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "\"'":
            quote = c * 3 if text.startswith(c * 3, i) else c
            i += len(quote) - 1
        elif c in "[{":
            depth += 1
            if depth > best:
                best, best_line = depth, line
        elif c in "]}":
            depth = max(0, depth - 1)
        i += 1
    return best, best_line


def _nest(overrides: dict) -> dict[str, dict[str, Any]]:
    if not isinstance(overrides, dict):
        raise ConfigError("<overrides>", "expected a dict")
    out: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if not isinstance(key, str):
            raise ConfigError(str(key), "override keys must be strings")
        if "." in key:
            table, _, name = key.partition(".")
            if "." in name:
                raise ConfigError(key, "expected 'table.key'")
            out.setdefault(table, {})[name] = value
        elif isinstance(value, dict):
            out.setdefault(key, {}).update(value)
        else:
            raise ConfigError(key, "expected a table (dict) or a dotted 'table.key'")
    return out


def _check_known(layer: dict) -> None:
    for table, values in layer.items():
        if table not in TABLES:
            raise ConfigError(table, f"unknown table; allowed: {', '.join(TABLES)}")
        if not isinstance(values, dict):
            raise ConfigError(table, "expected a table")
        names = [f.name for f in dataclasses.fields(TABLES[table])]
        for key in values:
            if key not in names:
                raise ConfigError(f"{table}.{key}", f"unknown key; allowed: {', '.join(names)}")


def _spec(cls: type, name: str) -> Spec:
    return next(f.metadata["spec"] for f in dataclasses.fields(cls) if f.name == name)


def _build(table: str, cls: type, values: dict) -> Any:
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f"{table}.{f.name}"
        if f.name not in values:
            raise ConfigError(key, "missing (not in the shipped defaults either)")
        kwargs[f.name] = f.metadata["spec"].check(key, values[f.name])
    return cls(**kwargs)
