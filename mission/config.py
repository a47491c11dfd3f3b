"""The configuration: one TOML file on top of the shipped `mission/defaults.toml`, validated
completely before anything connects.

`load_config(text, overrides)` layers the shipped defaults, the user's TOML text and a dict of
overrides (nested `{"learner": {"sigma": 0.2}}` or dotted `{"learner.sigma": 0.2}`), checks
every key (type, range or choices, unknown keys) and the values against each other (the
trajectory inside the geofence, step bound, ...), and returns a `Config` of frozen dataclasses,
one per TOML table. Errors are `ConfigError(key, message)` naming the dotted key and the allowed
range or choices. `config_to_toml(cfg)` writes the effective configuration back (round-trips).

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
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np
import tomli_w

from mission.trajectory import MAX_DURATION_S


class ConfigError(ValueError):
    """A configuration value is wrong: `key` is the dotted key, `message` says what is allowed."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


# --------------------------------------------------------------------------------------------
# field specifications


@dataclass(frozen=True)
class Spec:
    """What a key accepts. kind: float | int | bool | str | choice | floats | ints | strs."""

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
                raise ConfigError(key, f"expected {self.describe()}, got {value!r}")
            return Spec("float", -360.0, 360.0)._scalar(key, value, self)
        if k == "numtable":
            if not isinstance(value, dict):
                raise ConfigError(key, f"expected {self.describe()}, got {value!r}")
            out = {}
            for name, v in value.items():
                if not (isinstance(name, str) and name and name.replace("_", "").isalnum()):
                    raise ConfigError(f"{key}.{name}", "expected a parameter name like MPC_XY_P")
                out[name] = Spec("float", allow_inf=False)._scalar(f"{key}.{name}", v, self)
            return out
        if k in ("floats", "ints", "strs"):
            if not isinstance(value, list | tuple):
                raise ConfigError(key, f"expected {self.describe()}, got {value!r}")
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
        k = self.kind
        if k == "bool":
            if not isinstance(value, bool):
                raise ConfigError(key, f"expected true or false, got {value!r}")
            return value
        if k in ("str", "choice"):
            if not isinstance(value, str):
                raise ConfigError(key, f"expected {outer.describe()}, got {value!r}")
            if k == "choice" and value not in self.choices:
                raise ConfigError(key, f"expected {self.describe()}, got {value!r}")
            if self.nonempty and not value.strip():
                raise ConfigError(key, f"expected {outer.describe()}, got an empty string")
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"expected {outer.describe()}, got {value!r}")
        if k == "int":
            if not isinstance(value, int):
                raise ConfigError(key, f"expected {outer.describe()}, got {value!r}")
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
            raise ConfigError(key, f"expected {outer.describe()}, got {value!r}")
        return value


def _f(lo=None, hi=None, lo_open=False, hi_open=False, allow_inf=False) -> Any:
    return field(metadata={"spec": Spec("float", lo, hi, lo_open, hi_open, allow_inf=allow_inf)})


def _i(lo=None, hi=None) -> Any:
    return field(metadata={"spec": Spec("int", lo, hi)})


def _b() -> Any:
    return field(metadata={"spec": Spec("bool")})


def _s(nonempty=False) -> Any:
    return field(metadata={"spec": Spec("str", nonempty=nonempty)})


def _c(*choices: str) -> Any:
    return field(metadata={"spec": Spec("choice", choices=choices)})


def _fl(length: int, lo=None, hi=None, lo_open=False) -> Any:
    return field(metadata={"spec": Spec("floats", lo, hi, lo_open=lo_open, length=length)})


def _il(length: int, lo=None, hi=None) -> Any:
    return field(metadata={"spec": Spec("ints", lo, hi, length=length)})


def _sl(nonempty=False) -> Any:
    return field(metadata={"spec": Spec("strs", nonempty=nonempty)})


# --------------------------------------------------------------------------------------------
# tables

URL_SCHEMES = (
    "udpin://", "udpout://", "udp://", "tcpin://", "tcpout://", "tcp://", "serial://",
    "serial_flowcontrol://",
)  # fmt: skip
ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


@dataclass(frozen=True)
class VehicleConfig:
    """[vehicle]: url (MAVSDK connection URL), takeoff_altitude [m], connect_timeout [s],
    origin: the EKF origin [lat deg, lon deg, alt m AMSL] the GCS sets when the autopilot has
    no global position (no GPS indoors), so Hold and RTL work."""

    url: str = _s(nonempty=True)
    takeoff_altitude: float = _f(0.3, 20.0)
    connect_timeout: float = _f(1.0, 600.0)
    origin: tuple[float, float, float] = _fl(3, -1000.0, 9000.0)


@dataclass(frozen=True)
class MocapConfig:
    """[mocap]: Zenoh endpoints and key, payload format, world frame of the poses, max_age_s [s],
    forward_to_vehicle (ODOMETRY to PX4) at forward_rate [Hz] with ODOMETRY time_usec
    timestamp "arrival" (0: PX4 stamps on arrival) or "capture" (Unix capture time, MAVSDK
    timesync on), multicast scouting; source (zenoh | ros2 | motioncapture) with the ros2 topic
    and domain_id, the motioncapture system, hostname and rigid_body; plausibility: max_jump [m
    per sample at safety.min_mocap_rate, scaled by dt], stamp_window_s [s], bounds_margin [m
    beyond the geofence], publisher (pinned Zenoh source id or rmw_zenoh GID, "" any one);
    zenoh_config: a Zenoh JSON5 file (TLS, authentication) under the session's configuration."""

    endpoints: tuple[str, ...] = _sl()
    key: str = _s(nonempty=True)
    format: str = _c("ros2-posestamped", "rmw-zenoh", "compact", "ros2-odometry")
    frame: str = _c("enu", "ned")
    max_age_s: float = _f(0.0, 2.0, lo_open=True)
    forward_to_vehicle: bool = _b()
    forward_rate: float = _f(10.0, 200.0)
    timestamp: str = _c("arrival", "capture")
    multicast: bool = _b()
    # -- mocap.source and the keys of the ros2 / motioncapture sources (gcs.mocap.sources) --
    source: str = _c("zenoh", "ros2", "motioncapture")
    topic: str = _s(nonempty=True)
    domain_id: int = _i(0, 232)
    system: str = _c("optitrack", "vicon", "qualisys", "vrpn")
    hostname: str = _s()
    rigid_body: str = _s()
    # plausibility (gcs.mocap.checks) and transport security
    max_jump: float = _f(0.0, 10.0, lo_open=True)
    stamp_window_s: float = _f(0.0, 10.0, lo_open=True)
    bounds_margin: float = _f(0.0, 100.0)
    publisher: str = _s()
    zenoh_config: str = _s()


@dataclass(frozen=True)
class TrajectoryConfig:
    """[trajectory]: shape and its parameters (m, rad/s, s), ILC rate f_ilc and setpoint
    stream_rate [Hz], learning axes, feed-forward ("none", "velocity",
    "velocity+acceleration": the exact derivatives of the streamed U_j sent with each setpoint)
    and interpolation of U_j, CSV file, yaw: the heading held while flying ("entry": the
    heading when offboard starts; or degrees, NED, 0 = north, in the mocap frame; "follow":
    along the path tangent, turning at most max_yaw_rate [deg/s])."""

    shape: str = _c("figure_eight", "circle", "lissajous", "csv")
    scale: float = _f(0.0, 50.0, lo_open=True)
    omega: float = _f(0.0, 10.0, lo_open=True)
    altitude: float = _f(0.2, 50.0)
    spline_time: float = _f(0.5, 60.0)
    loops: int = _i(1, 100)
    hover_ne: tuple[float, float] = _fl(2, -100.0, 100.0)
    f_ilc: float = _f(1.0, 100.0)
    stream_rate: float = _f(10.0, 250.0)
    axes: str = _c("ne", "ned")
    feedforward: str = _c("none", "velocity", "velocity+acceleration")
    interpolation: str = _c("auto", "linear", "pchip", "cubic", "bspline")
    file: str = _s()
    lissajous_amplitude: tuple[float, float, float] = _fl(3, 0.0, 50.0)
    lissajous_frequency: tuple[int, int, int] = _il(3, 0, 20)
    lissajous_phase: tuple[float, float, float] = _fl(3, -2 * math.pi, 2 * math.pi)
    yaw: Any = field(metadata={"spec": Spec("heading")})
    max_yaw_rate: float = _f(1.0, 360.0)


@dataclass(frozen=True)
class LearnerConfig:
    """[learner]: algorithm, preset and the K-ILC design parameters of Table 3.1 (sigma, eta, p0,
    weights w_e, w_du, w_u, w_v, w_acc [s^2] (on the acceleration of the update, learner.qp);
    constraints u_abs [m], du_dt [m/s], d2u_dt2 [m/s^2], inf disables one), the initial input,
    equality toggles, P-type gain/shift [samples]/cutoff [Hz]; limits: "vehicle" bounds du_dt
    and d2u_dt2 per axis by the vehicle's limits (PX4's MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN,
    MPC_ACC_HOR_MAX, MPC_TILTMAX_AIR; read from the autopilot, or the vel_max_xy [m/s],
    vel_max_up/dn [m/s], acc_max_xy [m/s^2], tilt_max [deg] set here, inf = read), times
    limits_margin (mission.limits), "config": du_dt and d2u_dt2 alone."""

    algorithm: str = _c("kilc", "qilc", "ptype")
    preset: str = _c("reference", "default")
    p0: float = _f(0.0, 1e6, lo_open=True)
    sigma: float = _f(0.0, 1e3)
    eta: float = _f(0.0, 1e3)
    w_e: float = _f(0.0, 1e3, lo_open=True)
    w_du: float = _f(0.0, 1e3)
    w_u: float = _f(0.0, 1e3)
    w_v: float = _f(0.0, 1e3)
    w_acc: float = _f(0.0, 1e3)
    u_abs: float = _f(0.0, 100.0, lo_open=True, allow_inf=True)
    du_dt: float = _f(0.0, 1e3, lo_open=True, allow_inf=True)
    d2u_dt2: float = _f(0.0, 1e4, lo_open=True, allow_inf=True)
    initial_input: str = _c("desired", "nominal")
    first_equality: bool = _b()
    last_equality: bool = _b()
    sigma_schedule: str = _c("constant", "exponential")
    sigma_final: float = _f(0.0, 1e3)
    sigma_decay: float = _f(0.0, 1.0)
    initial_state_correction: bool = _b()
    ptype_gain: float = _f(0.0, 2.0, lo_open=True)
    ptype_shift: int = _i(-1, 20)
    ptype_cutoff: float = _f(0.0, 50.0)
    limits: str = _c("vehicle", "config")
    limits_margin: float = _f(0.1, 1.0)
    vel_max_xy: float = _f(0.0, 50.0, lo_open=True, allow_inf=True)
    vel_max_up: float = _f(0.0, 50.0, lo_open=True, allow_inf=True)
    vel_max_dn: float = _f(0.0, 50.0, lo_open=True, allow_inf=True)
    acc_max_xy: float = _f(0.0, 100.0, lo_open=True, allow_inf=True)
    tilt_max: float = _f(0.0, 89.0, lo_open=True, allow_inf=True)


@dataclass(frozen=True)
class GateConfig:
    """[gate]: radius [m] around the start point, speed [m/s], dwell [s], timeout [s]."""

    radius: float = _f(0.0, 1.0, lo_open=True)
    speed: float = _f(0.0, 1.0, lo_open=True)
    dwell: float = _f(0.0, 60.0)
    timeout: float = _f(0.0, 600.0, lo_open=True)


@dataclass(frozen=True)
class GeofenceConfig:
    """[geofence]: min, max corners (NED, m), margin [m], max_step [m per setpoint]."""

    min: tuple[float, float, float] = _fl(3, -100.0, 100.0)
    max: tuple[float, float, float] = _fl(3, -100.0, 100.0)
    margin: float = _f(0.0, 2.0)
    max_step: float = _f(0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class SafetyConfig:
    """[safety]: max_deviation [m] from the reference, min_mocap_rate [Hz] before arming,
    mocap_loss ("land" at once, or "hold" and land after mocap_recover_s [s]), max_speed [m/s]
    of velocity setpoints, max_accel [m/s^2] of acceleration setpoints,
    max_estimate_gap [m] between mocap and the autopilot's position and
    max_attitude_gap [deg] between their attitudes (before arming and in flight),
    max_retries: re-flights of a trial aborted by a transient cause, px4_checks: check the
    autopilot's parameters before arming."""

    max_deviation: float = _f(0.0, 5.0, lo_open=True)
    min_mocap_rate: float = _f(1.0, 1000.0)
    mocap_loss: str = _c("land", "hold")
    mocap_recover_s: float = _f(0.0, 30.0)
    max_speed: float = _f(0.0, 20.0, lo_open=True)
    max_accel: float = _f(0.0, 50.0, lo_open=True)
    max_estimate_gap: float = _f(0.0, 5.0, lo_open=True)
    max_attitude_gap: float = _f(0.0, 180.0, lo_open=True)
    max_retries: int = _i(0, 10)
    px4_checks: bool = _b()


@dataclass(frozen=True)
class ModelConfig:
    """[model]: file of an identified model (mission.model_file); empty: the default model."""

    file: str = _s()


@dataclass(frozen=True)
class SimConfig:
    """[sim]: seed, vehicle preset, steady wind_ned [m/s], mocap noise [m, deg], rate [Hz],
    delay [s], turbulence [m/s], params: PX4 parameter overrides of the simulated vehicle
    (names and ranges are checked by the simulator); profile "lab" (configured for mocap, as
    `gcs px4 setup` leaves it) or "fresh" (PX4's defaults), yaw0 [deg] initial heading,
    mocap_yaw [deg] mocap frame rotated from north, body_yaw [deg] rigid body's forward axis
    misdefined, rc: an RC link."""

    profile: str = _c("lab", "fresh")
    yaw0: float = _f(-360.0, 360.0)
    mocap_yaw: float = _f(-360.0, 360.0)
    body_yaw: float = _f(-360.0, 360.0)
    rc: bool = _b()
    seed: int = _i(0, 2**32 - 1)
    vehicle: str = _c("micro270", "sih")
    wind_ned: tuple[float, float, float] = _fl(3, -15.0, 15.0)
    mocap_noise_m: float = _f(0.0, 0.1)
    mocap_noise_deg: float = _f(0.0, 10.0)
    mocap_rate: float = _f(1.0, 1000.0)
    mocap_delay_s: float = _f(0.0, 1.0)
    turbulence: float = _f(0.0, 5.0)
    params: dict[str, float] = field(metadata={"spec": Spec("numtable")})


@dataclass(frozen=True)
class SessionConfig:
    """[session]: root folder of the session records."""

    root: str = _s(nonempty=True)


@dataclass(frozen=True)
class Config:
    """The effective configuration, one frozen dataclass per TOML table."""

    vehicle: VehicleConfig
    mocap: MocapConfig
    trajectory: TrajectoryConfig
    learner: LearnerConfig
    gate: GateConfig
    geofence: GeofenceConfig
    safety: SafetyConfig
    model: ModelConfig
    sim: SimConfig
    session: SessionConfig


TABLES: dict[str, type] = {
    "vehicle": VehicleConfig,
    "mocap": MocapConfig,
    "trajectory": TrajectoryConfig,
    "learner": LearnerConfig,
    "gate": GateConfig,
    "geofence": GeofenceConfig,
    "safety": SafetyConfig,
    "model": ModelConfig,
    "sim": SimConfig,
    "session": SessionConfig,
}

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
        raise ConfigError(key, f"expected an integer in [1, {MAX_TRIALS}], got {n!r}")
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
    _check_consistency(cfg)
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


# --------------------------------------------------------------------------------------------
# consistency


def fence_key(tr: TrajectoryConfig, axis: int, lo, hi) -> str:
    """The key to blame when the trajectory leaves the geofence minus margin (`lo`, `hi` (3,)
    NED [m]) on `axis` (0 n, 1 e, 2 d): the hover point's own key (trajectory.hover_ne,
    trajectory.altitude) when the hover point is already outside, else trajectory.scale."""
    hover = (tr.hover_ne[0], tr.hover_ne[1], -tr.altitude)[axis]
    if not lo[axis] <= hover <= hi[axis]:
        return "trajectory.altitude" if axis == 2 else "trajectory.hover_ne"
    return "trajectory.scale"


def _check_duration(tr: TrajectoryConfig) -> None:
    """ConfigError naming trajectory.omega or trajectory.loops when the periodic shape would
    last longer than MAX_DURATION_S: 2 spline_time + loops 2 pi / omega."""
    duration = 2 * tr.spline_time + tr.loops * 2 * math.pi / tr.omega
    if duration > MAX_DURATION_S:
        key = "trajectory.loops" if tr.loops > 1 else "trajectory.omega"
        raise ConfigError(
            key,
            f"the trajectory would last {duration:.4g} s (loops {tr.loops} x 2 pi / omega "
            f"{tr.omega:g} rad/s), more than {MAX_DURATION_S:g} s",
        )


def _check_consistency(cfg: Config) -> None:
    """Checks between keys; each error names the key to change."""
    v, m, tr, lr, g, gf = (
        cfg.vehicle,
        cfg.mocap,
        cfg.trajectory,
        cfg.learner,
        cfg.gate,
        cfg.geofence,
    )
    if not v.url.startswith(URL_SCHEMES) or len(v.url.split("://", 1)[1]) == 0:
        raise ConfigError("vehicle.url", f"expected a URL starting with one of {URL_SCHEMES}")
    lat, lon, _ = v.origin
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ConfigError(
            "vehicle.origin", f"expected [lat in [-90, 90], lon in [-180, 180], alt]: {v.origin}"
        )
    # -- mocap.source: the ros2 / motioncapture sources --
    if m.source == "ros2" and m.format not in ("ros2-posestamped", "ros2-odometry"):
        raise ConfigError(
            "mocap.format", f'the ros2 source reads "ros2-posestamped" or "ros2-odometry", '
            f"got {m.format!r}"
        )  # fmt: skip
    if m.source == "ros2" and (any(c.isspace() for c in m.topic) or m.topic.strip("/") == ""):
        raise ConfigError(
            "mocap.topic", f"expected a ROS 2 topic like '/vrpn_mocap/cf1/pose': {m.topic!r}"
        )
    if m.source == "motioncapture" and not m.hostname:
        raise ConfigError(
            "mocap.hostname", "the motioncapture source needs the mocap server's address"
        )
    if m.source == "motioncapture" and not m.rigid_body:
        raise ConfigError(
            "mocap.rigid_body", "the motioncapture source needs the rigid body's name"
        )
    # -- Zenoh --
    if m.source == "zenoh" and not m.endpoints and not m.multicast:
        raise ConfigError("mocap.endpoints", "needs at least one endpoint unless mocap.multicast")
    for i, ep in enumerate(m.endpoints):
        proto, sep, addr = ep.partition("/")
        if not sep or proto not in ZENOH_PROTOCOLS or not addr:
            raise ConfigError(
                f"mocap.endpoints[{i}]",
                f"expected '<protocol>/<address>' with protocol in {ZENOH_PROTOCOLS}, got {ep!r}",
            )
    if m.key.startswith("/") or m.key.endswith("/") or any(c.isspace() for c in m.key):
        raise ConfigError("mocap.key", f"expected a Zenoh key like 'mocap/vehicle/pose': {m.key!r}")
    lo, hi = np.array(gf.min), np.array(gf.max)
    for i, axis in enumerate("ned"):
        if hi[i] - lo[i] <= 2 * gf.margin:
            raise ConfigError(
                "geofence.max",
                f"{axis}: max {hi[i]:g} must exceed min {lo[i]:g} by more than 2 x margin "
                f"({2 * gf.margin:g} m)",
            )
    if tr.stream_rate < tr.f_ilc:
        raise ConfigError(
            "trajectory.stream_rate",
            f"must be >= trajectory.f_ilc ({tr.f_ilc:g} Hz), got {tr.stream_rate:g}",
        )
    if tr.feedforward == "velocity+acceleration" and tr.interpolation == "linear":
        raise ConfigError(
            "trajectory.interpolation",
            'acceleration feed-forward needs "auto", "bspline", "cubic" or "pchip": a linear '
            "interpolation of U_j has no acceleration",
        )
    if tr.shape == "csv" and not tr.file.strip():
        raise ConfigError("trajectory.file", 'needs a CSV file when trajectory.shape = "csv"')
    if g.timeout <= g.dwell:
        raise ConfigError("gate.timeout", f"must exceed gate.dwell ({g.dwell:g} s)")
    if lr.algorithm == "ptype" and lr.ptype_cutoff >= tr.f_ilc / 2:
        raise ConfigError(
            "learner.ptype_cutoff",
            f"must be below the Nyquist rate f_ilc/2 = {tr.f_ilc / 2:g} Hz (0 = no filter)",
        )
    inner_lo, inner_hi = lo + gf.margin, hi - gf.margin
    takeoff = -v.takeoff_altitude
    if not inner_lo[2] <= takeoff <= inner_hi[2]:
        raise ConfigError(
            "vehicle.takeoff_altitude",
            f"{v.takeoff_altitude:g} m is outside the geofence minus margin "
            f"(down in [{inner_lo[2]:g}, {inner_hi[2]:g}] m)",
        )
    if tr.shape == "csv":
        return  # the file is read by the caller; mission.plan checks the built trajectory
    _check_duration(tr)  # before anything is sampled
    from mission.plan import build_trajectory, check_trajectory

    try:
        traj = build_trajectory(tr)
    except ValueError as exc:
        arg, _, why = str(exc).partition(": ")
        arg = arg.split("/")[-1]  # "amplitude/frequency": the frequencies are the usual culprit
        key = {"radius": "scale", "amplitude": "lissajous_amplitude"}.get(arg, arg)
        key = {"frequency": "lissajous_frequency", "phase": "lissajous_phase"}.get(key, key)
        names = {f.name for f in dataclasses.fields(TrajectoryConfig)}
        if key not in names:
            key, why = "shape", str(exc)
        raise ConfigError(f"trajectory.{key}", why) from None
    check_trajectory(traj, cfg)
