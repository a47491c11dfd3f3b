"""The telemetry messages of the mock autopilot, built from its state (pymavlink, MAVLink 2)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .autopilot import Autopilot
from .link import mavlink
from .modes import FlightMode, base_mode

S = mavlink  # MAVLink enums

PX4_VERSIONS = {
    "1.14": (1 << 24) | (14 << 16) | (0 << 8) | 255,  # v1.14.0 official
    "1.17": (1 << 24) | (17 << 16) | (0 << 8) | 0,
}  # v1.17.0 dev (main, 2026)
"""AUTOPILOT_VERSION flight_sw_version per PX4 line followed: major, minor, patch, type (255
official, 0 dev), as PX4's `version.c` packs it."""
EARTH_RADIUS_M = 6_378_137.0


class Messages:
    """One builder per message; ``mav`` is the pymavlink encoder, ``boot_ms()`` the clock."""

    def __init__(self, mav, ap: Autopilot, boot_ms: Callable[[], int]) -> None:
        self.mav = mav
        self.ap = ap
        self.boot_ms = boot_ms

    def heartbeat(self):
        """HEARTBEAT (``streams/HEARTBEAT.hpp``): STANDBY disarmed, ACTIVE armed, CRITICAL in
        a failsafe."""
        cm = self.ap.commander
        status = S.MAV_STATE_ACTIVE if cm.armed else S.MAV_STATE_STANDBY
        if cm.armed and cm.in_failsafe:
            status = S.MAV_STATE_CRITICAL
        if cm.mode == FlightMode.TERMINATION:  # streams/HEARTBEAT.hpp: system_status overrides
            status = S.MAV_STATE_FLIGHT_TERMINATION
        return self.mav.heartbeat_encode(
            S.MAV_TYPE_QUADROTOR,
            S.MAV_AUTOPILOT_PX4,
            base_mode(cm.armed),
            cm.mode.custom_mode,
            status,
        )

    def health_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) as PX4's SYS_STATUS stream
        (``src/modules/mavlink/streams/SYS_STATUS.hpp``) fills them from the health report:
        a component is present when detected, healthy without errors or warnings, enabled when
        present or unhealthy; the local position estimate is XY_POSITION_CONTROL; there is no
        VISION_POSITION bit; PREARM_CHECK is a health bit only, set when the current nav state
        can arm (``can_arm_mode_flags``)."""
        ap = self.ap
        cm = ap.commander
        fixed = (
            S.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S.MAV_SYS_STATUS_SENSOR_3D_MAG
            | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | S.MAV_SYS_STATUS_AHRS
            | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | S.MAV_SYS_STATUS_SENSOR_BATTERY
        )
        optional = (
            S.MAV_SYS_STATUS_SENSOR_GPS  # no receiver in the lab
            | S.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
            | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        )
        present = fixed
        if cm.links.rc:
            present |= S.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        if ap.est.xy_valid:
            present |= S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        health = fixed | optional
        if ap.battery.remaining <= 0.15:  # BAT_LOW_THR: a warning makes it unhealthy
            health &= ~S.MAV_SYS_STATUS_SENSOR_BATTERY
        enabled = present | ((fixed | optional) & ~health)
        if cm.can_arm_now():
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
        """LOCAL_POSITION_NED of the estimate (EKF frame), None unless the horizontal position
        is valid (``streams/LOCAL_POSITION_NED.hpp`` sends only when xy_valid; MAVSDK infers
        local position health from it)."""
        est = self.ap.est
        if not est.xy_valid:
            return None
        p, v = est.pos, est.vel
        if not np.all(np.isfinite(p)):
            p = np.where(np.isfinite(p), p, 0.0)
        return self.mav.local_position_ned_encode(
            self.boot_ms(),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def position_target_local_ned(self):
        """POSITION_TARGET_LOCAL_NED (``streams/POSITION_TARGET_LOCAL_NED.hpp``): the position
        controller's setpoint, uORB vehicle_local_position_setpoint, which
        ``mc_pos_control/PositionControl`` fills from its input (``getLocalPositionSetpoint``):
        in Offboard the GCS's last setpoint, in any other mode the setpoint of that mode (Hold's
        and Position's latched point, Land's descent). Frame LOCAL_NED (EKF frame); a field that
        is not finite is flagged in type_mask. None while disarmed (no controller output).
        Simplification: the velocity fields carry the target's velocity (feed-forward); PX4
        reports the velocity setpoint after its position loop."""
        tgt = self.ap.target
        if tgt is None:
            return None
        nan3 = (math.nan,) * 3

        def vec(v):
            return nan3 if v is None else tuple(float(x) for x in v)

        pos, vel, acc = vec(tgt.pos), vec(tgt.vel), vec(tgt.acc)
        yaw = math.nan if tgt.yaw is None else float(tgt.yaw)
        mask = 0
        for i, x in enumerate((*pos, *vel, *acc)):  # POSITION_TARGET_TYPEMASK_*_IGNORE bits 0-8
            if not math.isfinite(x):
                mask |= 1 << i
        if not math.isfinite(yaw):
            mask |= S.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        mask |= S.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        return self.mav.position_target_local_ned_encode(
            self.boot_ms(), S.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, yaw, math.nan
        )

    def attitude_quaternion(self):
        """The EKF's attitude (its heading may differ from the truth)."""
        st = self.ap.sim.state
        q = [float(x) for x in self.ap.attitude_q()]
        w = [float(x) for x in st.omega]
        return self.mav.attitude_quaternion_encode(self.boot_ms(), *q, *w)

    def attitude(self):
        st = self.ap.sim.state
        w, x, y, z = (float(v) for v in self.ap.attitude_q())
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        om = [float(v) for v in st.omega]
        return self.mav.attitude_encode(self.boot_ms(), roll, pitch, yaw, *om)

    def extended_sys_state(self):
        return self.mav.extended_sys_state_encode(
            S.MAV_VTOL_STATE_UNDEFINED, self.ap.commander.landed_state
        )

    def _geo(self, p) -> tuple[float, float, float]:
        """(lat, lon [deg], alt AMSL [m]) of EKF-frame NED ``p`` from the EKF origin (flat
        earth, as PX4's map projection near the origin)."""
        lat0, lon0, alt0 = self.ap.commander.origin
        lat = lat0 + math.degrees(p[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(p[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - float(p[2])

    def home_position(self):
        """HOME_POSITION, None until home has a global position (``streams/HOME_POSITION.hpp``
        sends only with valid_hpos: an EKF origin is needed without GPS)."""
        cm = self.ap.commander
        if not (cm.home_set and cm.global_origin):
            return None
        h = cm.home
        lat, lon, alt = self._geo(h)
        q = [math.cos(cm.home_yaw / 2), 0.0, 0.0, math.sin(cm.home_yaw / 2)]
        return self.mav.home_position_encode(
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            float(h[0]),
            float(h[1]),
            float(h[2]),
            q,
            0.0,
            0.0,
            0.0,
            int(self.ap.t * 1e6),
        )

    def global_position_int(self):
        """GLOBAL_POSITION_INT, None without a global position (EKF origin + valid local
        position; ``streams/GLOBAL_POSITION_INT.hpp``)."""
        cm = self.ap.commander
        est = self.ap.est
        if not (cm.global_origin and est.xy_valid and est.z_valid):
            return None
        lat, lon, alt = self._geo(est.pos)
        rel = (float(cm.home[2]) if cm.home_set else 0.0) - float(est.pos[2])
        v = est.vel
        hdg = round(math.degrees(est.yaw) % 360.0 * 100) % 36000
        return self.mav.global_position_int_encode(
            self.boot_ms(),
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            int(rel * 1000),
            int(v[0] * 100),
            int(v[1] * 100),
            int(v[2] * 100),
            hdg,
        )

    def gps_global_origin(self):
        """GPS_GLOBAL_ORIGIN, None until an origin is set (``streams/GPS_GLOBAL_ORIGIN.hpp``).
        release/1.14 never sends it without GPS: the stream needs vehicle_local_position's
        xy_global and z_global, which that line's EKF2 does not set from a
        SET_GPS_GLOBAL_ORIGIN alone (measured on PX4 SITL: accepted, never reported)."""
        cm = self.ap.commander
        if not cm.origin_set or self.ap.px4 == "1.14":
            return None
        lat, lon, alt = cm.origin
        return self.mav.gps_global_origin_encode(
            int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(self.ap.t * 1e6)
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
            PX4_VERSIONS[self.ap.px4],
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
