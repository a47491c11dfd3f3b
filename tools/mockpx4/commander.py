"""PX4-like commander and navigator: arming, the user's intended mode, the flown nav state,
takeoff/land/hold/RTL/descend, offboard, failsafes, land detection and auto-disarm.

Follows ``src/modules/commander/Commander.cpp`` (``handle_command``: ARM_DISARM, DO_SET_MODE,
NAV_TAKEOFF/LAND/RETURN_TO_LAUNCH answered TEMPORARILY_REJECTED when refused; ``arm``: the
health and arming checks of the current nav state; ``disarm``: "Disarming denied: not landed";
the vehicle boots with Hold as the intended mode), ``UserModeIntention::change`` (any mode
change is accepted while disarmed; armed, the mode must be able to run),
``Commander::printRejectMode`` (at most once a second), ``ModeUtil/mode_requirements.cpp`` via
``requirements.py``, ``failsafe/`` via ``failsafe.py``, the land detector and auto-disarm via
``landdetector.py``, and ``navigator/takeoff.cpp`` with ``mission_block.cpp``
``is_mission_item_reached`` (a multicopter's take-off is done once the altitude is within
NAV_MC_ALT_RAD of its target, half the take-off altitude when that is smaller; then Hold,
COM_TAKEOFF_ACT 0, whose ``loiter.cpp`` latches where the vehicle is, not the target: PX4 SITL
held a 0.70 m setpoint, 0.66 m true, after a 1.5 m take-off). Without a global position Hold
cannot run: main forces it and the failsafe takes over (Return, then Land); release/1.14's
``Commander.cpp`` asks for it unforced, is refused, and the vehicle loiters in Takeoff.

Termination by the failsafe (``failsafe/framework.cpp``: nothing else can run) cuts the motors
but leaves the vehicle armed ("Flight termination active", ``checks/systemCheck.cpp``) and the
land detector silent. Descend without a horizontal velocity is
``mc_pos_control/MulticopterPositionControl.cpp``'s "Failsafe: blind land".

Pure decision logic on simulated time: it reads the estimate (EKF frame, ``estimator.py``),
drives the plant (``arm``/``disarm``/``kill``) and returns the target for the controller in the
EKF frame (NED [m, m/s, m/s^2], yaw [rad]).

Arming refusals: each reason is queued in ``arm_events`` as (PX4's event name, text) for the
events protocol, and sent as STATUSTEXT "Preflight Fail: <text>" (CRITICAL) where the PX4 line
does (``requirements.refusal``, the one place the reasons are spelt).

Simplified navigator: straight-line RTL at the current altitude (no RTL_RETURN_ALT climb), Land
at MPC_LAND_SPEED from any height, manual modes (with RC) hold still as with centred sticks.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .events import CommanderEvents
from .failsafe import Action, Decision, Failsafe
from .landdetector import AutoDisarm, LandDetector
from .modes import FlightMode
from .requirements import (
    PREVENT_ARMING,
    Flags,
    arm_failure_keys,
    can_run,
    refusal,
    reject_text,
    requirements,
    run_failures,
)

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
SEVERITY_WARNING = 4  # MAV_SEVERITY_WARNING (PX4_WARN)
SEVERITY_INFO = 6  # MAV_SEVERITY_INFO
TAKEOFF_BRAKE_ACC = 1.0  # m/s^2, deceleration at the end of the takeoff climb
RTL_RADIUS_M = 0.2  # RTL: land once this close to home horizontally
REJECT_PRINT_S = 1.0  # printRejectMode rate limit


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
    """What the controller core follows (EKF frame); NaN entries are not commanded."""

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


@dataclass
class _Latch:
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0


@dataclass(frozen=True)
class Links:
    """The links the commander sees this tick: RC present, GCS heartbeats recent."""

    rc: bool = False
    gcs: bool = True


class Commander:
    """Mode state machine of a PX4 multicopter (see module docstring).

    ``plant`` offers ``arm()``, ``disarm()``, ``kill()``; ``params`` maps PX4 parameter names to
    the values the flight stack uses (MIS_TAKEOFF_ALT, MPC_TKO_SPEED, MPC_LAND_SPEED, COM_*,
    NAV_*, LNDMC_*).
    """

    def __init__(self, plant, params, px4: str = "1.14") -> None:
        self.plant = plant
        self.params = params
        self.px4 = px4  # the PX4 line followed: "1.14" or "1.17"
        self.arm_events: list[tuple[str, str]] = []  # (event name, text) of arming refusals
        self.events = CommanderEvents(self)  # sent as PX4 events by the link (events.py)
        self.est_checks: list[str] = []  # failing estimator checks (ARM_REASONS keys)
        self.mag_calibrated = True  # the mock's magnetometer, as SIH's, is calibrated
        self.user_mode = FlightMode.HOLD  # PX4 boots with Hold as the intended mode
        self.mode = FlightMode.HOLD  # the nav state flown
        self.armed = False
        self.home = np.zeros(3)
        self.home_yaw = 0.0
        self.home_set = False
        self.origin_set = False
        self.origin = (math.nan, math.nan, math.nan)  # EKF origin: lat, lon [deg], alt [m]
        self.hover_offset = np.zeros(3)
        self.deny_offboard = False
        self.setpoint: Setpoint | None = None
        self.notices: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) for STATUSTEXT
        self.failsafe = Failsafe()
        self.decision = Decision(self.mode, Action.NONE, Action.NONE, "")
        self.land = LandDetector()
        self.auto_disarm = AutoDisarm()
        self.flags = Flags()
        self.links = Links()
        self._latch = _Latch()
        self._t = 0.0
        self._dt = 0.0
        self._ramp_z = 0.0
        self._ramp_done: float | None = None
        self._takeoff_z0: float | None = None
        self._takeoff_over = False  # 1.14: take-off done, Hold refused, loitering in Takeoff
        self._pos = np.zeros(3)
        self._vel = np.zeros(3)
        self._yaw = 0.0
        self._touching = True
        self._last_reject = -math.inf
        self._in_failsafe = False
        self._fs_shown: tuple[Action, Action] | None = None
        self._blind = False
        self._after_disarm = FlightMode.HOLD  # UserModeIntention::_nav_state_after_disarming

    # --- helpers -------------------------------------------------------------------------
    def _param(self, name: str, default: float) -> float:
        v = self.params.get(name)
        return default if v is None else float(v)

    def _notice(self, severity: int, text: str) -> None:
        self.notices.append((severity, text))

    def _fly(self, mode: FlightMode, why: str) -> None:
        """Start flying nav state ``mode`` (latches position and heading)."""
        if mode == self.mode:
            return
        log.info("t=%.3f nav state %s -> %s (%s)", self._t, self.mode.name, mode.name, why)
        self.mode = mode
        self._latch = _Latch(self._pos.copy(), self._yaw)
        if mode == FlightMode.TAKEOFF:
            self._start_takeoff()

    def _start_takeoff(self) -> None:
        self._ramp_z = float(self._pos[2])
        self._takeoff_z0 = float(self._pos[2])
        self._ramp_done = None
        self._takeoff_over = False

    def _disarm(self, why: str, kill: bool = False) -> None:
        if self.armed:
            log.info("t=%.3f disarmed (%s)", self._t, why)
            self._notice(SEVERITY_INFO, f"Disarmed by {why}")
        self.armed = False
        if kill:
            self.plant.kill()
        else:
            self.plant.disarm()
        self._on_disarm()

    def _on_disarm(self) -> None:
        """UserModeIntention::onDisarm: back to the last intended mode that allows arming
        (not Takeoff, as in v1.16)."""
        self.user_mode = self._after_disarm
        self.failsafe.update(0.0, False, self.user_mode, self.flags, self.params)
        self._fly(self.user_mode, "disarmed")

    @property
    def in_failsafe(self) -> bool:
        """A failsafe action (beyond a warning) is in effect."""
        return self._in_failsafe

    @property
    def in_air(self) -> bool:
        """Armed and not landed (land detector)."""
        return self.armed and not self.land.landed

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE as PX4's EXTENDED_SYS_STATE stream sets it."""
        if not self.armed or self.land.landed:
            return LANDED_ON_GROUND
        if self.mode == FlightMode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode in (FlightMode.LAND, FlightMode.DESCEND):
            return LANDED_LANDING
        return LANDED_IN_AIR

    def offboard_signal(self, t: float, local_position: bool) -> bool:
        """offboardCheck.cpp: a setpoint within COM_OF_LOSS_T, and a local position when it
        commands a position or velocity."""
        sp = self.setpoint
        if sp is None or t - sp.t > self._param("COM_OF_LOSS_T", 1.0):
            return False
        return local_position or (sp.pos is None and sp.vel is None)

    def _change_mode(self, mode: FlightMode, why: str) -> bool:
        """UserModeIntention::change: always while disarmed, else only if ``mode`` can run."""
        if self.armed and not can_run(mode, self.flags):
            if self._t - self._last_reject > REJECT_PRINT_S:
                self._notice(SEVERITY_CRITICAL, reject_text(mode))
                self.events.mode_rejected(mode)
                self._last_reject = self._t
            log.info("t=%.3f mode %s rejected (%s)", self._t, mode.name, why)
            return False
        if mode != self.user_mode:
            log.info(
                "t=%.3f intended mode %s -> %s (%s)", self._t, self.user_mode.name, mode.name, why
            )
        self.user_mode = mode
        if PREVENT_ARMING not in requirements(mode, self.px4) and mode != FlightMode.TAKEOFF:
            self._after_disarm = mode
        self.failsafe.user_mode_changed()
        self._decide(0.0)
        return True

    def can_arm_now(self) -> bool:
        """SYS_STATUS PREARM_CHECK: the current nav state can arm (armed: can still run)."""
        if self.armed:
            return not run_failures(self.mode, self.flags)
        return not self.arm_failure_keys()

    def arm_failure_keys(self) -> list[str]:
        """Why arming is refused now (``requirements.ARM_REASONS`` keys): the intended mode's
        requirements, the links, the estimator (estimatorCheck.cpp) and the magnetometer
        (magnetometerCheck.cpp: runs unless SYS_HAS_MAG = 0, whatever EKF2_MAG_TYPE says)."""
        keys = arm_failure_keys(self.user_mode, self.flags) + list(self.est_checks)
        if self._param("SYS_HAS_MAG", 1) != 0 and not self.mag_calibrated:
            keys.append("mag")
        return keys

    # --- inputs --------------------------------------------------------------------------
    def set_origin(self, lat: float, lon: float, alt: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN (EKF2 takes it while it does not fuse GNSS): lat, lon [deg],
        alt AMSL [m]; False when not finite or out of range."""
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
            return False
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            return False
        self.origin = (float(lat), float(lon), float(alt))
        self.origin_set = True  # taken (the height moves by it), but see global_origin
        log.info("t=%.3f New NED origin (LLA): %.10f, %.10f, %.3f", self._t, lat, lon, alt)
        return True

    @property
    def global_origin(self) -> bool:
        """The EKF has a global origin, so a global position: release/1.14 marks its origin
        valid only from GNSS (`ekf2/EKF/gps_checks.cpp` sets _NED_origin_initialised;
        setEkfGlobalOrigin in `ekf_helper.cpp` does not), so without GPS it never has one
        (measured on PX4 SITL: "New NED origin" printed, then "No valid global position
        estimate" for ever); later lines take SET_GPS_GLOBAL_ORIGIN as the origin."""
        return self.origin_set and self.px4 != "1.14"

    def on_setpoint(self, sp: Setpoint) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED arrived."""
        self.setpoint = sp

    def cmd_arm(self, arm: bool, force: bool) -> tuple[int, str]:
        """MAV_CMD_COMPONENT_ARM_DISARM (Commander::arm / disarm). An external force-arm
        still runs the checks, as in PX4; force-disarm (21196) works in the air."""
        if arm:
            if self.armed:
                return ACCEPTED, "already armed"
            keys = self.arm_failure_keys()
            if self.user_mode == FlightMode.OFFBOARD and self.deny_offboard:
                keys.append("offboard_signal")
            if keys:
                failures = []
                for key in keys:
                    event, text, shown = refusal(key, self.px4)
                    failures.append(text)
                    self.arm_events.append((event, text))
                    if shown is not None:
                        self._notice(SEVERITY_CRITICAL, shown)
                return TEMPORARILY_REJECTED, "arming denied: " + "; ".join(failures)
            self.armed = True
            self.auto_disarm.on_arm(self._t)
            self.land.landed = True
            if self._param("COM_HOME_EN", 1) > 0:
                self.home, self.home_yaw, self.home_set = self._pos.copy(), self._yaw, True
            self.plant.arm()
            self._latch = _Latch(self._pos.copy(), self._yaw)
            if self.mode == FlightMode.TAKEOFF:
                self._start_takeoff()
            self._notice(SEVERITY_INFO, "Armed by external command")
            return ACCEPTED, "armed"
        if not self.armed:
            return ACCEPTED, "already disarmed"
        if force:
            self._disarm("external command", kill=True)
            return ACCEPTED, "force disarm (kill)"
        if not self.land.landed:
            self._notice(SEVERITY_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED, "disarm denied: not landed"
        self._disarm("external command")
        return ACCEPTED, "disarmed"

    def cmd_kill(self) -> tuple[int, str]:
        """MAV_CMD_DO_FLIGHTTERMINATION p1 > 0.5: denied when disarmed, else Termination."""
        if not self.armed:
            return DENIED, "termination denied: disarmed"
        self.user_mode = FlightMode.TERMINATION
        self.armed = False
        self.plant.kill()
        self._fly(FlightMode.TERMINATION, "flight termination")
        return ACCEPTED, "terminated"

    def cmd_takeoff(self) -> tuple[int, str]:
        """MAV_CMD_NAV_TAKEOFF (altitude from MIS_TAKEOFF_ALT)."""
        if self._change_mode(FlightMode.TAKEOFF, "takeoff command"):
            return ACCEPTED, "takeoff"
        return TEMPORARILY_REJECTED, "takeoff rejected: " + reject_text(FlightMode.TAKEOFF)

    def cmd_land(self) -> tuple[int, str]:
        """MAV_CMD_NAV_LAND."""
        if self._change_mode(FlightMode.LAND, "land command"):
            self._notice(SEVERITY_INFO, "Landing at current position")
            return ACCEPTED, "land"
        return TEMPORARILY_REJECTED, "land rejected: " + reject_text(FlightMode.LAND)

    def cmd_rtl(self) -> tuple[int, str]:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        if self._change_mode(FlightMode.RTL, "RTL command"):
            self._notice(SEVERITY_INFO, "Returning to launch")
            return ACCEPTED, "rtl"
        return TEMPORARILY_REJECTED, "RTL rejected: " + reject_text(FlightMode.RTL)

    def cmd_set_mode(self, mode: FlightMode | None) -> tuple[int, str]:
        """MAV_CMD_DO_SET_MODE (None: a mode PX4 does not have, accepted without change)."""
        if mode is None:
            return ACCEPTED, "no such mode: unchanged"
        if mode == FlightMode.OFFBOARD and self.deny_offboard and self.armed:
            self._notice(SEVERITY_CRITICAL, reject_text(mode))
            return TEMPORARILY_REJECTED, "offboard rejected (fault deny_offboard)"
        if self._change_mode(mode, "DO_SET_MODE"):
            return ACCEPTED, f"mode {mode.name}"
        return TEMPORARILY_REJECTED, reject_text(mode)

    # --- the periodic update -------------------------------------------------------------
    def update(
        self,
        t: float,
        est,
        links: Links,
        touching: bool,
    ) -> Target | None:
        """Advance to simulated time ``t`` [s] with the estimate ``est`` (``estimator.Estimate``,
        EKF frame), the links and whether the vehicle rests on the ground with low thrust.

        Returns the controller target, or None when disarmed.
        """
        self._dt = min(max(t - self._t, 0.0), 0.1)
        self._t = t
        p = est.pos
        if math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2]):
            self._pos = p
        self._vel = np.asarray(est.vel, float)
        self._yaw = float(est.yaw)
        self._touching = touching
        self.links = links
        local = bool(est.xy_valid) and bool(est.z_valid)
        self.est_checks = [k for k, bad in (("accel_bias", est.accel_bias_high),
                                            ("heading", not est.yaw_aligned)) if bad]  # fmt: skip
        self.flags = Flags(
            local_position=local,
            local_position_relaxed=local,
            global_position=local and self.global_origin,
            local_alt=bool(est.z_valid),
            offboard_signal=self.offboard_signal(t, local),
            home_position=self.home_set and self.global_origin,
            manual_control=links.rc,
            gcs_link=links.gcs,
            px4=self.px4,
        )
        if not self.armed and not self.home_set and local and self._param("COM_HOME_EN", 1) > 0:
            self.home, self.home_yaw, self.home_set = self._pos.copy(), self._yaw, True
        self._decide(self._dt)
        if not self.armed or self.mode == FlightMode.TERMINATION:
            return None  # terminated: motors off, the land detector never reports landed
        if self.mode == FlightMode.DESCEND and not est.xy_valid and not self._blind:
            self._blind = True
            self._notice(SEVERITY_WARNING, "Failsafe: blind land")
        elif self.mode != FlightMode.DESCEND:
            self._blind = False
        descending = self._commanded_vz() >= 1.1 * self._param("LNDMC_Z_VEL_MAX", 0.25)
        vz = float(self._vel[2]) if est.z_valid else None
        was, contact = self.land.landed, self.land.contact_since
        landed = self.land.update(t, True, touching, descending, vz, self.params)
        if contact is None and self.land.contact_since is not None and not was:
            log.info("t=%.3f land detector: ground contact", t)
        if landed != was:
            log.info("t=%.3f land detector: %s", t, "landed" if landed else "lift-off")
        reason = self.auto_disarm.update(t, landed, self.params)
        if reason is not None:
            self._disarm(reason)
            return None
        return self._target(t)

    def _decide(self, dt: float) -> None:
        """Run the failsafe state machine and fly the nav state it selects."""
        d = self.failsafe.update(dt, self.armed, self.user_mode, self.flags, self.params)
        self.decision = d
        active = d.action > Action.WARN and (d.mode != self.user_mode or d.delayed > Action.WARN)
        if active and not self._in_failsafe:
            self._notice(SEVERITY_CRITICAL, "Failsafe activated")
            self.events.failsafe(d.action)
        if active and (d.action, d.delayed) != self._fs_shown:
            log.info(
                "t=%.3f failsafe: %s (cause %s, then %s)",
                self._t,
                d.action.name,
                d.cause,
                d.delayed.name,
            )
        self._fs_shown = (d.action, d.delayed) if active else None
        self._in_failsafe = active
        if d.action == Action.DISARM and self.armed:
            self._disarm("failsafe")
            return
        if d.action == Action.TERMINATE and self.armed:
            if self.mode != FlightMode.TERMINATION:  # armed still, motors cut
                self.plant.kill()
                self._notice(SEVERITY_CRITICAL, refusal("termination", self.px4)[2] or "")
                self._fly(FlightMode.TERMINATION, "failsafe: terminate")
            return
        self._fly(d.mode, f"failsafe {d.action.name}" if active else "intended mode")

    def _commanded_vz(self) -> float:
        """The trajectory setpoint's vertical speed [m/s, down positive] as the land detector
        reads it (NaN-free: 0 when the mode commands none, e.g. a position-only setpoint)."""
        if self.mode in (FlightMode.LAND, FlightMode.DESCEND):
            return self._param("MPC_LAND_SPEED", 0.7)
        if self.mode == FlightMode.OFFBOARD and self.setpoint is not None:
            vel = self.setpoint.vel
            if vel is not None and math.isfinite(vel[2]):
                return float(vel[2])
        return 0.0

    def _target(self, t: float) -> Target:
        latch = self._latch
        mode = self.mode
        if mode in (FlightMode.HOLD, FlightMode.POSCTL):
            pos = latch.pos + (self.hover_offset if self.auto_disarm.taken_off else 0.0)
            return Target(pos=pos, vel=np.zeros(3), yaw=latch.yaw)
        if mode in (FlightMode.ALTCTL, FlightMode.STABILIZED):
            return Target(
                pos=np.array([math.nan, math.nan, latch.pos[2]]),
                vel=np.array([0.0, 0.0, math.nan]),
                yaw=latch.yaw,
            )
        if mode == FlightMode.TAKEOFF:
            return self._takeoff_target(t)
        if mode == FlightMode.LAND:
            speed = self._param("MPC_LAND_SPEED", 0.7)
            return Target(
                pos=np.array([latch.pos[0], latch.pos[1], math.nan]),
                vel=np.array([0.0, 0.0, speed]),
                yaw=latch.yaw,
            )
        if mode == FlightMode.DESCEND:  # no position: level, descending
            return Target(
                vel=np.array([0.0, 0.0, self._param("MPC_LAND_SPEED", 0.7)]), yaw=latch.yaw
            )
        if mode == FlightMode.RTL:
            d = self.home[:2] - self._pos[:2]
            dist = float(np.hypot(*d))
            if dist <= RTL_RADIUS_M:
                self._latch = _Latch(self._pos.copy(), self._yaw)
                return Target(
                    pos=np.array([self.home[0], self.home[1], math.nan]),
                    vel=np.array([0.0, 0.0, self._param("MPC_LAND_SPEED", 0.7)]),
                    yaw=latch.yaw,
                )
            speed = min(self._param("MPC_XY_CRUISE", 5.0), 2.0)
            step = min(speed * 0.5, dist)
            goal = np.array([*(self._pos[:2] + d / dist * step), latch.pos[2]])
            return Target(pos=goal, yaw=latch.yaw)
        if mode == FlightMode.OFFBOARD:
            sp = self.setpoint
            if sp is None:
                return Target(pos=latch.pos, vel=np.zeros(3), yaw=latch.yaw)
            return Target(pos=sp.pos, vel=sp.vel, acc=sp.acc, yaw=sp.yaw)
        return Target(pos=latch.pos, vel=np.zeros(3), yaw=latch.yaw)

    def _takeoff_target(self, t: float) -> Target:
        latch = self._latch
        if self._takeoff_over:  # takeoff.cpp: the loiter item at the position where it ended
            return Target(pos=latch.pos, vel=np.zeros(3), yaw=latch.yaw)
        alt = self._param("MIS_TAKEOFF_ALT", 2.5)
        speed = max(self._param("MPC_TKO_SPEED", 1.5), 0.1)
        z0 = self._takeoff_z0 if self._takeoff_z0 is not None else float(self._pos[2])
        z_goal = z0 - alt
        # Climb at MPC_TKO_SPEED, braking at TAKEOFF_BRAKE_ACC so as not to overshoot.
        rem = max(self._ramp_z - z_goal, 0.0)
        vz = min(speed, math.sqrt(2.0 * TAKEOFF_BRAKE_ACC * rem))
        self._ramp_z = max(self._ramp_z - vz * self._dt, z_goal)
        if self._ramp_z <= z_goal and self._ramp_done is None:
            self._ramp_done = t
        rad = self._param("NAV_MC_ALT_RAD", 0.8)
        if 0.0 < alt < rad:  # mission_block.cpp: half the take-off altitude at most
            rad = alt / 2.0
        if self._pos[2] < z_goal + rad:  # is_mission_item_reached: the altitude is enough
            # navigator: takeoff done -> Hold (COM_TAKEOFF_ACT = 0). Commander.cpp asks
            # UserModeIntention::change(AUTO_LOITER): release/1.14 unforced, refused when Hold
            # cannot run (no global position): it stays in Takeoff, loitering where it ended
            # (takeoff.cpp setLoiterItemFromCurrentPosition); main forces it, and the failsafe
            # takes over when Hold cannot run. Loiter latches the current position (_fly).
            if self.px4 == "1.14" and not can_run(FlightMode.HOLD, self.flags):
                self._takeoff_over = True
                self._latch = _Latch(self._pos.copy(), self._yaw)
                log.info("t=%.3f takeoff done, Hold refused: loitering in Takeoff", t)
                return self._target(t)
            self.user_mode = self._after_disarm = FlightMode.HOLD
            self._decide(0.0)
            return self._target(t)
        return Target(
            pos=np.array([latch.pos[0], latch.pos[1], self._ramp_z]),
            vel=np.array([0.0, 0.0, -vz]),
            yaw=latch.yaw,
        )
