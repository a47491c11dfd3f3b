"""PX4 navigation states and how they appear in HEARTBEAT.custom_mode and DO_SET_MODE.

Follows ``src/modules/commander/px4_custom_mode.h`` (``get_px4_custom_mode``: main/sub mode of
each nav state; Descend shows as AUTO/LAND, Termination as MANUAL) and the mode names of
``src/modules/commander/ModeUtil/mode_requirements.cpp``/``nav_state_names`` (used in PX4's
"Switching to <name> is currently not available").
"""

from __future__ import annotations

import enum

# MAV_MODE_FLAG bits used by PX4 in HEARTBEAT.base_mode.
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_SAFETY_ARMED = 128

# PX4 main modes (px4_custom_mode.h).
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

# PX4 AUTO sub modes.
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6


class FlightMode(enum.Enum):
    """PX4 navigation states (vehicle_status NAVIGATION_STATE_*); value = nav state number."""

    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    MISSION = 3
    HOLD = 4  # AUTO_LOITER
    RTL = 5
    DESCEND = 12
    TERMINATION = 13
    OFFBOARD = 14
    STABILIZED = 15
    TAKEOFF = 17
    LAND = 18

    @property
    def main_sub(self) -> tuple[int, int]:
        """(main mode, sub mode) as in HEARTBEAT.custom_mode."""
        return _MAIN_SUB[self]

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: main << 16 | sub << 24."""
        main, sub = self.main_sub
        return (main << 16) | (sub << 24)

    @property
    def px4_name(self) -> str:
        """PX4's name of the mode (mode_util::nav_state_names)."""
        return _NAMES[self]

    @property
    def bit(self) -> int:
        """1 << nav state, as in PX4's mode requirement masks."""
        return 1 << self.value

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode | None:
        """The nav state DO_SET_MODE's (param2, param3) select (Commander.cpp), None when PX4
        has no such mode (AUTO with sub mode 0 selects Mission, as in PX4)."""
        main, sub = int(main), int(sub)
        if main == MAIN_AUTO:
            return _AUTO_SUB.get(sub if sub > 0 else SUB_AUTO_MISSION)
        return _BY_MAIN.get(main)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        """Decode HEARTBEAT.custom_mode (AUTO/LAND decodes as LAND)."""
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


_MAIN_SUB = {
    FlightMode.MANUAL: (MAIN_MANUAL, 0),
    FlightMode.ALTCTL: (MAIN_ALTCTL, 0),
    FlightMode.POSCTL: (MAIN_POSCTL, 0),
    FlightMode.MISSION: (MAIN_AUTO, SUB_AUTO_MISSION),
    FlightMode.HOLD: (MAIN_AUTO, SUB_AUTO_LOITER),
    FlightMode.RTL: (MAIN_AUTO, SUB_AUTO_RTL),
    FlightMode.DESCEND: (MAIN_AUTO, SUB_AUTO_LAND),
    FlightMode.TERMINATION: (MAIN_MANUAL, 0),
    FlightMode.OFFBOARD: (MAIN_OFFBOARD, 0),
    FlightMode.STABILIZED: (MAIN_STABILIZED, 0),
    FlightMode.TAKEOFF: (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    FlightMode.LAND: (MAIN_AUTO, SUB_AUTO_LAND),
}
_NAMES = {
    FlightMode.MANUAL: "Manual",
    FlightMode.ALTCTL: "Altitude",
    FlightMode.POSCTL: "Position",
    FlightMode.MISSION: "Mission",
    FlightMode.HOLD: "Hold",
    FlightMode.RTL: "Return",
    FlightMode.DESCEND: "Descend",
    FlightMode.TERMINATION: "Termination",
    FlightMode.OFFBOARD: "Offboard",
    FlightMode.STABILIZED: "Stabilized",
    FlightMode.TAKEOFF: "Takeoff",
    FlightMode.LAND: "Land",
}
_AUTO_SUB = {
    SUB_AUTO_TAKEOFF: FlightMode.TAKEOFF,
    SUB_AUTO_LOITER: FlightMode.HOLD,
    SUB_AUTO_MISSION: FlightMode.MISSION,
    SUB_AUTO_RTL: FlightMode.RTL,
    SUB_AUTO_LAND: FlightMode.LAND,
}
_BY_MAIN = {
    MAIN_MANUAL: FlightMode.MANUAL,
    MAIN_ALTCTL: FlightMode.ALTCTL,
    MAIN_POSCTL: FlightMode.POSCTL,
    MAIN_OFFBOARD: FlightMode.OFFBOARD,
    MAIN_STABILIZED: FlightMode.STABILIZED,
}


def base_mode(armed: bool) -> int:
    """HEARTBEAT.base_mode for PX4: custom mode enabled, plus SAFETY_ARMED when armed."""
    return MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)
