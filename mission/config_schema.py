"""What a configuration is: one frozen dataclass per TOML table, each field carrying the `Spec`
of the values it accepts (`mission.config_spec`, with `ConfigError`), and the `Config` of all
tables.

No loading and no trajectory here: `mission.config` reads and checks a configuration on top of
these types.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from mission.config_spec import (
    ConfigError,
    Spec,
    _b,
    _c,
    _f,
    _fl,
    _i,
    _il,
    _s,
    _sl,
)

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "TABLES",
    "URL_SCHEMES",
    "ZENOH_PROTOCOLS",
    "Config",
    "ConfigError",
    "GateConfig",
    "GeofenceConfig",
    "LearnerConfig",
    "LiveConfig",
    "MocapConfig",
    "ModelConfig",
    "SafetyConfig",
    "SessionConfig",
    "SimConfig",
    "SitlConfig",
    "Spec",
    "TrajectoryConfig",
    "VehicleConfig",
    "fence_key",
]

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
    origin: the EKF origin [lat deg, lon deg, alt m] the GCS sets when the autopilot has
    no global position (no GPS indoors), so Hold and RTL work. Keep the altitude 0 (the lab
    floor): without GPS PX4 moves its local height by the origin's altitude when it takes the
    origin (release/1.14: `ekf2/EKF/ekf_helper.cpp` setEkfGlobalOrigin keeps the altitude
    above sea level, so a 488 m origin puts the vehicle 488 m below its vision height) and,
    with EKF2_HGT_REF vision, at every vision height reset (main 2026:
    `aid_sources/external_vision/ev_height_control.cpp`); `config_warnings` says so.
    forward: MAVLink URLs of other ground stations (QGroundControl: udpout://HOST:14550) that
    get what the autopilot sends; forward_commands: let them command the vehicle too (off: only
    their reads and heartbeats reach it, commands are dropped and counted)."""

    url: str = _s(nonempty=True)
    takeoff_altitude: float = _f(0.3, 20.0)
    connect_timeout: float = _f(1.0, 600.0)
    origin: tuple[float, float, float] = _fl(3, -1000.0, 9000.0)
    forward: tuple[str, ...] = _sl()
    forward_commands: bool = _b()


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
    """[gate]: radius [m] around the start point, speed [m/s], dwell [s], timeout [s]; fit_s
    [s]: the hover measured at the start point before the first trial, to which the gate and
    safety.max_deviation are widened when the vehicle cannot hold them (0: off,
    `mission.hover`), at most to max_radius [m] (beyond it the campaign stops, saying so)."""

    radius: float = _f(0.0, 1.0, lo_open=True)
    speed: float = _f(0.0, 1.0, lo_open=True)
    dwell: float = _f(0.0, 60.0)
    timeout: float = _f(0.0, 600.0, lo_open=True)
    fit_s: float = _f(0.0, 60.0)
    max_radius: float = _f(0.0, 2.0, lo_open=True)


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
    max_retries: re-flights of a trial aborted by a transient cause, link_wait_s [s]: the
    longest wait for a lost link to return, px4_checks: check the autopilot's parameters
    before arming."""

    max_deviation: float = _f(0.0, 5.0, lo_open=True)
    min_mocap_rate: float = _f(1.0, 1000.0)
    mocap_loss: str = _c("land", "hold")
    mocap_recover_s: float = _f(0.0, 30.0)
    max_speed: float = _f(0.0, 20.0, lo_open=True)
    max_accel: float = _f(0.0, 50.0, lo_open=True)
    max_estimate_gap: float = _f(0.0, 5.0, lo_open=True)
    max_attitude_gap: float = _f(0.0, 180.0, lo_open=True)
    max_retries: int = _i(0, 10)
    link_wait_s: float = _f(1.0, 600.0)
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
class SitlConfig:
    """[sitl]: PX4 SITL (SIH physics) as the vehicle of ``--sitl`` (`gcs.sitl`).

    px4_build_dir: a PX4 SITL build (holding bin/px4 and etc/) the GCS starts; "" = the
    environment variable KILC_PX4_SITL, else attach to a SITL already running. instance: PX4
    instance number (-1 = the first free one when starting, 0 when attaching). model:
    PX4_SIM_MODEL. work_dir: PX4's working folder, kept (its saved parameters survive); "" = a
    new temporary one each start (PX4's defaults). Mocap made from SIH's ground truth:
    mocap_noise_m [m, 1 sigma per axis], mocap_noise_deg [deg, 1 sigma per axis],
    mocap_delay_s [s] latency, mocap_dropout probability per sample of a lost pose, seed of
    both. gps: SIH's simulated GNSS receiver (SENS_EN_GPSSIM); off by default, as in a lab."""

    px4_build_dir: str = _s()
    instance: int = _i(-1, 9)
    model: str = _c("sihsim_quadx")
    work_dir: str = _s()
    gps: bool = _b()
    mocap_noise_m: float = _f(0.0, 0.1)
    mocap_noise_deg: float = _f(0.0, 10.0)
    mocap_delay_s: float = _f(0.0, 1.0)
    mocap_dropout: float = _f(0.0, 0.9)
    seed: int = _i(0, 2**32 - 1)


@dataclass(frozen=True)
class LiveConfig:
    """[live]: the operator's views beyond the terminal. foxglove: "[HOST:]PORT" of a Foxglove
    WebSocket server streaming the flight ("" off; HOST defaults to 127.0.0.1). serve:
    "[HOST:]PORT" the console is served on to a browser by ``gcs tui --serve`` ("" off).
    serve_token: the token a browser must present; required for any HOST but loopback."""

    foxglove: str = _s()
    serve: str = _s()
    serve_token: str = _s()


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
    sitl: SitlConfig
    live: LiveConfig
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
    "sitl": SitlConfig,
    "live": LiveConfig,
    "session": SessionConfig,
}


# --------------------------------------------------------------------------------------------
# the key to blame


def fence_key(
    tr: TrajectoryConfig,
    axis: int,
    lo: Sequence[float] | np.ndarray,
    hi: Sequence[float] | np.ndarray,
) -> str:
    """The key to blame when the trajectory leaves the geofence minus margin (`lo`, `hi` (3,)
    NED [m]) on `axis` (0 n, 1 e, 2 d): the hover point's own key (trajectory.hover_ne,
    trajectory.altitude) when the hover point is already outside, else trajectory.scale."""
    hover = (tr.hover_ne[0], tr.hover_ne[1], -tr.altitude)[axis]
    if not lo[axis] <= hover <= hi[axis]:
        return "trajectory.altitude" if axis == 2 else "trajectory.hover_ne"
    return "trajectory.scale"
