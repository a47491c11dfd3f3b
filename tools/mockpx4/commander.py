"""PX4-like commander and navigator: arming, modes, takeoff/land/hold/RTL, offboard, failsafes.

Pure decision logic on simulated time: it reads the vehicle state and the position estimate,
drives the plant (``arm``/``disarm``/``kill``) and returns the position/velocity target the
controller core should follow, expressed in the estimate's frame (NED [m, m/s, m/s^2], yaw [rad]).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .modes import FlightMode

log = logging.getLogger("mockpx4.commander")

# MAV_RESULT values.
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4

# MAV_LANDED_STATE values.
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

# SET_POSITION_TARGET_*.type_mask bits (set = ignore the field).
MASK_X, MASK_Y, MASK_Z = 1, 2, 4
MASK_VX, MASK_VY, MASK_VZ = 8, 16, 32
MASK_AX, MASK_AY, MASK_AZ = 64, 128, 256
MASK_FORCE = 512
MASK_YAW = 1024
MASK_YAW_RATE = 2048

SEVERITY_CRITICAL = 2  # MAV_SEVERITY_CRITICAL
TAKEOFF_BRAKE_ACC = 1.0  # m/s^2, deceleration at the end of the takeoff climb


@dataclass(frozen=True)
class CommanderConfig:
    """Timings of the commander [s]."""

    offboard_stream_min_s: float = 0.75  # setpoints must stream this long before OFFBOARD
    stream_gap_s: float = 0.5  # a longer gap restarts the stream
    failsafe_hold_s: float = 2.0  # Hold this long after offboard loss, then Land
    land_disarm_s: float = 1.0  # on the ground this long in Land -> auto-disarm
    preflight_disarm_s: float = 10.0  # armed on the ground without taking off -> disarm
    takeoff_tolerance_m: float = 0.05  # takeoff done within this of the takeoff altitude
    rtl_radius_m: float = 0.2  # RTL: land once this close to home horizontally

    @classmethod
    def from_dict(cls, d: dict) -> CommanderConfig:
        """From the ``[commander]`` TOML table; ValueError names an unknown or bad key."""
        known = cls.__dataclass_fields__
        out = {}
        for key, value in d.items():
            if key not in known:
                raise ValueError(f"[commander]: unknown key {key!r} (known: {', '.join(known)})")
            if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
                raise ValueError(f"[commander].{key} must be a number >= 0, got {value!r}")
            out[key] = float(value)
        return cls(**out)


@dataclass
class Setpoint:
    """One offboard setpoint (NED); None = not commanded."""

    t: float
    pos: np.ndarray | None
    vel: np.ndarray | None
    acc: np.ndarray | None
    yaw: float | None


@dataclass
class Target:
    """What the controller core follows (estimate frame); NaN entries are not commanded."""

    pos: np.ndarray | None = None
    vel: np.ndarray | None = None
    acc: np.ndarray | None = None
    yaw: float | None = None


def parse_setpoint(t: float, msg) -> Setpoint | None:
    """Setpoint of a SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED), None when it sets nothing.

    PX4 type masks: position 0x9F8, position+velocity 0x9C0 (+acceleration 0x8C0 / 0xC00),
    velocity 0x9C7. NaN fields count as not set.
    """
    m = int(msg.type_mask)
    if m & MASK_FORCE:
        return None

    def vec(bits: tuple[int, int, int], vals: tuple[float, float, float]) -> np.ndarray | None:
        v = np.array([val if not m & b else math.nan for b, val in zip(bits, vals, strict=True)])
        return v if np.any(np.isfinite(v)) else None

    pos = vec((MASK_X, MASK_Y, MASK_Z), (msg.x, msg.y, msg.z))
    vel = vec((MASK_VX, MASK_VY, MASK_VZ), (msg.vx, msg.vy, msg.vz))
    acc = vec((MASK_AX, MASK_AY, MASK_AZ), (msg.afx, msg.afy, msg.afz))
    yaw = None if m & MASK_YAW or not math.isfinite(msg.yaw) else float(msg.yaw)
    if pos is None and vel is None and acc is None:
        return None
    return Setpoint(t, pos, vel, acc, yaw)


def yaw_of(q: np.ndarray) -> float:
    """Yaw [rad] of a NED->FRD quaternion (w, x, y, z)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass
class _Latch:
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0


class Commander:
    """Mode state machine of a PX4 multicopter (see module docstring).

    ``plant`` offers ``arm()``, ``disarm()``, ``kill()``; ``params`` is the live PX4 parameter
    mapping (MIS_TAKEOFF_ALT, MPC_TKO_SPEED, MPC_LAND_SPEED, COM_OF_LOSS_T, EKF2_EV_CTRL).
    """

    def __init__(self, plant, params, config: CommanderConfig | None = None) -> None:
        self.plant = plant
        self.params = params
        self.cfg = config or CommanderConfig()
        self.mode = FlightMode.HOLD
        self.armed = False
        self.home = np.zeros(3)
        self.home_yaw = 0.0
        self.hover_offset = np.zeros(3)
        self.deny_offboard = False
        self.setpoint: Setpoint | None = None
        self.notices: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) for STATUSTEXT
        self._stream_start: float | None = None
        self._latch = _Latch()
        self._mode_since = 0.0
        self._armed_since = 0.0
        self._ground_since: float | None = None
        self._took_off = False
        self._failsafe: str | None = None
        self._t = 0.0
        self._dt = 0.0
        self._ramp_z = 0.0
        self._ramp_done: float | None = None
        self._on_ground = True
        self._pos = np.zeros(3)
        self._yaw = 0.0

    # --- helpers -------------------------------------------------------------------------
    def _param(self, name: str, default: float) -> float:
        try:
            return float(self.params[name])
        except KeyError:
            return default

    def _notice(self, severity: int, text: str) -> None:
        self.notices.append((severity, text))

    def _set_mode(self, mode: FlightMode, why: str) -> None:
        if mode != self.mode:
            log.info("t=%.3f mode %s -> %s (%s)", self._t, self.mode.name, mode.name, why)
            if why.startswith("failsafe"):
                self._notice(SEVERITY_CRITICAL, f"Failsafe: {why[10:]}, {mode.name}")
        self.mode = mode
        self._mode_since = self._t
        self._latch = _Latch(self._pos.copy(), self._yaw)
        if mode == FlightMode.TAKEOFF:
            self._ramp_z = float(self._pos[2])
            self._ramp_done = None
        if mode != FlightMode.HOLD:
            self._failsafe = None

    def _disarm(self, why: str) -> None:
        if self.armed:
            log.info("t=%.3f disarmed (%s)", self._t, why)
        self.armed = False
        self._took_off = False
        self._ground_since = None
        self.plant.disarm()

    @property
    def in_air(self) -> bool:
        """Armed and off the ground."""
        return self.armed and not self._on_ground

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if not self.armed:
            return LANDED_ON_GROUND
        if self.mode == FlightMode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode == FlightMode.LAND and not self._on_ground:
            return LANDED_LANDING
        return LANDED_ON_GROUND if self._on_ground else LANDED_IN_AIR

    def stream_age(self, t: float) -> float:
        """How long offboard setpoints have been streaming without a gap [s] (0 if not)."""
        if self._stream_start is None or self.setpoint is None:
            return 0.0
        if t - self.setpoint.t > self.cfg.stream_gap_s:
            return 0.0
        return t - self._stream_start

    # --- inputs --------------------------------------------------------------------------
    def on_setpoint(self, sp: Setpoint) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED arrived."""
        if self.setpoint is None or sp.t - self.setpoint.t > self.cfg.stream_gap_s:
            self._stream_start = sp.t
        self.setpoint = sp

    def cmd_arm(self, arm: bool, force: bool, position_ok: bool) -> tuple[int, str]:
        """MAV_CMD_COMPONENT_ARM_DISARM."""
        if arm:
            if self.armed:
                return ACCEPTED, "already armed"
            if not position_ok:
                self._notice(SEVERITY_CRITICAL, "Arming denied: no local position")
                return DENIED, "arming denied: no valid local position"
            if self.mode == FlightMode.OFFBOARD and self.stream_age(self._t) <= 0.0:
                return DENIED, "arming denied: offboard without setpoints"
            self.armed = True
            self._armed_since = self._t
            self._took_off = False
            self._ground_since = None
            self.home = self._pos.copy()
            self.home_yaw = self._yaw
            self.plant.arm()
            self._latch = _Latch(self._pos.copy(), self._yaw)
            return ACCEPTED, "armed"
        if force:
            self.armed = False
            self._took_off = False
            self.plant.kill()
            return ACCEPTED, "force disarm (kill)"
        if not self.armed:
            return ACCEPTED, "already disarmed"
        if not self._on_ground:
            return DENIED, "disarm denied: in air"
        self._disarm("command")
        return ACCEPTED, "disarmed"

    def cmd_kill(self) -> tuple[int, str]:
        """Flight termination."""
        self.armed = False
        self._took_off = False
        self.plant.kill()
        return ACCEPTED, "killed"

    def cmd_takeoff(self) -> tuple[int, str]:
        """MAV_CMD_NAV_TAKEOFF (altitude from MIS_TAKEOFF_ALT)."""
        if not self.armed:
            return DENIED, "takeoff denied: disarmed"
        self._set_mode(FlightMode.TAKEOFF, "takeoff command")
        return ACCEPTED, "takeoff"

    def cmd_land(self) -> tuple[int, str]:
        """MAV_CMD_NAV_LAND."""
        self._set_mode(FlightMode.LAND, "land command")
        return ACCEPTED, "land"

    def cmd_rtl(self) -> tuple[int, str]:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        if not self.in_air:
            return DENIED, "RTL denied: not flying"
        self._set_mode(FlightMode.RTL, "RTL command")
        return ACCEPTED, "rtl"

    def cmd_set_mode(self, mode: FlightMode | None) -> tuple[int, str]:
        """MAV_CMD_DO_SET_MODE to one of the flown modes."""
        if mode is None:
            return UNSUPPORTED, "mode not supported"
        if mode == FlightMode.OFFBOARD:
            if self.deny_offboard:
                return DENIED, "offboard denied (fault deny_offboard)"
            age = self.stream_age(self._t)
            if age < self.cfg.offboard_stream_min_s:
                return DENIED, f"offboard denied: setpoints streamed for {age:.2f} s only"
        if mode == FlightMode.TAKEOFF:
            return self.cmd_takeoff()
        if mode == FlightMode.RTL:
            return self.cmd_rtl()
        self._set_mode(mode, "DO_SET_MODE")
        return ACCEPTED, f"mode {mode.name}"

    # --- the periodic update -------------------------------------------------------------
    def update(
        self,
        t: float,
        pos: np.ndarray,
        vel: np.ndarray,
        q: np.ndarray,
        on_ground: bool,
        vision_required: bool,
        vision_fresh: bool,
    ) -> Target | None:
        """Advance to simulated time ``t`` [s] with the estimate ``pos``/``vel`` (NED).

        Returns the controller target, or None when disarmed.
        """
        self._dt = min(max(t - self._t, 0.0), 0.1)
        self._t = t
        self._pos = np.asarray(pos, float)
        self._yaw = yaw_of(q)
        self._on_ground = on_ground
        if not on_ground and self.armed:
            self._took_off = True
        self._failsafes(t, vision_required, vision_fresh)
        if not self.armed:
            return None
        self._auto_disarm(t, on_ground)
        if not self.armed:
            return None
        return self._target(t)

    def _failsafes(self, t: float, vision_required: bool, vision_fresh: bool) -> None:
        if self.in_air and vision_required and not vision_fresh and self._failsafe != "vision":
            self._set_mode(FlightMode.LAND, "failsafe: vision position lost")
            self._failsafe = "vision"
        if self.mode == FlightMode.OFFBOARD:
            loss_t = self._param("COM_OF_LOSS_T", 1.0)
            if self.setpoint is None or t - self.setpoint.t > loss_t:
                self._set_mode(FlightMode.HOLD, f"failsafe: no offboard setpoint for {loss_t} s")
                self._failsafe = "offboard"
        if (
            self.mode == FlightMode.HOLD
            and self._failsafe == "offboard"
            and t - self._mode_since >= self.cfg.failsafe_hold_s
        ):
            self._set_mode(FlightMode.LAND, "failsafe: offboard lost, landing")
            self._failsafe = "offboard-land"

    def _auto_disarm(self, t: float, on_ground: bool) -> None:
        if not on_ground:
            self._ground_since = None
            return
        if self._took_off:  # as PX4: COM_DISARM_LAND after a flight, COM_DISARM_PRFLT before one
            self._ground_since = t if self._ground_since is None else self._ground_since
            if t - self._ground_since >= self.cfg.land_disarm_s:
                self._disarm("landed")
        elif (
            self.mode not in (FlightMode.TAKEOFF, FlightMode.OFFBOARD)
            and t - self._armed_since > self.cfg.preflight_disarm_s
        ):
            self._disarm(f"no takeoff within {self.cfg.preflight_disarm_s:g} s")

    def _target(self, t: float) -> Target:
        latch = self._latch
        if self.mode in (FlightMode.HOLD, FlightMode.POSCTL):
            pos = latch.pos + (self.hover_offset if self._took_off else 0.0)
            return Target(pos=pos, vel=np.zeros(3), yaw=latch.yaw)
        if self.mode == FlightMode.TAKEOFF:
            alt = self._param("MIS_TAKEOFF_ALT", 2.5)
            speed = max(self._param("MPC_TKO_SPEED", 1.5), 0.1)
            z_goal = self.home[2] - alt
            # Climb at MPC_TKO_SPEED, braking at TAKEOFF_BRAKE_ACC so as not to overshoot.
            rem = max(self._ramp_z - z_goal, 0.0)
            vz = min(speed, math.sqrt(2.0 * TAKEOFF_BRAKE_ACC * rem))
            self._ramp_z = max(self._ramp_z - vz * self._dt, z_goal)
            if self._ramp_z <= z_goal and self._ramp_done is None:
                self._ramp_done = t
            close = abs(self._pos[2] - z_goal) <= self.cfg.takeoff_tolerance_m
            if self._ramp_done is not None and (close or t > self._ramp_done + 3.0):
                self._set_mode(FlightMode.HOLD, "takeoff altitude reached")
                self._latch.pos = np.array([latch.pos[0], latch.pos[1], z_goal])
                self._took_off = True
                return self._target(t)
            return Target(
                pos=np.array([latch.pos[0], latch.pos[1], self._ramp_z]),
                vel=np.array([0.0, 0.0, -vz]),
                yaw=latch.yaw,
            )
        if self.mode == FlightMode.LAND:
            speed = self._param("MPC_LAND_SPEED", 0.7)
            if self._failsafe == "vision":  # no position: descend holding zero velocity
                return Target(vel=np.array([0.0, 0.0, speed]), yaw=latch.yaw)
            return Target(
                pos=np.array([latch.pos[0], latch.pos[1], math.nan]),
                vel=np.array([0.0, 0.0, speed]),
                yaw=latch.yaw,
            )
        if self.mode == FlightMode.RTL:
            d = self.home[:2] - self._pos[:2]
            dist = float(np.hypot(*d))
            if dist <= self.cfg.rtl_radius_m:
                self._set_mode(FlightMode.LAND, "RTL: home reached")
                return self._target(t)
            speed = min(self._param("MPC_XY_CRUISE", 5.0), 2.0)
            step = min(speed * 0.5, dist)
            goal = np.array([*(self._pos[:2] + d / dist * step), latch.pos[2]])
            return Target(pos=goal, yaw=latch.yaw)
        sp = self.setpoint  # OFFBOARD
        if sp is None:
            return Target(pos=latch.pos, vel=np.zeros(3), yaw=latch.yaw)
        return Target(pos=sp.pos, vel=sp.vel, acc=sp.acc, yaw=sp.yaw)
