"""The checks of a configuration's values against each other, the trajectory among them: it is
built (`mission.flight_path`) and checked against the geofence, the setpoint limits and the
learner's bounds; and the checks of the values with a grammar of their own (`vehicle.url`,
`mocap.key`). Each error is a `ConfigError` naming the key to change; `config_warnings` lists
what is accepted but unsafe (a MAVLink link beyond this computer).
"""

from __future__ import annotations

import ipaddress
import math
import re
from dataclasses import dataclass

import numpy as np

from mission.config_schema import (
    URL_SCHEMES,
    ZENOH_PROTOCOLS,
    Config,
    ConfigError,
    TrajectoryConfig,
)
from mission.config_spec import shown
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
    link = parse_vehicle_url(v.url)
    if v.forward and link.scheme in ("tcpin", "udp", "tcp"):
        raise ConfigError(
            "vehicle.forward",
            f"the GCS relays other ground stations only on udpin://, udpout://, tcpout:// and "
            f"serial:// links, not on vehicle.url {shown(v.url)}",
        )
    for i, url in enumerate(v.forward):
        key = f"vehicle.forward[{i}]"
        fw = parse_vehicle_url(url, key)
        if fw.scheme not in ("udpout", "udpin"):
            raise ConfigError(
                key, f"expected udpout://HOST:PORT (or udpin://HOST:PORT), got {shown(url)}"
            )
    if v.forward_commands and not v.forward:
        raise ConfigError("vehicle.forward_commands", "needs vehicle.forward (no station to obey)")
    for key in ("foxglove", "serve"):
        if getattr(cfg.live, key):
            parse_bind(getattr(cfg.live, key), f"live.{key}")
    if cfg.live.serve and not cfg.live.serve_token:
        host, _ = parse_bind(cfg.live.serve, "live.serve")
        if not _loopback(host):
            raise ConfigError(
                "live.serve",
                f"serving the console on {host} (beyond this computer) needs a token: set "
                "live.serve_token or give --token",
            )
    lat, lon, _ = v.origin
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ConfigError(
            "vehicle.origin", f"expected [lat in [-90, 90], lon in [-180, 180], alt]: {v.origin}"
        )
    # -- mocap.source: the ros2 / motioncapture sources --
    if m.source == "ros2" and m.format not in ("ros2-posestamped", "ros2-odometry"):
        raise ConfigError(
            "mocap.format", f'the ros2 source reads "ros2-posestamped" or "ros2-odometry", '
            f"got {shown(m.format)}"
        )  # fmt: skip
    if m.source == "ros2" and (any(c.isspace() for c in m.topic) or m.topic.strip("/") == ""):
        raise ConfigError(
            "mocap.topic",
            f"expected a ROS 2 topic like '/vrpn_mocap/cf1/pose': {shown(m.topic)}",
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
                f"expected '<protocol>/<address>' with protocol in {ZENOH_PROTOCOLS}, "
                f"got {shown(ep)}",
            )
    check_mocap_key(m.key)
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


# --------------------------------------------------------------------------------------------
# vehicle.url and mocap.key

MAX_BAUD = 10_000_000
"""Highest serial baud rate accepted [bit/s]."""
_LABEL = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?")
"""One label of a host name (RFC 1123)."""


@dataclass(frozen=True)
class VehicleUrl:
    """A parsed `vehicle.url` in MAVSDK's forms: `scheme` (udpin, udpout, tcpin, tcpout, serial,
    serial_flowcontrol, the deprecated udp and tcp) with `host` and `port`, or the serial
    `device` and `baud`; `listens`: the host is an address of this computer to listen on."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def listens(self) -> bool:
        if self.scheme in ("udpin", "tcpin"):
            return True
        return self.scheme in ("udp", "tcp") and self.host in ("", "0.0.0.0")  # MAVSDK's rule


def _digits(text: str, most: int) -> int | None:
    """The number `text` spells in at most `most` ASCII digits, else None."""
    ok = 0 < len(text) <= most and text.isascii() and text.isdigit()
    return int(text) if ok else None


def _host_error(host: str) -> str | None:
    """Why `host` is not an IPv4 address or a host name, or None."""
    if ":" in host or host.startswith("["):
        return (
            "an IPv6 address: MAVSDK's URLs have no IPv6 form and the link is IPv4; use an "
            "IPv4 address or a host name"
        )
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return "not a valid IPv4 address"
        return None
    name = host[:-1] if host.endswith(".") else host
    if len(name) > 253 or not all(_LABEL.fullmatch(label) for label in name.split(".")):
        return "not a valid address or host name"
    return None


def parse_vehicle_url(url: str, key: str = "vehicle.url") -> VehicleUrl:
    """`vehicle.url` (or the URL at config key `key`) parsed: udpin://HOST:PORT (HOST empty:
    every interface), udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT,
    serial:///dev/NAME:BAUD (and serial_flowcontrol://, the deprecated udp:// and tcp://);
    PORT in [1, 65535], HOST an IPv4 address or a host name, BAUD in
    [1, MAX_BAUD]. ConfigError naming `key` otherwise."""
    scheme, sep, rest = url.partition("://")
    if not sep or f"{scheme}://" not in URL_SCHEMES:
        raise ConfigError(
            key, f"expected a URL starting with one of {', '.join(URL_SCHEMES)}, got {shown(url)}"
        )
    if scheme in ("serial", "serial_flowcontrol"):
        device, _, baud_text = rest.rpartition(":")
        form = f"expected {scheme}:///dev/NAME:BAUD"
        if len(device) < 2 or not device.startswith("/") or not device.isprintable():
            raise ConfigError(key, f"{form} (a device path), got {shown(url)}")
        if any(c.isspace() for c in device):
            raise ConfigError(key, f"{form} (a device path without spaces), got {shown(url)}")
        baud = _digits(baud_text, 8)
        if baud is None or not 0 < baud <= MAX_BAUD:
            raise ConfigError(
                key, f"{form} with BAUD a number in [1, {MAX_BAUD}], got {shown(url)}"
            )
        return VehicleUrl(scheme, device=device, baud=baud)
    form = f"expected {scheme}://HOST:PORT"
    host, colon, port_text = rest.rpartition(":")
    port = _digits(port_text, 5)
    if not colon or port is None or not 0 < port <= 65535:
        raise ConfigError(key, f"{form} with PORT in [1, 65535], got {shown(url)}")
    parsed = VehicleUrl(scheme, host=host, port=port)
    if not host and not parsed.listens:
        raise ConfigError(key, f"{form}: {scheme}:// needs the vehicle's address as HOST")
    if host == "0.0.0.0" and not parsed.listens:
        raise ConfigError(
            key,
            f"{form}: 0.0.0.0 is no address to send to (it means every interface of this "
            f"computer); udpin:// listens, {scheme}:// needs the vehicle's address",
        )
    why = _host_error(host) if host else None
    if why is not None:
        raise ConfigError(key, f"{form}: HOST {shown(host)} is {why}")
    return parsed


def parse_bind(text: str, key: str) -> tuple[str, int]:
    """A server address "[HOST:]PORT" (`live.foxglove`, `live.serve`) as (host, port); HOST
    defaults to 127.0.0.1 (this computer only) and is an IPv4 address or a host name, PORT is in
    [1, 65535]. ConfigError naming `key` otherwise."""
    host, colon, port_text = text.rpartition(":")
    port = _digits(port_text, 5)
    if port is None or not 0 < port <= 65535:
        raise ConfigError(key, f"expected [HOST:]PORT with PORT in [1, 65535], got {shown(text)}")
    host = host if colon else "127.0.0.1"
    why = _host_error(host) if host else "empty"
    if why is not None:
        raise ConfigError(key, f"expected [HOST:]PORT: HOST {shown(host)} is {why}")
    return host, port


def is_loopback(host: str) -> bool:
    """Whether `host` names this computer only (localhost, 127.0.0.0/8)."""
    return _loopback(host)


def _loopback(host: str) -> bool:
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        return False


def vehicle_url_warnings(url: str) -> list[str]:
    """What is unsafe about a valid `vehicle.url`: listening on every interface, or a link that
    leaves this computer (MAVLink is not authenticated); one line each, naming the key."""
    u = parse_vehicle_url(url)
    if u.device:
        return []  # a cable or a radio: point-to-point
    if u.listens and u.host in ("", "0.0.0.0"):
        return [
            f"vehicle.url {shown(url)} listens on every network interface: anyone on any "
            "network of this computer can send MAVLink to the GCS, and MAVLink is not "
            "authenticated; listen on one interface's address; see README, Security"
        ]
    if _loopback(u.host):
        return []
    what = "listens on a network interface" if u.listens else "reaches a vehicle over the network"
    return [
        f"vehicle.url {shown(url)} {what} ({shown(u.host)}): MAVLink is not authenticated "
        "beyond this computer; see README, Security"
    ]


def config_warnings(cfg: Config) -> list[str]:
    """What a valid configuration accepts but should not be left as it is (one line each, the
    key first): the callers print them (`gcs config show`, `gcs fly`)."""
    out = vehicle_url_warnings(cfg.vehicle.url)
    if cfg.vehicle.origin[2] != 0.0:
        out.append(
            f"vehicle.origin: altitude {cfg.vehicle.origin[2]:g} m: PX4 without GPS moves its "
            "height by the origin's altitude (the position gap check then refuses to arm); "
            "keep it 0"
        )
    return out


def _wildcard(chunk: str) -> bool:
    """Whether a key-expression chunk matches any chunk (`*`, `**`, `$*`, `$*$*`...)."""
    return chunk in ("*", "**") or chunk.replace("$*", "") == ""


def check_mocap_key(key: str) -> None:
    """ConfigError naming mocap.key unless it is a Zenoh key expression with a literal chunk:
    chunks between single slashes, `*` and `**` whole chunks, `$*` inside one, no `#` or `?`;
    a key made only of wildcards (`*`, `**`, `$*`, `*/**`) would subscribe to everything."""
    name, like = "mocap.key", "expected a Zenoh key like 'mocap/vehicle/pose'"
    if key.startswith("/") or key.endswith("/") or any(c.isspace() for c in key):
        raise ConfigError(name, f"{like}: {shown(key)}")
    if "#" in key or "?" in key:
        raise ConfigError(name, f"{like} ('#' and '?' are reserved by Zenoh): {shown(key)}")
    chunks = key.split("/")
    for chunk in chunks:
        rest = chunk.replace("$*", "")
        if not chunk or (chunk not in ("*", "**") and ("*" in rest or "$" in rest)):
            raise ConfigError(
                name,
                f"{like} (no empty chunk; '*' and '**' are whole chunks, '$*' the wildcard "
                f"inside one): {shown(key)}",
            )
    if all(_wildcard(chunk) for chunk in chunks):
        raise ConfigError(
            name,
            f"{shown(key)} is only wildcards: it would subscribe to every key on the Zenoh "
            "network; name the pose's key, e.g. 'vrpn_mocap/cf1/pose'",
        )
