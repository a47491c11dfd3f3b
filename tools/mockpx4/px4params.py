"""The PX4 parameters the mock autopilot itself reads (commander, navigator, EKF2, land
detector), the two parameter profiles, and PX4's ``reboot_required`` semantics.

Names, types, defaults, ranges, enum values and ``reboot_required`` follow PX4 (release/1.14
and main):
``src/modules/commander/commander_params.c`` (COM_*, NAV_DLL_ACT, NAV_RCL_ACT),
``src/modules/ekf2/params_external_vision.yaml`` (EKF2_EV_*), ``params_gnss.yaml``
(EKF2_GPS_CTRL), ``params_barometer.yaml`` (EKF2_BARO_CTRL), ``params_magnetometer.yaml``
(EKF2_MAG_TYPE), ``src/modules/ekf2/module.yaml`` (EKF2_HGT_REF, EKF2_NOAID_TOUT,
EKF2_DELAY_MAX, EKF2_PREDICT_US), ``src/modules/land_detector/land_detector_params_mc.c``
(LNDMC_*). A bound is None where PX4's definition gives none. The controller gains live in
``tools.sim.PX4_PARAMS``; this table wins where both name a parameter. ``check_value`` refuses a
value outside PX4's range (``ParamError`` naming the parameter, the value and the range).

Profiles: ``fresh`` is PX4's defaults for a quadrotor (nothing configured for mocap); ``lab`` is
what ``gcs px4 setup`` writes for a GPS-free motion-capture lab (the contract with the GCS).

Reboot: PARAM_SET of a ``reboot_required`` parameter is stored (and echoed with the new value,
as PX4 does) but the flight stack keeps using the value it booted with until
MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN; ``ParamTable.reboot()`` makes the stored values active.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass


@dataclass(frozen=True)
class Px4Param:
    """One parameter: default, inclusive range (None = unbounded), allowed values (None = any
    in range), MAVLink type "INT32"/"FLOAT", unit, reboot_required."""

    default: float
    min: float | None = None
    max: float | None = None
    values: tuple[int, ...] | None = None
    type: str = "INT32"
    unit: str = ""
    reboot_required: bool = False
    description: str = ""


def _i(default, lo=None, hi=None, values=None, unit="", reboot=False, desc=""):
    return Px4Param(float(default), lo, hi, values, "INT32", unit, reboot, desc)


def _f(default, lo=None, hi=None, unit="", reboot=False, desc=""):
    return Px4Param(float(default), lo, hi, None, "FLOAT", unit, reboot, desc)


#: Parameters of the mock's commander, navigator, EKF2 model and land detector.
AUTOPILOT_PARAMS: dict[str, Px4Param] = {
    # --- commander: offboard, links, failsafes (commander_params.c)
    "COM_OF_LOSS_T": _f(1.0, 0.0, 60.0, "s", desc="Offboard connection loss timeout"),
    "COM_OBL_RC_ACT": _i(
        0,
        0,
        7,
        (0, 1, 2, 3, 4, 5, 6, 7),
        desc="Offboard loss failsafe mode "
        "(0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm)",
    ),
    "COM_DL_LOSS_T": _i(10, 5, 300, unit="s", desc="GCS connection loss time threshold"),
    "NAV_DLL_ACT": _i(
        0,
        0,
        6,
        (0, 1, 2, 3, 5, 6),
        desc="GCS connection loss failsafe mode "
        "(0 Disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm)",
    ),
    "COM_DLL_EXCEPT": _i(0, 0, 7, desc="Datalink loss exceptions (bit 0 Mission, 1 Hold, 2 Offb.)"),
    "COM_RC_LOSS_T": _f(0.5, 0.0, 35.0, "s", desc="Manual control loss timeout"),
    "NAV_RCL_ACT": _i(
        2,
        1,
        6,
        (1, 2, 3, 5, 6),
        desc="RC loss failsafe mode (1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm)",
    ),
    "COM_RCL_EXCEPT": _i(0, 0, 7, desc="RC loss exceptions (bit 0 Mission, 1 Hold, 2 Offboard)"),
    "COM_RC_IN_MODE": _i(
        3, 0, 4, (0, 1, 2, 3, 4), desc="RC control input mode (4: stick input disabled)"
    ),
    "COM_FAIL_ACT_T": _f(5.0, 0.0, 25.0, "s", desc="Delay between failsafe and its reaction"),
    "COM_POSCTL_NAVL": _i(0, 0, 1, (0, 1), desc="Position mode navigation loss response"),
    "COM_ARM_WO_GPS": _i(1, 0, 2, (0, 1, 2), desc="GPS preflight check (0 deny, 1 warn, 2 off)"),
    # PX4 gives these two no @min / @max (commander_params.c; commander_params.yaml on main):
    # any value, <= 0 disables the auto-disarm (a negative value too, e.g. the docs' -1)
    "COM_DISARM_LAND": _f(2.0, None, None, "s", desc="Auto disarm after landing (<= 0: off)"),
    "COM_DISARM_PRFLT": _f(10.0, None, None, "s", desc="Auto disarm if not taking off (<= 0: off)"),
    "COM_HOME_EN": _i(1, 0, 1, (0, 1), reboot=True, desc="Home position enabled"),
    "COM_TAKEOFF_ACT": _i(0, 0, 1, (0, 1), desc="Action after takeoff (0 Hold)"),
    # --- navigator (navigator_params.c): take-off reached within this of its altitude
    "NAV_MC_ALT_RAD": _f(0.8, 0.05, 200.0, "m", desc="Acceptance radius for multicopter alt."),
    # --- sensors (sensors/sensor_params.c): the magnetometer check runs unless 0
    "SYS_HAS_MAG": _i(
        1, 0, 4, desc="Control if the vehicle has a magnetometer (0: none)", reboot=True
    ),
    "SYS_HAS_GPS": _i(
        1, 0, 1, (0, 1), reboot=True, desc="Control if the vehicle has a GPS (0: none)"
    ),
    # --- EKF2 (params_external_vision.yaml, params_gnss.yaml, params_barometer.yaml,
    #     params_magnetometer.yaml, module.yaml)
    "EKF2_EV_CTRL": _i(0, 0, 15, desc="External vision aiding (bit 0 hpos, 1 vpos, 2 vel, 3 yaw)"),
    "EKF2_EV_DELAY": _f(0.0, 0.0, 300.0, "ms", True, "Vision delay relative to IMU"),
    "EKF2_HGT_REF": _i(
        1,
        0,
        3,
        (0, 1, 2, 3),
        reboot=True,
        desc="Height reference (0 Baro, 1 GPS, 2 Range, 3 Vision)",
    ),
    "EKF2_GPS_CTRL": _i(7, 0, 15, desc="GNSS aiding (bit 0 lon/lat, 1 alt, 2 vel, 3 heading)"),
    "EKF2_BARO_CTRL": _i(1, 0, 1, (0, 1), desc="Barometric height aiding"),
    "EKF2_RNG_CTRL": _i(1, 0, 2, (0, 1, 2), desc="Range sensor height aiding (the mock has none)"),
    "EKF2_MAG_TYPE": _i(
        0,
        0,
        6,
        (0, 1, 5, 6),
        reboot=True,
        desc="Magnetometer fusion (0 Auto, 1 Heading, 5 None, 6 Init)",
    ),
    "EKF2_NOAID_TOUT": _i(
        5_000_000, 500_000, 10_000_000, unit="us", desc="Maximum inertial dead-reckoning time"
    ),
    "EKF2_EVP_NOISE": _f(0.1, 0.01, None, "m", desc="Vision position noise (lower bound)"),
    "EKF2_ABL_LIM": _f(0.4, 0.0, 0.8, "m/s^2", desc="Accelerometer bias learning limit"),
    "EKF2_DELAY_MAX": _f(200.0, 0.0, 1000.0, "ms", True, "Maximum sensor delay"),
    "EKF2_PREDICT_US": _i(10_000, 1000, 20_000, unit="us", reboot=True, desc="EKF step"),
    # --- land detector (land_detector_params_mc.c)
    "LNDMC_TRIG_TIME": _f(1.0, 0.1, 10.0, "s", desc="Multicopter land detection trigger time"),
    # @min 0, no @max: land_detector_params_mc.c (land_detector_params_mc.yaml on main)
    "LNDMC_Z_VEL_MAX": _f(0.25, 0.0, None, "m/s", desc="Maximum vertical speed when landed"),
}

#: What ``gcs px4 setup`` writes: a vehicle configured for mocap flight without GPS or RC.
LAB_PROFILE: dict[str, float] = {
    "EKF2_EV_CTRL": 11,  # horizontal + vertical position + yaw from vision (no EV velocity)
    "EKF2_HGT_REF": 3,  # vision
    "EKF2_GPS_CTRL": 0,
    "EKF2_BARO_CTRL": 1,  # the bias-tracked height fallback when vision is lost
    "EKF2_MAG_TYPE": 5,  # none: heading from the vision yaw
    "EKF2_EV_DELAY": 0.0,  # setup writes the measured latency; the mock's mocap has none
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 5,  # Hold (needs the EKF origin); PX4 falls back to Land without it
    "NAV_DLL_ACT": 3,  # Land
    "COM_RCL_EXCEPT": 4,  # RC loss ignored in Offboard
    "COM_ARM_WO_GPS": 1,
    "SYS_HAS_MAG": 0,  # no magnetometer checks (magnetometerCheck.cpp)
    "SYS_HAS_GPS": 0,  # no GNSS checks
    "EKF2_EVP_NOISE": 0.02,  # mocap is good to millimetres
    "EKF2_RNG_CTRL": 0,  # height from mocap alone
}

#: ``sitl``: the lab's parameters on a vehicle that behaves as PX4 SITL (SIH) was measured to:
#: hover noise and estimator lag (``SITL_HOVER`` below), and MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
#: denied as on POSIX (``reboot.py``; the fault ``deny_reboot`` is on by default).
SITL_PROFILE: dict[str, float] = dict(LAB_PROFILE)

PROFILES: dict[str, dict[str, float]] = {"fresh": {}, "lab": LAB_PROFILE, "sitl": SITL_PROFILE}

#: The PX4 lines the mock follows (``--px4``): release/1.14 and main (2026, after v1.16).
PX4_LINES = ("1.14", "1.17")
DEFAULT_PX4 = "1.17"


@dataclass(frozen=True)
class SitlHover:
    """What PX4 SITL (release/1.14, SIH quadx, vision from the SIH truth at 50 Hz as ODOMETRY
    LOCAL_NED, EKF2_EV_CTRL 11, EKF2_HGT_REF 3, 20 s of Hold at 1.5 m) showed: the vehicle
    about its setpoint, RMS [m] N/E/D: 0.104 / 0.192 / 0.078 (an earlier run: 0.09 / 0.28 /
    0.18); the estimate (LOCAL_POSITION_NED) minus the truth (HIL_STATE_QUATERNION), RMS [m]:
    0.033 / 0.086 / 0.035 with EKF2_EVP_NOISE 0.1 (earlier: 0.025 / 0.086 / 0.033), 0.013 /
    0.030 / 0.020 with EKF2_EVP_NOISE 0.02. The mock makes the hover noise with turbulence
    (``wind_sigma`` [m/s] per axis, the simulator's Dryden model) and the estimate error as a
    first-order lag of the estimate behind the truth, ``lag_s`` [s] per axis at EKF2_EVP_NOISE
    0.1, scaled by sqrt(EKF2_EVP_NOISE / 0.1) (0.45 at 0.02, as measured: 1.3 / 3.0 / 2.0 cm)."""

    wind_sigma: tuple[float, float, float] = (0.35, 0.6, 0.25)
    lag_s: tuple[float, float, float] = (0.12, 0.35, 0.15)


SITL_HOVER = SitlHover()


class ParamError(ValueError):
    """A parameter value the mock refuses: ``name`` the parameter, ``why`` the value and PX4's
    range (the message is ``"{where} {name}: {why}"``)."""

    def __init__(self, name: str, why: str, where: str = "parameter") -> None:
        super().__init__(f"{where} {name}: {why}")
        self.name = name
        self.why = why


def describe_range(spec) -> str:
    """PX4's range of ``spec`` (a ``Px4Param`` or a ``tools.sim.ParamSpec``) in words, e.g.
    ``"[0, 60] s"``, ``"one of 0, 1, 5"``, ``">= 0 m/s"``, ``"any number (no bound)"``."""
    values = getattr(spec, "values", None)
    if values is not None:
        return "one of " + ", ".join(str(v) for v in values)
    unit = f" {spec.unit}" if spec.unit else ""
    kind = "an integer" if spec.type == "INT32" else "a number"
    if spec.min is None and spec.max is None:
        return f"{kind}, no bound"
    if spec.max is None:
        return f"{kind} >= {spec.min:g}{unit}"
    if spec.min is None:
        return f"{kind} <= {spec.max:g}{unit}"
    return f"{kind} in [{spec.min:g}, {spec.max:g}]{unit}"


def _shown(value) -> str:
    text = repr(value) if not isinstance(value, int) or abs(value) < 10**40 else "a huge integer"
    return text if len(text) <= 40 else f"{text[:40]}... ({len(text)} characters)"


def check_value(name: str, spec, value: float) -> float:
    """``value`` as float when valid for ``spec`` (a ``Px4Param`` or a ``tools.sim.ParamSpec``:
    a real number, finite, whole for INT32, in PX4's range and enumeration); ParamError naming
    the parameter, the value and the range otherwise."""
    rng = describe_range(spec)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParamError(name, f"value {_shown(value)} is not a number: PX4's range is {rng}")
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v):
        raise ParamError(name, f"value {_shown(value)} is not finite: PX4's range is {rng}")
    if spec.type == "INT32" and v != round(v):
        raise ParamError(name, f"value {v:g} is not an integer: PX4's range is {rng}")
    if spec.min is not None and v < spec.min:
        raise ParamError(name, f"value {v:g} below minimum {spec.min:g}: PX4's range is {rng}")
    if spec.max is not None and v > spec.max:
        raise ParamError(name, f"value {v:g} above maximum {spec.max:g}: PX4's range is {rng}")
    values = getattr(spec, "values", None)
    if values is not None and int(v) not in values:
        allowed = ", ".join(str(x) for x in values)
        raise ParamError(name, f"value {v:g} is not one of PX4's values {allowed}")
    return v


class ParamTable:
    """Values of ``AUTOPILOT_PARAMS``: ``saved`` (what PARAM_VALUE reports, kept across a
    reboot) and ``active`` (what the flight stack uses; differs for reboot_required ones)."""

    def __init__(self, profile: str = "fresh", overrides: dict[str, float] | None = None):
        if profile not in PROFILES:
            raise ValueError(f"--profile: expected one of {', '.join(PROFILES)}, got {profile!r}")
        self.saved = {n: s.default for n, s in AUTOPILOT_PARAMS.items()}
        for name, value in {**PROFILES[profile], **(overrides or {})}.items():
            spec = AUTOPILOT_PARAMS.get(name)
            if spec is None:
                raise ValueError(f"unknown parameter {name!r}")
            self.saved[name] = check_value(name, spec, value)
        self.active = dict(self.saved)

    def __contains__(self, name: str) -> bool:
        return name in self.saved

    def __getitem__(self, name: str) -> float:
        return self.active[name]

    def get(self, name: str, default: float | None = None) -> float | None:
        return self.active.get(name, default)

    def stored(self, name: str) -> float:
        """The saved value (what PARAM_VALUE reports)."""
        return self.saved[name]

    def set(self, name: str, value: float, check_range: bool = True) -> bool:
        """Store ``value`` (ValueError if invalid; outside PX4's range or enumeration too
        unless ``check_range`` is False, as a PARAM_SET: ``mavlink_parameters.cpp`` checks no
        range); True when it needs a reboot to apply."""
        spec = AUTOPILOT_PARAMS[name]
        if check_range:
            v = check_value(name, spec, value)
        else:
            v = check_value(name, Px4Param(0.0, type=spec.type), value)
        self.saved[name] = v
        if spec.reboot_required:
            return v != self.active[name]
        self.active[name] = v
        return False

    def pending(self) -> list[str]:
        """Names whose saved value waits for a reboot."""
        return [n for n in self.saved if self.saved[n] != self.active[n]]

    def reboot(self) -> None:
        """Apply every saved value (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)."""
        self.active = dict(self.saved)
