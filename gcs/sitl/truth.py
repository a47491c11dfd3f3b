"""PX4 SITL's ground truth as the pose a motion capture system would give (pure, no I/O).

SIH (`src/modules/simulation/simulator_sih/sih.cpp`) publishes its true state; PX4 sends it as
HIL_STATE_QUATERNION (`src/modules/mavlink/streams/HIL_STATE_QUATERNION.hpp`): ``lat``,
``lon`` [1e-7 deg, truncated to integers: about 1.1 cm steps], ``alt`` [mm above MSL] and
``attitude_quaternion`` (w, x, y, z) rotating body FRD into NED. `Truth` turns that into a lab
pose: position NED [m] relative to a reference point, with PX4's own azimuthal equidistant
projection (`src/lib/geo/geo.cpp`, ``MapProjection::project``, Earth radius 6371000 m), then
into the frame the mocap payload is configured in (``[mocap] frame``: "ned" as is, "enu"
world ENU / body FLU, which `gcs.mocap.formats.enu_to_ned` turns back into NED/FRD exactly).

`Impairment` degrades the poses the way a real mocap system does: Gaussian noise on position
[m, 1 sigma per axis] and attitude [deg, 1 sigma per axis, a small rotation], a fixed latency
[s] and dropouts (independent per sample, or bursts), seeded.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from gcs.mocap.formats import qmul

__all__ = ["EARTH_RADIUS_M", "Impairment", "Pose", "Truth", "ned_to_enu", "project"]

EARTH_RADIUS_M = 6371000.0
"""CONSTANTS_RADIUS_OF_EARTH of PX4's `src/lib/geo/geo.h` [m]."""
_S = math.sqrt(0.5)


@dataclass(frozen=True, slots=True)
class Pose:
    """A pose as published: ``t`` the arrival time [s, the publisher's monotonic clock],
    ``pos`` (3,) [m] and ``q`` (4,) w x y z world <- body, both in the published frame."""

    t: float
    pos: tuple[float, float, float]
    q: tuple[float, float, float, float]


def project(lat_deg: float, lon_deg: float, ref_lat_deg: float, ref_lon_deg: float):
    """(north, east) [m] of (lat, lon) from the reference, PX4's ``MapProjection::project``
    (`src/lib/geo/geo.cpp`: azimuthal equidistant on a sphere of EARTH_RADIUS_M)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    ref_lat, ref_lon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    ref_sin, ref_cos = math.sin(ref_lat), math.cos(ref_lat)
    cos_d_lon = math.cos(lon - ref_lon)
    arg = min(1.0, max(-1.0, ref_sin * sin_lat + ref_cos * cos_lat * cos_d_lon))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 0.0 else 1.0
    x = k * (ref_cos * sin_lat - ref_sin * cos_lat * cos_d_lon) * EARTH_RADIUS_M
    y = k * cos_lat * math.sin(lon - ref_lon) * EARTH_RADIUS_M
    return x, y


def _canonical(q) -> tuple[float, float, float, float]:
    """``q`` normalised with w >= 0 (the same rotation)."""
    n = math.sqrt(sum(v * v for v in q)) or 1.0
    s = 1.0 / n if q[0] >= 0.0 else -1.0 / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def ned_to_enu(pos, q):
    """World NED / body FRD -> world ENU / body FLU, the inverse of
    `gcs.mocap.formats.enu_to_ned`: ``p_enu = (e, n, -d)``,
    ``q_enu_flu = (0, -s, -s, 0) * q_ned_frd * (0, -1, 0, 0)`` (s = sqrt(1/2))."""
    n, e, d = pos
    q_enu = qmul(qmul((0.0, -_S, -_S, 0.0), q), (0.0, -1.0, 0.0, 0.0))
    return (float(e), float(n), -float(d)), _canonical(q_enu)


@dataclass
class Truth:
    """HIL_STATE_QUATERNION -> the lab pose in ``frame`` ("ned" or "enu").

    The reference point (lat, lon [deg], alt [m]) is given, or taken from the first sample
    (the vehicle starts at the lab's origin, as SIH starts at SIH_LOC_LAT0/LON0/H0).
    """

    frame: str = "ned"
    ref: tuple[float, float, float] | None = None  # lat [deg], lon [deg], alt [m MSL]

    def __post_init__(self) -> None:
        if self.frame not in ("ned", "enu"):
            raise ValueError(f"frame: expected 'ned' or 'enu', got {self.frame!r}")

    def ned(self, lat_e7: int, lon_e7: int, alt_mm: int, q_wxyz) -> tuple:
        """(pos NED [m], q NED <- FRD w x y z, canonical w >= 0) of one sample."""
        lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
        if self.ref is None:
            self.ref = (lat, lon, alt)
        n, e = project(lat, lon, self.ref[0], self.ref[1])
        return (n, e, -(alt - self.ref[2])), _canonical(tuple(float(v) for v in q_wxyz))

    def pose(self, t: float, lat_e7: int, lon_e7: int, alt_mm: int, q_wxyz) -> Pose:
        """The pose of one sample arrived at ``t`` [s] in the configured frame."""
        pos, q = self.ned(lat_e7, lon_e7, alt_mm, q_wxyz)
        if self.frame == "enu":
            pos, q = ned_to_enu(pos, q)
        return Pose(t, pos, q)


def _small_rotation(rng: np.random.Generator, std_rad: float) -> tuple:
    """A unit quaternion of a random rotation vector, each component N(0, std_rad)."""
    v = rng.normal(0.0, std_rad, 3)
    angle = float(np.linalg.norm(v))
    if angle == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(angle / 2.0) / angle
    return (math.cos(angle / 2.0), v[0] * s, v[1] * s, v[2] * s)


@dataclass
class Impairment:
    """Noise, latency and dropouts of a mocap stream, seeded (`seed`).

    ``noise_m`` [m] and ``noise_deg`` [deg]: 1 sigma per axis (the attitude error is a body
    rotation). ``delay_s`` [s]: each pose is released ``delay_s`` after it arrived (its stamp
    stays the arrival time). ``dropout``: probability that a sample is lost; ``burst``: mean
    length of a loss burst [samples] (1: independent losses; b > 1: a loss goes on with
    probability 1 - 1/b, bursts start so that the long-run loss rate stays ``dropout``).
    """

    noise_m: float = 0.0
    noise_deg: float = 0.0
    delay_s: float = 0.0
    dropout: float = 0.0
    burst: float = 1.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)
    _queue: collections.deque = field(init=False, repr=False)
    _lost: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (self.noise_m >= 0 and self.noise_deg >= 0 and self.delay_s >= 0):
            raise ValueError("noise_m, noise_deg and delay_s must be >= 0")
        if not 0.0 <= self.dropout < 1.0 or not self.burst >= 1.0:
            raise ValueError("dropout must be within [0, 1) and burst >= 1")
        self._rng = np.random.default_rng(self.seed)
        self._queue = collections.deque()

    def _drop(self) -> bool:
        if self.dropout <= 0.0:
            return False
        if self.burst <= 1.0:  # independent losses
            return bool(self._rng.random() < self.dropout)
        if self._lost:  # inside a burst: it goes on with probability 1 - 1/burst
            self._lost = bool(self._rng.random() < 1.0 - 1.0 / self.burst)
        else:  # a burst starts at the rate that keeps the long-run loss at `dropout`
            p = min(1.0, self.dropout / (self.burst * (1.0 - self.dropout)))
            self._lost = bool(self._rng.random() < p)
        return self._lost

    def _noisy(self, pose: Pose) -> Pose:
        pos, q = pose.pos, pose.q
        if self.noise_m > 0.0:
            dp = self._rng.normal(0.0, self.noise_m, 3)
            pos = (pos[0] + dp[0], pos[1] + dp[1], pos[2] + dp[2])
        if self.noise_deg > 0.0:
            q = _canonical(qmul(q, _small_rotation(self._rng, math.radians(self.noise_deg))))
        return Pose(pose.t, (float(pos[0]), float(pos[1]), float(pos[2])), q)

    def push(self, pose: Pose) -> None:
        """Take one pose (it arrived at ``pose.t``): dropped, or noised and queued."""
        if not self._drop():
            self._queue.append(self._noisy(pose))

    def pop_due(self, now: float) -> list[Pose]:
        """The queued poses to publish at ``now`` [s] (arrived at least ``delay_s`` ago)."""
        out = []
        while self._queue and self._queue[0].t + self.delay_s <= now:
            out.append(self._queue.popleft())
        return out

    def next_due(self) -> float | None:
        """When the oldest queued pose is due [s], None when none is queued."""
        return self._queue[0].t + self.delay_s if self._queue else None
