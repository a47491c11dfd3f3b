"""A PX4-like cascaded multicopter controller (PX4 v1.14 mc_pos_control, mc_att_control,
mc_rate_control, control_allocator), all loops at one rate, PX4 parameter names and units.

position P -> velocity PID (acceleration feed-forward, tilt and thrust limits, PX4's
anti-windup) -> thrust vector + yaw -> attitude (quaternion, reduced/full with MC_YAW_WEIGHT)
-> body rates (PID on rate error, D on filtered angular acceleration) -> normalized torque and
thrust -> pseudo-inverse mixer normalized as PX4's ControlAllocationPseudoInverse, with
sequential desaturation (airmode off) -> motor thrust fractions u in [0, 1].

Simplifications against PX4, stated: no hover-thrust estimator (MPC_USE_HTE is listed but the
airframe default of MPC_THR_HOVER is the vehicle's true hover throttle and the vertical velocity
integrator absorbs the rest); no gyro low-pass (IMU_GYRO_CUTOFF) or notch filters; offboard
setpoints reach the position controller unsmoothed, as in PX4 offboard (no jerk-limited
trajectory, so MPC_ACC_HOR* do not act here; the acceleration limit is the tilt limit
g tan(MPC_TILTMAX_AIR) and the thrust limits); the land detector is a ground-contact flag.
"""

from __future__ import annotations

import math

import numpy as np

from .frames import dcm_to_quat, yaw_of

G = 9.80665  # PX4 CONSTANTS_ONE_G


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross is slow for single vectors)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def _zero_nan(v: np.ndarray) -> np.ndarray:
    return np.where(np.isnan(v), 0.0, v)


def _qmul(a: tuple, b: tuple) -> tuple:
    """Hamilton product of float 4-tuples w x y z."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qconj(a: tuple) -> tuple:
    return (a[0], -a[1], -a[2], -a[3])


def _constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: float) -> np.ndarray:
    """PX4 ControlMath::constrainXY: v0 + s v1 limited to vmax, prioritizing v0 (2,)."""
    v = v0 + v1
    if math.hypot(v[0], v[1]) <= vmax:
        return v
    n0 = float(math.hypot(v0[0], v0[1]))
    if n0 >= vmax:
        return v0 / n0 * vmax
    if abs(math.hypot(v1[0], v1[1])) < 1e-3:
        return v0 / max(n0, 1e-6) * vmax
    # solve |v0 + s v1| = vmax for s in [0, 1]
    a = float(v1 @ v1)
    b = 2.0 * float(v0 @ v1)
    c = float(v0 @ v0) - vmax * vmax
    s = (-b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a)
    return v0 + s * v1


def _limit_tilt(body_z: np.ndarray, max_angle: float) -> np.ndarray:
    """PX4 ControlMath::limitTilt against world up (0, 0, 1) (NED "up" of -thrust)."""
    dot = max(min(float(body_z[2]), 1.0), -1.0)
    angle = math.acos(dot)
    if angle <= max_angle:
        return body_z
    rejection = body_z - dot * np.array([0.0, 0.0, 1.0])
    n = float(_norm(rejection))
    if n < 1e-9:
        rejection = np.array([1.0, 0.0, 0.0])
        n = 1.0
    out = math.cos(max_angle) * np.array([0.0, 0.0, 1.0]) + math.sin(max_angle) * rejection / n
    return out


def _quat_between(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """PX4 Quaternion(src, dst): shortest rotation taking unit vector src to dst."""
    cr = _cross(src, dst)
    dt = float(src @ dst)
    if _norm(cr) < 1e-6 and dt < 0:
        a = np.abs(src)
        axis = np.eye(3)[int(np.argmin(a))]
        cr = _cross(src, axis)
        q = np.array([0.0, *cr])
    else:
        q = np.array([dt + math.sqrt(float(src @ src) * float(dst @ dst)), *cr])
    return q / _norm(q)


def _bodyz_to_quat(body_z: np.ndarray, yaw: float) -> np.ndarray:
    """PX4 ControlMath::bodyzToAttitude: attitude with body z axis `body_z` and heading yaw."""
    y_c = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    body_x = _cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = -body_x
    if abs(body_z[2]) < 1e-6:
        body_x = np.array([0.0, 0.0, 1.0])
    body_x /= _norm(body_x)
    body_y = _cross(body_z, body_x)
    return dcm_to_quat(np.column_stack([body_x, body_y, body_z]))


def px4_mixer(rotor_pos: np.ndarray, yaw_dir: np.ndarray, km_ratio: float) -> np.ndarray:
    """Normalized mix matrix (n, 4) columns roll, pitch, yaw, thrust, as PX4's allocator.

    Effectiveness per unit rotor thrust (FRD): roll -y_i, pitch x_i, yaw yaw_dir_i k_m/k_eta,
    thrust -1; pseudo-inverse; roll/pitch columns scaled by
    sqrt(|col|^2 / (n_nonzero / 2)) (shared), yaw by its max, thrust so that each entry is 1.
    """
    B = np.vstack([-rotor_pos[:, 1], rotor_pos[:, 0], yaw_dir * km_ratio, -np.ones(len(yaw_dir))])
    mix = np.linalg.pinv(B)
    nz_r = np.count_nonzero(np.abs(mix[:, 0]) > 1e-3)
    nz_p = np.count_nonzero(np.abs(mix[:, 1]) > 1e-3)
    s_r = math.sqrt(float(mix[:, 0] @ mix[:, 0]) / (nz_r / 2.0))
    s_p = math.sqrt(float(mix[:, 1] @ mix[:, 1]) / (nz_p / 2.0))
    s_rp = max(s_r, s_p)
    out = mix.copy()
    out[:, 0] /= s_rp
    out[:, 1] /= s_rp
    out[:, 2] /= np.max(mix[:, 2])
    out[:, 3] = -mix[:, 3] / np.mean(-mix[:, 3])  # positive: u = thrust * 1 + ...
    return out


def _desaturation_gain(u: np.ndarray, d: np.ndarray, hi: float = 1.0) -> float:
    """PX4 computeDesaturationGain: k_min + k_max over outputs outside [0, hi] along d."""
    if u.min() >= 0.0 and u.max() <= hi:
        return 0.0
    ok = np.abs(d) > 1e-7
    k_lo = np.where((u < 0.0) & ok, -u / np.where(ok, d, 1.0), np.nan)
    k_hi = np.where((u > hi) & ok, (hi - u) / np.where(ok, d, 1.0), np.nan)
    k = np.concatenate([k_lo, k_hi])
    k = k[~np.isnan(k)]
    if k.size == 0:
        return 0.0
    return min(0.0, float(k.min())) + max(0.0, float(k.max()))


def _desaturate(u: np.ndarray, d: np.ndarray, reduce_only: bool = False, hi: float = 1.0):
    """PX4 desaturateActuators (two passes, the second halved); `reduce_only`: gain <= 0."""
    g = _desaturation_gain(u, d, hi)
    if g == 0.0 or (reduce_only and g > 0.0):
        return u
    u = u + g * d
    g = _desaturation_gain(u, d, hi)
    return u + 0.5 * g * d


class MulticopterController:
    """State of the cascade; `update` runs all loops once and returns motor fractions (n,)."""

    def __init__(self, params: dict, mix: np.ndarray, dt: float):
        self.params = params
        self.mix = mix
        self.dt = dt
        self.reset()
        self.reload()

    def reset(self) -> None:
        """Zero integrators and filters (on arming and while landed)."""
        self.vel_int = np.zeros(3)
        self.rate_int = np.zeros(3)
        self.vel_prev = None
        self.vel_dot = np.zeros(3)
        self.rate_prev = None
        self.ang_acc = np.zeros(3)
        self.yaw_torque_f = 0.0
        self.saturated = False
        self.thrust_sp = np.zeros(3)
        self.q_sp = np.array([1.0, 0.0, 0.0, 0.0])
        self.rate_sp = np.zeros(3)
        self.torque_sp = np.zeros(3)

    def reload(self) -> None:
        """Recompute gains from `params` (call after a parameter change)."""
        p = self.params
        self.pos_p = np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]])
        self.vel_p = np.array([p["MPC_XY_VEL_P_ACC"]] * 2 + [p["MPC_Z_VEL_P_ACC"]])
        self.vel_i = np.array([p["MPC_XY_VEL_I_ACC"]] * 2 + [p["MPC_Z_VEL_I_ACC"]])
        self.vel_d = np.array([p["MPC_XY_VEL_D_ACC"]] * 2 + [p["MPC_Z_VEL_D_ACC"]])
        self.vel_max_xy = p["MPC_XY_VEL_MAX"]
        self.vel_max_up = p["MPC_Z_VEL_MAX_UP"]
        self.vel_max_dn = p["MPC_Z_VEL_MAX_DN"]
        self.tilt_max = math.radians(p["MPC_TILTMAX_AIR"])
        self.thr_min = p["MPC_THR_MIN"]
        self.thr_max = p["MPC_THR_MAX"]
        self.thr_hover = p["MPC_THR_HOVER"]
        self.thr_xy_marg = p["MPC_THR_XY_MARG"]
        self.decouple = p["MPC_ACC_DECOUPLE"] > 0.5
        self.veld_alpha = self._alpha(p["MPC_VELD_LP"])
        yaw_w = min(max(p["MC_YAW_WEIGHT"], 0.0), 1.0)
        self.yaw_w = yaw_w
        self.att_p = np.array([p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]])
        if yaw_w > 1e-4:
            self.att_p[2] /= yaw_w
        self.rate_max = np.radians(
            [p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]]
        )
        k = np.array([p["MC_ROLLRATE_K"], p["MC_PITCHRATE_K"], p["MC_YAWRATE_K"]])
        self.rate_p = k * np.array([p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]])
        self.rate_i = k * np.array([p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]])
        self.rate_d = k * np.array([p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]])
        self.rate_ff = np.array([p["MC_ROLLRATE_FF"], p["MC_PITCHRATE_FF"], p["MC_YAWRATE_FF"]])
        self.rate_int_lim = np.array([p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]])
        self.dgyro_alpha = self._alpha(p["IMU_DGYRO_CUTOFF"])
        self.yaw_tq_alpha = self._alpha(p["MC_YAW_TQ_CUTOFF"])

    def _alpha(self, cutoff_hz: float) -> float:
        """First-order low-pass coefficient at this rate; 1 (no filter) for cutoff 0."""
        if cutoff_hz <= 0:
            return 1.0
        rc = 1.0 / (2 * math.pi * cutoff_hz)
        return self.dt / (rc + self.dt)

    # ------------------------------------------------------------------ position / velocity
    def position_velocity(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        pos_sp: np.ndarray,
        vel_sp_ff: np.ndarray,
        acc_sp_ff: np.ndarray,
        landed: bool,
    ) -> np.ndarray:
        """PX4 PositionControl::update: returns the thrust vector setpoint (3,) NED, normalized.

        NaN entries in the setpoints mean "not controlled" exactly as in PX4 (addIfNotNan).
        """
        dt = self.dt
        # velocity derivative for the D term (MPC_VELD_LP)
        if self.vel_prev is None:
            self.vel_prev = vel.copy()
        raw = (vel - self.vel_prev) / dt
        self.vel_prev = vel.copy()
        self.vel_dot += self.veld_alpha * (raw - self.vel_dot)

        # _positionControl
        vel_sp_pos = (pos_sp - pos) * self.pos_p
        vel_sp = np.where(np.isnan(vel_sp_ff), vel_sp_pos, vel_sp_ff + _zero_nan(vel_sp_pos))
        vel_sp = np.where(np.isnan(vel_sp_ff) & np.isnan(vel_sp_pos), np.nan, vel_sp)
        vsp_pos0 = _zero_nan(vel_sp_pos)
        vel_sp_xy = _constrain_xy(
            vsp_pos0[:2], _zero_nan(vel_sp[:2] - vsp_pos0[:2]), self.vel_max_xy
        )
        vel_nan = np.isnan(vel_sp)
        vel_sp = np.array([vel_sp_xy[0], vel_sp_xy[1], vel_sp[2]])
        vel_sp[vel_nan] = np.nan
        vel_sp[2] = min(max(vel_sp[2], -self.vel_max_up), self.vel_max_dn)
        # an axis with neither position nor velocity setpoint is acceleration-controlled if it
        # has an acceleration setpoint (as PX4), else it holds zero velocity (PX4's failsafe)
        acc_only = np.isnan(vel_sp) & ~np.isnan(acc_sp_ff)
        vel_sp = _zero_nan(vel_sp)

        # _velocityControl
        self.vel_int[2] = min(max(self.vel_int[2], -G), G)
        vel_err = vel_sp - vel
        acc_sp_vel = vel_err * self.vel_p + self.vel_int - self.vel_dot * self.vel_d
        acc_sp_vel[acc_only] = 0.0
        vel_err[acc_only] = 0.0
        acc_sp = np.where(np.isnan(acc_sp_ff), acc_sp_vel, acc_sp_ff + acc_sp_vel)

        # _accelerationControl
        z_specific = -G if self.decouple else -G + acc_sp[2]
        body_z = np.array([-acc_sp[0], -acc_sp[1], -z_specific])
        body_z /= _norm(body_z)
        body_z = _limit_tilt(body_z, self.tilt_max)
        thrust_ned_z = acc_sp[2] * (self.thr_hover / G) - self.thr_hover
        cos_ned_body = float(body_z[2])
        collective = min(thrust_ned_z / cos_ned_body, -self.thr_min)
        thr_sp = body_z * collective

        # anti-windup vertical
        if (thr_sp[2] >= -self.thr_min and vel_err[2] >= 0.0) or (
            thr_sp[2] <= -self.thr_max and vel_err[2] <= 0.0
        ):
            vel_err[2] = 0.0
        # vertical priority with horizontal margin
        thr_xy = thr_sp[:2].copy()
        thr_xy_norm = float(math.hypot(thr_xy[0], thr_xy[1]))
        thr_max2 = self.thr_max**2
        alloc_h = min(thr_xy_norm, self.thr_xy_marg)
        thr_z_max2 = thr_max2 - alloc_h**2
        thr_sp[2] = max(thr_sp[2], -math.sqrt(max(thr_z_max2, 0.0)))
        thr_max_xy2 = thr_max2 - thr_sp[2] ** 2
        thr_max_xy = math.sqrt(thr_max_xy2) if thr_max_xy2 > 0 else 0.0
        if thr_xy_norm > thr_max_xy:
            thr_sp[:2] = thr_xy / thr_xy_norm * thr_max_xy
        # tracking anti-windup horizontal
        acc_xy_produced = thr_sp[:2] * (G / self.thr_hover)
        arw_gain = 2.0 / self.vel_p[0]
        acc_xy = acc_sp[:2]
        acc_lim = (
            acc_xy_produced if (acc_xy @ acc_xy) > (acc_xy_produced @ acc_xy_produced) else acc_xy
        )
        vel_err[:2] = vel_err[:2] - arw_gain * (acc_xy - acc_lim)
        if not landed:
            self.vel_int += _zero_nan(vel_err) * self.vel_i * dt
        self.thrust_sp = thr_sp
        return thr_sp

    # ------------------------------------------------------------------ attitude
    def attitude(self, q: np.ndarray, thr_sp: np.ndarray, yaw_sp: float) -> np.ndarray:
        """Thrust vector + yaw -> attitude setpoint -> body rate setpoint (3,) rad/s (PX4
        AttitudeControl::update; quaternions as float tuples for speed)."""
        body_z = -thr_sp / max(_norm(thr_sp), 1e-9)
        qd = tuple(_bodyz_to_quat(body_z, yaw_sp).tolist())
        self.q_sp = np.array(qd)
        qc = tuple(q.tolist())
        w, x, y, z = qc
        e_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        qd_red = tuple(_quat_between(e_z, body_z).tolist())
        if abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5:
            qd_red = qd
        else:
            qd_red = _qmul(qd_red, qc)
        q_mix = _qmul(_qconj(qd_red), qd)
        if q_mix[0] < 0:
            q_mix = tuple(-v for v in q_mix)
        q0 = min(max(q_mix[0], -1.0), 1.0)
        q3 = min(max(q_mix[3], -1.0), 1.0)
        yw = self.yaw_w
        q_yaw = (math.cos(yw * math.acos(q0)), 0.0, 0.0, math.sin(yw * math.asin(q3)))
        qe = _qmul(_qconj(qc), _qmul(qd_red, q_yaw))
        sign = 2.0 if qe[0] >= 0 else -2.0
        rate_sp = np.array([sign * qe[1], sign * qe[2], sign * qe[3]]) * self.att_p
        rate_sp = np.clip(rate_sp, -self.rate_max, self.rate_max)
        self.rate_sp = rate_sp
        return rate_sp

    # ------------------------------------------------------------------ rates + mixer
    def rates(self, omega: np.ndarray, rate_sp: np.ndarray, landed: bool) -> np.ndarray:
        """PX4 RateControl::update: normalized torque setpoint (3,)."""
        dt = self.dt
        if self.rate_prev is None:
            self.rate_prev = omega.copy()
        raw = (omega - self.rate_prev) / dt
        self.rate_prev = omega.copy()
        self.ang_acc += self.dgyro_alpha * (raw - self.ang_acc)
        err = rate_sp - omega
        torque = self.rate_p * err + self.rate_int - self.rate_d * self.ang_acc
        torque += self.rate_ff * rate_sp
        if not landed and not self.saturated:
            i_factor = err / math.radians(400.0)
            i_factor = np.maximum(0.0, 1.0 - i_factor * i_factor)
            self.rate_int = np.clip(
                self.rate_int + i_factor * self.rate_i * err * dt,
                -self.rate_int_lim,
                self.rate_int_lim,
            )
        # MC_YAW_TQ_CUTOFF low-pass on the yaw torque
        self.yaw_torque_f += self.yaw_tq_alpha * (torque[2] - self.yaw_torque_f)
        torque[2] = self.yaw_torque_f
        self.torque_sp = torque
        return torque

    def allocate(self, torque: np.ndarray, thrust: float) -> np.ndarray:
        """PX4 sequential desaturation, airmode off (mixAirmodeDisabled + mixYaw): u (n,)."""
        m = self.mix
        u = m[:, 3] * thrust + m[:, 0] * torque[0] + m[:, 1] * torque[1]
        u = _desaturate(u, m[:, 3], reduce_only=True)  # only ever reduce thrust
        u = _desaturate(u, m[:, 0])
        u = _desaturate(u, m[:, 1])
        u = u + m[:, 2] * torque[2]
        u = _desaturate(u, m[:, 2], hi=1.15)  # yaw margin MINIMUM_YAW_MARGIN = 0.15
        u = _desaturate(u, m[:, 3], reduce_only=True)
        self.saturated = bool(np.any(u < -1e-6) or np.any(u > 1.0 + 1e-6))
        return np.clip(u, 0.0, 1.0)

    def update(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        q: np.ndarray,
        omega: np.ndarray,
        pos_sp: np.ndarray,
        vel_sp: np.ndarray,
        acc_sp: np.ndarray,
        yaw_sp: float,
        landed: bool,
    ) -> np.ndarray:
        """Run the whole cascade once; motor thrust fractions u (n,) in [0, 1]."""
        if landed:
            self.reset()
            self.vel_prev = vel.copy()
            self.rate_prev = omega.copy()
            return np.zeros(self.mix.shape[0])
        thr_sp = self.position_velocity(pos, vel, pos_sp, vel_sp, acc_sp, landed)
        if math.isnan(yaw_sp):
            yaw_sp = yaw_of(q)
        rate_sp = self.attitude(q, thr_sp, yaw_sp)
        torque = self.rates(omega, rate_sp, landed)
        return self.allocate(torque, float(_norm(thr_sp)))
