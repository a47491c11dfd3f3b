"""Mode requirements, "can run" / "can arm" and the reasons PX4 gives, for a multicopter.

Follows ``src/modules/commander/ModeUtil/mode_requirements.cpp`` (what each nav state needs),
``src/modules/commander/HealthAndArmingChecks/checks/modeCheck.cpp`` (a failing requirement
clears the mode's can-run and can-arm bits, with PX4's event text),
``checks/rcAndDataLinkCheck.cpp`` (no GCS link and no RC: nothing can arm),
``failsafe/framework.cpp`` ``modeCanRun`` and ``Commander::printRejectMode``.

Two PX4 lines (``Flags.px4``): release/1.14's mode_requirements.cpp has Land need the strict
local position and Descend the altitude; main's (1.17) Land needs the relaxed local position
and Descend nothing but the attitude. Without a height source a 1.14 vehicle therefore has no
mode left but Termination; a main one descends.

Refusal reasons live in one place, ``ARM_REASONS`` and ``refusal``: PX4's event name (the
events protocol) and text, and whether the line also sends it as STATUSTEXT
"Preflight Fail: <text>" (release/1.14: only the checks that call ``mavlink_log_critical``,
estimatorCheck.cpp, magnetometerCheck.cpp; modeCheck.cpp and rcAndDataLinkCheck.cpp report
through events only; main: every reason).

Simplifications: angular velocity and attitude are always valid; there is no mission, so
Mission never runs; manual-control modes (Position, Altitude, Stabilized, Manual) need the RC
link (``mode_req_manual_control``) to be selected or armed in; the failsafe's own can-run test
ignores it (`failsafe.can_run`, ``modeCanRun``).
"""

from __future__ import annotations

from dataclasses import dataclass

from .modes import FlightMode as M

LOCAL_POSITION = "local_position"
LOCAL_POSITION_RELAXED = "local_position_relaxed"
GLOBAL_POSITION = "global_position"
LOCAL_ALT = "local_alt"
OFFBOARD_SIGNAL = "offboard_signal"
HOME_POSITION = "home_position"
MANUAL_CONTROL = "manual_control"
MISSION = "mission"
PREVENT_ARMING = "prevent_arming"

#: Requirements of each nav state for a rotary wing (mode_requirements.cpp).
REQUIREMENTS: dict[M, frozenset[str]] = {
    M.MANUAL: frozenset({MANUAL_CONTROL}),
    M.ALTCTL: frozenset({LOCAL_ALT, MANUAL_CONTROL}),
    M.POSCTL: frozenset({LOCAL_ALT, LOCAL_POSITION_RELAXED, MANUAL_CONTROL}),
    M.MISSION: frozenset({GLOBAL_POSITION, LOCAL_POSITION, LOCAL_ALT, MISSION}),
    M.HOLD: frozenset({GLOBAL_POSITION, LOCAL_POSITION, LOCAL_ALT}),
    M.RTL: frozenset({GLOBAL_POSITION, LOCAL_POSITION, LOCAL_ALT, HOME_POSITION, PREVENT_ARMING}),
    M.DESCEND: frozenset({PREVENT_ARMING}),
    M.TERMINATION: frozenset({PREVENT_ARMING}),
    M.OFFBOARD: frozenset({OFFBOARD_SIGNAL}),
    M.STABILIZED: frozenset({MANUAL_CONTROL}),
    M.TAKEOFF: frozenset({LOCAL_ALT, LOCAL_POSITION}),
    M.LAND: frozenset({LOCAL_ALT, LOCAL_POSITION_RELAXED, PREVENT_ARMING}),
}

#: release/1.14 (mode_requirements.cpp of that line) where it differs from main.
REQUIREMENTS_1_14: dict[M, frozenset[str]] = {
    **REQUIREMENTS,
    M.DESCEND: frozenset({LOCAL_ALT, PREVENT_ARMING}),
    M.LAND: frozenset({LOCAL_ALT, LOCAL_POSITION, PREVENT_ARMING}),
}


def requirements(mode: M, px4: str = "1.14") -> frozenset[str]:
    """What ``mode`` needs on the PX4 line ``px4`` ("1.14" or "1.17")."""
    return (REQUIREMENTS_1_14 if px4 == "1.14" else REQUIREMENTS)[mode]


#: Arming refusal reasons: key -> (PX4's event name, text, STATUSTEXT on release/1.14 too).
ARM_REASONS: dict[str, tuple[str, str, bool]] = {
    LOCAL_POSITION: ("check_modes_local_pos", "No valid local position estimate", False),
    GLOBAL_POSITION: ("check_modes_global_pos", "No valid global position estimate", False),
    LOCAL_ALT: ("check_modes_local_alt", "No valid altitude estimate", False),
    MISSION: ("check_modes_mission", "No mission available", False),
    OFFBOARD_SIGNAL: ("check_modes_offboard_signal", "No offboard signal", False),
    HOME_POSITION: ("check_modes_home_position", "Home position not set", False),
    MANUAL_CONTROL: ("check_modes_manual_control", "No manual control input", False),
    PREVENT_ARMING: ("check_modes_mode_not_available", "Mode not suitable for arming", False),
    "gcs_link": ("check_rc_dl_no_dllink", "No connection to the ground control station", False),
    "accel_bias": ("check_estimator_high_accel_bias", "High Accelerometer Bias", True),
    "heading": ("check_estimator_heading_not_stable", "heading estimate not stable", True),
    "mag": ("check_mag_sys_cal_missing", "Compass 0 uncalibrated", True),
    "termination": ("check_system_flight_term_active", "Flight termination active", True),
}


def refusal(key: str, px4: str = "1.14") -> tuple[str, str, str | None]:
    """(event name, event text, STATUSTEXT or None) of the refusal reason ``key`` on the PX4
    line ``px4``: the one place the mock's arming refusals are spelt."""
    event, text, legacy = ARM_REASONS[key]
    shown = f"Preflight Fail: {text}" if legacy or px4 != "1.14" else None
    return event, text, shown


#: modeCheck.cpp's event text for each failing requirement, in the order PX4 checks them.
REASONS: tuple[tuple[str, str], ...] = (
    (LOCAL_POSITION, "No valid local position estimate"),
    (GLOBAL_POSITION, "No valid global position estimate"),
    (LOCAL_ALT, "No valid altitude estimate"),
    (MISSION, "No mission available"),
    (OFFBOARD_SIGNAL, "No offboard signal"),
    (HOME_POSITION, "Home position not set"),
    (MANUAL_CONTROL, "No manual control input"),
)


@dataclass(frozen=True)
class Flags:
    """What the checks found (failsafe_flags_s, as "valid/present" booleans)."""

    local_position: bool = False
    local_position_relaxed: bool = False
    global_position: bool = False
    local_alt: bool = False
    offboard_signal: bool = False
    home_position: bool = False
    manual_control: bool = False
    gcs_link: bool = False
    px4: str = "1.14"  # the PX4 line whose mode requirements apply

    def ok(self, requirement: str) -> bool:
        """Whether ``requirement`` is met (PREVENT_ARMING only matters for arming)."""
        if requirement == MISSION:
            return False
        if requirement == PREVENT_ARMING:
            return True
        return bool(getattr(self, requirement))


def can_run(mode: M, flags: Flags) -> bool:
    """Every requirement of ``mode`` is met, manual control included (a mode switch or arming,
    ``modeCheck.cpp``; the failsafe's test is `failsafe.can_run`)."""
    return all(flags.ok(r) for r in requirements(mode, flags.px4))


def run_failures(mode: M, flags: Flags) -> list[str]:
    """modeCheck.cpp's texts for what stops ``mode`` from running."""
    return [ARM_REASONS[k][1] for k in run_failure_keys(mode, flags)]


def run_failure_keys(mode: M, flags: Flags) -> list[str]:
    """The requirements (``ARM_REASONS`` keys) of ``mode`` that ``flags`` do not meet."""
    reqs = requirements(mode, flags.px4)
    return [req for req, _ in REASONS if req in reqs and not flags.ok(req)]


def arm_failure_keys(mode: M, flags: Flags) -> list[str]:
    """``arm_failures`` as ``ARM_REASONS`` keys."""
    out = run_failure_keys(mode, flags)
    if PREVENT_ARMING in requirements(mode, flags.px4):
        out.append(PREVENT_ARMING)
    if not flags.gcs_link and not flags.manual_control:
        out.append("gcs_link")
    return out


def arm_failures(mode: M, flags: Flags) -> list[str]:
    """Why arming in ``mode`` is denied (empty when it is allowed): the mode's requirements
    (modeCheck.cpp), "Mode not suitable for arming" (mode_req_prevent_arming), and no way to
    command the vehicle (rcAndDataLinkCheck.cpp: neither RC nor a GCS link)."""
    return [ARM_REASONS[k][1] for k in arm_failure_keys(mode, flags)]


def reject_text(mode: M) -> str:
    """``Commander::printRejectMode``'s STATUSTEXT."""
    return f"Switching to {mode.px4_name} is currently not available"
