"""The PX4 parameters a vehicle needs to fly on motion capture without GPS (PX4 release/1.14
and main).

Each requirement follows PX4's source (parameter definitions in `src/modules/ekf2/
ekf2_params.c` on 1.14, `src/modules/ekf2/params_*.yaml` and `module.yaml` on main;
`src/modules/commander/commander_params.c`; `src/lib/systemlib/system_params.c`):

- EKF2_EV_CTRL bits 0, 1, 3 (horizontal position, height, yaw: what the GCS forwards; it sends
  no velocity). 1.14 defaults to 15, main to 0.
- EKF2_HGT_REF 3 (vision) with EKF2_BARO_CTRL 1: vision is the height reference and the
  barometer is fused beside it with a bias estimator that tracks its drift
  (`EKF/baro_height_control.cpp`); when vision stops, `checkHeightSensorRefFallback`
  (`EKF/height_control.cpp`, fallback order EV, range, baro, GNSS) makes the baro the
  reference. Without it nothing is left for height once vision is lost and EKF2_NOAID_TOUT
  has passed: Land and Descend need a local altitude (`commander/ModeUtil/
  mode_requirements.cpp`), so PX4 ends in Flight termination (`failsafe/framework.cpp`).
- EKF2_GPS_CTRL 0: no GNSS fusion indoors (on 1.14 an unfused GPS still sets the origin,
  `EKF/gps_checks.cpp` collect_gps; on main it does not: the GCS sets the origin).
- SYS_HAS_MAG 0: the magnetometer arming checks run unless it is 0, whatever EKF2_MAG_TYPE
  says (`commander/HealthAndArmingChecks/checks/magnetometerCheck.cpp`); with 0 the sensors
  module publishes no vehicle_magnetometer (`sensors/sensors.cpp`), so EKF2 gets no
  magnetometer data at all. EKF2_MAG_TYPE 5 (none) is then only advised (it keeps the indoor
  field out of the heading should SYS_HAS_MAG be set back).
- COM_ARM_WO_GPS 1 (or 2 on main): the "Global position required" and GNSS quality checks do
  not block arming (`checks/systemCheck.cpp`, `checks/estimatorCheck.cpp`). SYS_HAS_GPS 0 is
  advised: the sensors module then ignores any GPS receiver and the GNSS checks are skipped.
- COM_OF_LOSS_T <= 1 s; COM_OBL_RC_ACT Hold (5) or Land (4), NAV_DLL_ACT Land (3) or Hold (1):
  Hold needs a global position (mode_requirements.cpp, both lines); without one PX4 falls
  through to Return, then Land (framework.cpp), so Hold is advised against when the vehicle
  has no EKF origin. COM_RCL_EXCEPT bit 2: no RC failsafe in offboard.
- EKF2_EV_DELAY: EKF2 dates a vision sample as its timestamp minus EKF2_EV_DELAY
  (`EKF/estimator_interface.cpp` setExtVisionData). With `mocap.timestamp = "arrival"`
  (ODOMETRY time_usec 0) PX4 stamps it on arrival, so the delay is the measured latency; with
  "capture" PX4 uses the capture time once its timesync has converged (`mavlink/
  mavlink_receiver.cpp` handle_message_odometry, `lib/timesync/Timesync.cpp` sync_stamp), so
  the delay is about 0. PX4 accepts out-of-range values (`mavlink/mavlink_parameters.cpp`),
  so the value written is kept within the declared 0-300 ms here.

NAV_MC_ALT_RAD (Takeoff ends within it of the target, `navigator/mission_block.cpp`) is left
alone: the GCS finishes the climb in offboard.

The table is pure data and pure functions: `evaluate(values)` turns the values read from a
vehicle into rows; `changes(values)` is what `gcs px4 setup` writes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

__all__ = [
    "EV_DELAY",
    "PARAMS",
    "ParamRow",
    "Requirement",
    "all_names",
    "changes",
    "ev_delay_target",
    "evaluate",
    "kind_of",
    "needs_reboot",
]


@dataclass(frozen=True)
class Requirement:
    """One parameter: `ok(value)` says whether `value` is acceptable, `target` is what setup
    writes, `required` False means a wrong value only warns. `kind` int (INT32) or float
    (REAL32) as PX4 declares it. `hold` names the value that means Hold (needs a global
    position)."""

    name: str
    kind: type
    target: float | int | None
    required_text: str
    why: str
    ok: Callable[[float], bool]
    required: bool = True
    reboot: bool = False
    hold: int | None = None


def _bits(mask: int) -> Callable[[float], bool]:
    return lambda v: (int(v) & mask) == mask


def _in(*values: int) -> Callable[[float], bool]:
    return lambda v: int(v) in values


PARAMS: tuple[Requirement, ...] = (
    Requirement("EKF2_EV_CTRL", int, 11, "bits 0,1,3 (11 or 15)",
                "fuse vision horizontal position, height and yaw", _bits(0b1011)),
    Requirement("EKF2_EVP_NOISE", float, 0.02, "<= 0.05 m",
                "mocap is good to millimetres: EKF2 then follows it closely (PX4 SITL hovered "
                "about half as far from its setpoint with 0.02 as with the default 0.1)",
                lambda v: v <= 0.05 + 1e-6, required=False),
    Requirement("EKF2_HGT_REF", int, 3, "3 (vision)",
                "height from mocap, not from the drifting barometer", _in(3), reboot=True),
    Requirement("EKF2_BARO_CTRL", int, 1, "1",
                "the barometer (bias-tracked) takes over the height when mocap is lost, so "
                "PX4 can still descend and land", _in(1)),
    Requirement("EKF2_GPS_CTRL", int, 0, "0", "no GPS indoors: nothing to fuse", _in(0)),
    Requirement("EKF2_RNG_CTRL", int, 0, "0",
                "height from mocap alone: a range finder's height over an uneven floor "
                "disagrees, and PX4 main's SIH fuses one (0.27 m height bias after a vision "
                "pause)", _in(0), required=False),
    Requirement("SYS_HAS_MAG", int, 0, "0",
                "no magnetometer checks: the heading comes from the vision yaw", _in(0),
                reboot=True),
    Requirement("EKF2_MAG_TYPE", int, 5, "5 (none)",
                "indoor magnetic fields must not enter the heading (moot with SYS_HAS_MAG 0)",
                _in(5), required=False, reboot=True),
    Requirement("SYS_HAS_GPS", int, 0, "0", "no GPS indoors: PX4 skips the GNSS checks",
                _in(0), required=False, reboot=True),
    Requirement("COM_ARM_WO_GPS", int, 1, "1 or 2", "arm without GPS", _in(1, 2)),
    Requirement("COM_OF_LOSS_T", float, 1.0, "0 < t <= 1.0 s",
                "the offboard failsafe acts within a second of lost setpoints",
                lambda v: 0.0 < v <= 1.0 + 1e-6),
    Requirement("COM_OBL_RC_ACT", int, 5, "5 (hold) or 4 (land)",
                "offboard loss without RC or GPS: Hold (needs the EKF origin) or Land",
                _in(4, 5), hold=5),
    Requirement("NAV_DLL_ACT", int, 3, "3 (land) or 1 (hold)",
                "a lost ground station lands the vehicle instead of doing nothing", _in(1, 3),
                hold=1),
    Requirement("COM_RCL_EXCEPT", int, 4, "bit 2 (offboard)",
                "no RC indoors: offboard flight must not fail over RC loss", _bits(0b100)),
)  # fmt: skip
"""The table of `gcs px4 check` and `setup`, in display order."""

EV_DELAY = Requirement(
    "EKF2_EV_DELAY", float, None, "the measured latency (ms)",
    "EKF2 fuses each pose at the time it was taken", lambda v: True, required=False,
    reboot=True,
)  # fmt: skip
"""EKF2_EV_DELAY: compared with its target (`ev_delay_target`; never blocks)."""

EV_DELAY_TOLERANCE_MS = 20.0
"""With "arrival": a set EKF2_EV_DELAY further than this from the measured latency is flagged
[ms]."""
EV_DELAY_CAPTURE_MAX_MS = 5.0
"""With "capture": a set EKF2_EV_DELAY above this is flagged [ms] (it would date every pose
earlier than its capture)."""
EV_DELAY_RANGE_MS = (0.0, 300.0)
"""EKF2_EV_DELAY's declared range [ms] (PX4 does not enforce it on PARAM_SET)."""
HOLD_WITHOUT_ORIGIN = "PX4 has no global position: Hold falls back to Return, then Land; set Land"


@dataclass(frozen=True)
class ParamRow:
    """One row of the table: `status` is "ok", "wrong" (blocks arming), "advice" (warns) or
    "unreadable"."""

    name: str
    value: float | int | None
    required: str
    why: str
    status: str


def ev_delay_target(
    latency_ms: float | None, timestamp: str = "arrival"
) -> tuple[float | None, float, str]:
    """(target [ms] or None when unknown, tolerance [ms], text) for EKF2_EV_DELAY:
    `timestamp` "capture" -> 0 (PX4 uses the capture time), "arrival" -> the measured
    `latency_ms` within EV_DELAY_RANGE_MS."""
    if timestamp == "capture":
        return 0.0, EV_DELAY_CAPTURE_MAX_MS, "~0 ms (mocap.timestamp = capture)"
    if latency_ms is None:
        return None, EV_DELAY_TOLERANCE_MS, EV_DELAY.required_text
    lo, hi = EV_DELAY_RANGE_MS
    target = float(min(hi, max(lo, round(latency_ms))))
    return target, EV_DELAY_TOLERANCE_MS, f"~{latency_ms:.0f} ms (measured)"


def evaluate(
    values: Mapping[str, float | int | None], latency_ms: float | None = None, *,
    timestamp: str = "arrival", global_position: bool = True,
) -> list[ParamRow]:  # fmt: skip
    """Rows for the values read from a vehicle (None: could not be read). `timestamp`:
    `mocap.timestamp`; `global_position` False when the vehicle has no EKF origin (a Hold
    failsafe action is then advised against)."""
    rows = []
    for req in PARAMS:
        v = values.get(req.name)
        why = req.why
        if v is None:
            status = "unreadable" if req.required else "advice"
        elif req.ok(v):
            status = "ok"
            if req.hold is not None and int(v) == req.hold and not global_position:
                status, why = "advice", HOLD_WITHOUT_ORIGIN
        else:
            status = "wrong" if req.required else "advice"
        rows.append(ParamRow(req.name, v, req.required_text, why, status))
    d = values.get(EV_DELAY.name)
    target, tol, text = ev_delay_target(latency_ms, timestamp)
    if d is not None or target is not None:
        off = target is not None and d is not None and abs(float(d) - target) > tol
        status = "advice" if d is None or off else "ok"
        rows.append(ParamRow(EV_DELAY.name, d, text, EV_DELAY.why, status))
    return rows


def changes(
    values: Mapping[str, float | int | None], latency_ms: float | None = None, *,
    timestamp: str = "arrival",
) -> dict[str, float | int]:  # fmt: skip
    """What `gcs px4 setup` writes: the target of every requirement not met (advised ones
    too, when they could be read), and EKF2_EV_DELAY when it is off its target
    (`ev_delay_target`) by more than the tolerance."""
    out: dict[str, float | int] = {}
    for req in PARAMS:
        v = values.get(req.name)
        if v is None and not req.required:
            continue  # an advised parameter the autopilot does not report: left alone
        if v is None or not req.ok(v):
            out[req.name] = req.kind(req.target)
    d = values.get(EV_DELAY.name)
    target, tol, _ = ev_delay_target(latency_ms, timestamp)
    if target is not None and (d is None or abs(float(d) - target) > tol):
        out[EV_DELAY.name] = target
    return out


def kind_of(name: str) -> type:
    """int (INT32) or float (REAL32) for a parameter of the table."""
    for req in (*PARAMS, EV_DELAY):
        if req.name == name:
            return req.kind
    raise KeyError(name)


def needs_reboot(names) -> bool:
    """Whether writing any of `names` takes effect only after a reboot (reboot_required)."""
    return any(req.reboot and req.name in set(names) for req in (*PARAMS, EV_DELAY))


def all_names() -> list[str]:
    """Every parameter of the table, EKF2_EV_DELAY last."""
    return [req.name for req in PARAMS] + [EV_DELAY.name]
