"""The PX4 parameters a vehicle needs to fly on motion capture without GPS.

Sources (PX4-Autopilot): `src/modules/ekf2/params_external_vision.yaml` (EKF2_EV_CTRL bits:
0 horizontal position, 1 vertical position, 2 velocity, 3 yaw; EKF2_EV_DELAY [ms],
reboot_required), `src/modules/ekf2/module.yaml` (EKF2_HGT_REF 0 baro, 1 GNSS, 2 range,
3 vision, reboot_required), `src/modules/ekf2/params_gnss.yaml` (EKF2_GPS_CTRL),
`src/modules/ekf2/params_barometer.yaml` (EKF2_BARO_CTRL), `src/modules/ekf2/
params_magnetometer.yaml` (EKF2_MAG_TYPE 5 = none, reboot_required), and
`src/modules/commander/commander_params.yaml` (COM_OF_LOSS_T [s]; COM_OBL_RC_ACT 0 position,
1 altitude, 2 stabilized, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm; NAV_DLL_ACT
0 disabled, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm; COM_RCL_EXCEPT bits 0 mission,
1 auto modes, 2 offboard; COM_ARM_WO_GPS 0 deny, 1 allow with warning, 2 allow; an RC link
is optional for arming, `HealthAndArmingChecks/checks/rcAndDataLinkCheck.cpp`, so
COM_RC_IN_MODE is left alone), and PX4's guide "Using Vision or Motion Capture
Systems for Position Estimation" (docs.px4.io, ros/external_position_estimation): fuse vision
position, height and yaw, vision as the height reference, GPS and barometer off, the
magnetometer off when vision gives the heading, EKF2_EV_DELAY set to the measured latency.

The table is pure data and pure functions: `evaluate(values)` turns the values read from a
vehicle into rows; `changes(values)` is what `gcs px4 setup` writes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

__all__ = ["PARAMS", "ParamRow", "Requirement", "changes", "evaluate", "needs_reboot"]


@dataclass(frozen=True)
class Requirement:
    """One parameter: `ok(value)` says whether `value` is acceptable, `target` is what setup
    writes, `required` False means a wrong value only warns. `kind` int (INT32) or float
    (REAL32) as PX4 declares it."""

    name: str
    kind: type
    target: float | int | None
    required_text: str
    why: str
    ok: Callable[[float], bool]
    required: bool = True
    reboot: bool = False


def _bits(mask: int) -> Callable[[float], bool]:
    return lambda v: (int(v) & mask) == mask


def _in(*values: int) -> Callable[[float], bool]:
    return lambda v: int(v) in values


PARAMS: tuple[Requirement, ...] = (
    Requirement("EKF2_EV_CTRL", int, 11, "bits 0,1,3 (11 or 15)",
                "fuse vision horizontal position, height and yaw", _bits(0b1011)),
    Requirement("EKF2_HGT_REF", int, 3, "3 (vision)",
                "height from mocap, not from the drifting barometer", _in(3), reboot=True),
    Requirement("EKF2_GPS_CTRL", int, 0, "0", "no GPS indoors: nothing to fuse", _in(0)),
    Requirement("EKF2_BARO_CTRL", int, 0, "0",
                "the barometer drifts against mocap (indoor pressure, prop wash)", _in(0)),
    Requirement("EKF2_MAG_TYPE", int, 5, "5 (none)",
                "heading from the vision yaw; indoor magnetic fields disagree", _in(5),
                reboot=True),
    Requirement("COM_OF_LOSS_T", float, 1.0, "0 < t <= 1.0 s",
                "the offboard failsafe acts within a second of lost setpoints",
                lambda v: 0.0 < v <= 1.0 + 1e-6),
    Requirement("COM_OBL_RC_ACT", int, 5, "5 (hold) or 4 (land)",
                "offboard loss without RC or GPS: Hold (needs the EKF origin) or Land",
                _in(4, 5)),
    Requirement("NAV_DLL_ACT", int, 3, "3 (land) or 1 (hold)",
                "a lost ground station lands the vehicle instead of doing nothing", _in(1, 3)),
    Requirement("COM_RCL_EXCEPT", int, 4, "bit 2 (offboard)",
                "no RC indoors: offboard flight must not fail over RC loss", _bits(0b100)),
    Requirement("COM_ARM_WO_GPS", int, 1, "1 or 2", "arm without GPS", _in(1, 2)),
)  # fmt: skip
"""The table of `gcs px4 check` and `setup`, in display order."""

EV_DELAY = Requirement(
    "EKF2_EV_DELAY", float, None, "the measured latency (ms)",
    "EKF2 fuses each pose at the time it was taken", lambda v: True, required=False,
    reboot=True,
)  # fmt: skip
"""EKF2_EV_DELAY: compared with the latency `gcs px4 check` measures (never blocks)."""

EV_DELAY_TOLERANCE_MS = 20.0
"""A set EKF2_EV_DELAY further than this from the measured latency is flagged [ms]."""


@dataclass(frozen=True)
class ParamRow:
    """One row of the table: `status` is "ok", "wrong" (blocks arming), "advice" (warns) or
    "unreadable"."""

    name: str
    value: float | int | None
    required: str
    why: str
    status: str


def evaluate(values: Mapping[str, float | int | None], latency_ms: float | None = None):
    """Rows for the values read from a vehicle (None: could not be read)."""
    rows = []
    for req in PARAMS:
        v = values.get(req.name)
        if v is None:
            status = "unreadable" if req.required else "advice"
        elif req.ok(v):
            status = "ok"
        else:
            status = "wrong" if req.required else "advice"
        rows.append(ParamRow(req.name, v, req.required_text, req.why, status))
    d = values.get(EV_DELAY.name)
    if d is not None or latency_ms is not None:
        off = latency_ms is not None and d is not None
        off = off and abs(float(d) - latency_ms) > EV_DELAY_TOLERANCE_MS
        status = "advice" if d is None or off else "ok"
        text = EV_DELAY.required_text
        if latency_ms is not None:
            text = f"~{latency_ms:.0f} ms (measured)"
        rows.append(ParamRow(EV_DELAY.name, d, text, EV_DELAY.why, status))
    return rows


def changes(
    values: Mapping[str, float | int | None], latency_ms: float | None = None
) -> dict[str, float | int]:
    """What `gcs px4 setup` writes: the target of every requirement not met (advised ones
    too), and EKF2_EV_DELAY rounded to the measured latency when it is off by more than the
    tolerance."""
    out: dict[str, float | int] = {}
    for req in PARAMS:
        v = values.get(req.name)
        if v is None or not req.ok(v):
            out[req.name] = req.kind(req.target)
    d = values.get(EV_DELAY.name)
    if latency_ms is not None and (d is None or abs(float(d) - latency_ms) > EV_DELAY_TOLERANCE_MS):
        out[EV_DELAY.name] = float(round(latency_ms))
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
    return [req.name for req in PARAMS] + [EV_DELAY.name]
