"""PX4 flight modes as they appear in HEARTBEAT.custom_mode and DO_SET_MODE."""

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
    """The PX4 modes the mock autopilot flies; value = (main mode, sub mode)."""

    POSCTL = (MAIN_POSCTL, 0)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    RTL = (MAIN_AUTO, SUB_AUTO_RTL)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: main << 16 | sub << 24."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode | None:
        """The mode for DO_SET_MODE's (param2, param3), None when not flown by the mock."""
        main, sub = int(main), int(sub)
        if main != MAIN_AUTO:
            sub = 0
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        """Decode HEARTBEAT.custom_mode."""
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def base_mode(armed: bool) -> int:
    """HEARTBEAT.base_mode for PX4: custom mode enabled, plus SAFETY_ARMED when armed."""
    return MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)
