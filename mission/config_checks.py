"""The checks of a configuration's values against each other, the trajectory among them: it is
built (`mission.flight_path`) and checked against the geofence, the setpoint limits and the
learner's bounds. Each error is a `ConfigError` naming the key to change.
"""

from __future__ import annotations

import math

import numpy as np

from mission.config_schema import (
    URL_SCHEMES,
    ZENOH_PROTOCOLS,
    Config,
    ConfigError,
    TrajectoryConfig,
)
from mission.flight_path import build_trajectory, check_trajectory
from mission.trajectory import MAX_DURATION_S, TrajectoryError

TRAJECTORY_KEYS: dict[str, str] = {
    "scale": "scale",
    "radius": "scale",
    "omega": "omega",
    "altitude": "altitude",
    "spline_time": "spline_time",
    "loops": "loops",
    "hover_ne": "hover_ne",
    "amplitude": "lissajous_amplitude",
    "frequency": "lissajous_frequency",
    "phase": "lissajous_phase",
    "tcfg.shape": "shape",
}
"""The [trajectory] key behind each argument that `mission.flight_path.build_trajectory` and the
constructors it calls name in a `TrajectoryError` (the Lissajous amplitude is
trajectory.scale x trajectory.lissajous_amplitude)."""


def trajectory_config_error(exc: ValueError) -> ConfigError:
    """The ConfigError for an error of `build_trajectory`: the key of the argument a
    TrajectoryError names (TRAJECTORY_KEYS) with its reason; any other error blames
    trajectory.shape with the whole message."""
    if isinstance(exc, TrajectoryError) and exc.arg in TRAJECTORY_KEYS:
        return ConfigError(f"trajectory.{TRAJECTORY_KEYS[exc.arg]}", exc.why)
    return ConfigError("trajectory.shape", str(exc))


def check_duration(tr: TrajectoryConfig) -> None:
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


def check_consistency(cfg: Config) -> None:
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
        return  # the file is read by the caller; mission.flight_path checks the built trajectory
    check_duration(tr)  # before anything is sampled
    try:
        traj = build_trajectory(tr)
    except ValueError as exc:
        raise trajectory_config_error(exc) from None
    check_trajectory(traj, cfg)
