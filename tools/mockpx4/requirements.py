"""Mode requirements, "can run" / "can arm" and the reasons PX4 gives, for a multicopter.

Follows ``src/modules/commander/ModeUtil/mode_requirements.cpp`` (what each nav state needs),
``src/modules/commander/HealthAndArmingChecks/checks/modeCheck.cpp`` (a failing requirement
clears the mode's can-run and can-arm bits, with PX4's event text),
``checks/rcAndDataLinkCheck.cpp`` (no GCS link and no RC: nothing can arm),
``failsafe/framework.cpp`` ``modeCanRun`` and ``Commander::printRejectMode``.

Simplifications: angular velocity and attitude are always valid; there is no mission, so
Mission never runs; manual-control modes (Position, Altitude, Stabilized, Manual) need the RC
link (``mode_req_manual_control``), which PX4 v1.15 checks in ``modeCanRun``.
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

    def ok(self, requirement: str) -> bool:
        """Whether ``requirement`` is met (PREVENT_ARMING only matters for arming)."""
        if requirement == MISSION:
            return False
        if requirement == PREVENT_ARMING:
            return True
        return bool(getattr(self, requirement))


def can_run(mode: M, flags: Flags) -> bool:
    """``FailsafeBase::modeCanRun``: every requirement of ``mode`` is met."""
    return all(flags.ok(r) for r in REQUIREMENTS[mode])


def run_failures(mode: M, flags: Flags) -> list[str]:
    """modeCheck.cpp's texts for what stops ``mode`` from running."""
    reqs = REQUIREMENTS[mode]
    return [text for req, text in REASONS if req in reqs and not flags.ok(req)]


def arm_failures(mode: M, flags: Flags) -> list[str]:
    """Why arming in ``mode`` is denied (empty when it is allowed): the mode's requirements
    (modeCheck.cpp), "Mode not suitable for arming" (mode_req_prevent_arming), and no way to
    command the vehicle (rcAndDataLinkCheck.cpp: neither RC nor a GCS link)."""
    out = run_failures(mode, flags)
    if PREVENT_ARMING in REQUIREMENTS[mode]:
        out.append("Mode not suitable for arming")
    if not flags.gcs_link and not flags.manual_control:
        out.append("No connection to the ground control station")
    return out


def reject_text(mode: M) -> str:
    """``Commander::printRejectMode``'s STATUSTEXT."""
    return f"Switching to {mode.px4_name} is currently not available"
