"""The telemetry messages of the mock autopilot, built from its state (pymavlink, MAVLink 2)."""

from __future__ import annotations

import math
from collections.abc import Callable

from .autopilot import Autopilot
from .link import mavlink
from .modes import base_mode

S = mavlink  # MAVLink enums

# A made-up lab origin for HOME_POSITION's geodetic fields (PX4 SITL's default).
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 488.0
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0 official
EARTH_RADIUS_M = 6_378_137.0


class Messages:
    """One builder per message; ``mav`` is the pymavlink encoder, ``boot_ms()`` the clock."""

    def __init__(self, mav, ap: Autopilot, boot_ms: Callable[[], int]) -> None:
        self.mav = mav
        self.ap = ap
        self.boot_ms = boot_ms

    def heartbeat(self):
        cm = self.ap.commander
        status = S.MAV_STATE_ACTIVE if cm.armed else S.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            S.MAV_TYPE_QUADROTOR,
            S.MAV_AUTOPILOT_PX4,
            base_mode(cm.armed),
            cm.mode.custom_mode,
            status,
        )

    def health_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health): the position source is VISION_POSITION when
        EKF2_EV_CTRL fuses vision (GPS otherwise, standing for "truth plus noise"), healthy while
        the estimate is valid; PREARM_CHECK healthy when arming would be accepted (or armed)."""
        base = (
            S.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S.MAV_SYS_STATUS_SENSOR_3D_MAG
            | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | S.MAV_SYS_STATUS_AHRS
            | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | S.MAV_SYS_STATUS_SENSOR_BATTERY
        )
        vision = self.ap.vision_required
        pos_bit = S.MAV_SYS_STATUS_SENSOR_VISION_POSITION if vision else S.MAV_SYS_STATUS_SENSOR_GPS
        present = base | pos_bit | S.MAV_SYS_STATUS_PREARM_CHECK
        enabled = present
        health = base
        if self.ap.est_valid:
            health |= pos_bit
        if self.ap.est_valid or self.ap.commander.armed:
            health |= S.MAV_SYS_STATUS_PREARM_CHECK
        return present, enabled, health

    def sys_status(self):
        present, enabled, health = self.health_bits()
        b = self.ap.battery
        return self.mav.sys_status_encode(
            present,
            enabled,
            health,
            250,
            int(b.voltage * 1000),
            int(b.current * 100),
            round(b.remaining * 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def battery_status(self):
        b = self.ap.battery
        cell_mv = int(b.voltage / b.cells * 1000)
        volts = [cell_mv] * b.cells + [65535] * (10 - b.cells)
        rem = b.remaining
        state = (
            S.MAV_BATTERY_CHARGE_STATE_OK
            if rem > 0.25
            else S.MAV_BATTERY_CHARGE_STATE_LOW
            if rem > 0.1
            else S.MAV_BATTERY_CHARGE_STATE_CRITICAL
        )
        return self.mav.battery_status_encode(
            0,
            S.MAV_BATTERY_FUNCTION_ALL,
            S.MAV_BATTERY_TYPE_LIPO,
            2500,
            volts,
            int(b.current * 100),
            int(b.consumed_mah),
            -1,
            round(rem * 100),
            0,
            state,
        )

    def local_position_ned(self):
        """LOCAL_POSITION_NED of the estimate, None while it is invalid (as PX4: no message
        without a valid local position; MAVSDK infers local position health from it)."""
        if not self.ap.est_valid:
            return None
        p, v = self.ap.est_pos, self.ap.est_vel
        return self.mav.local_position_ned_encode(
            self.boot_ms(),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def attitude_quaternion(self):
        st = self.ap.sim.state
        q = [float(x) for x in st.q]
        w = [float(x) for x in st.omega]
        return self.mav.attitude_quaternion_encode(self.boot_ms(), *q, *w)

    def attitude(self):
        st = self.ap.sim.state
        w, x, y, z = (float(v) for v in st.q)
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        om = [float(v) for v in st.omega]
        return self.mav.attitude_encode(self.boot_ms(), roll, pitch, yaw, *om)

    def extended_sys_state(self):
        return self.mav.extended_sys_state_encode(
            S.MAV_VTOL_STATE_UNDEFINED, self.ap.commander.landed_state
        )

    def home_position(self):
        h = self.ap.commander.home
        lat = HOME_LAT_DEG + math.degrees(h[0] / EARTH_RADIUS_M)
        lon = HOME_LON_DEG + math.degrees(
            h[1] / (EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT_DEG)))
        )
        q = [
            math.cos(self.ap.commander.home_yaw / 2),
            0.0,
            0.0,
            math.sin(self.ap.commander.home_yaw / 2),
        ]
        return self.mav.home_position_encode(
            int(lat * 1e7),
            int(lon * 1e7),
            int((HOME_ALT_M - h[2]) * 1000),
            float(h[0]),
            float(h[1]),
            float(h[2]),
            q,
            0.0,
            0.0,
            0.0,
            int(self.ap.t * 1e6),
        )

    def autopilot_version(self):
        caps = (
            S.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | S.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | S.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | S.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        return self.mav.autopilot_version_encode(
            caps,
            PX4_VERSION,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x4D4F434B50583401,
            [0] * 18,
        )
