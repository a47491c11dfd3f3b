"""A PX4-like cascaded multicopter controller (PX4 v1.14 mc_pos_control, mc_att_control,
mc_rate_control, control_allocator), all loops at one rate, PX4 parameter names and units.

position P -> velocity PID (acceleration feed-forward, tilt and thrust limits, PX4's
anti-windup) -> thrust vector + yaw -> attitude (quaternion, reduced/full with MC_YAW_WEIGHT)
-> body rates (PID on rate error, D on filtered angular acceleration) -> normalized torque and
thrust -> pseudo-inverse mixer normalized as PX4's ControlAllocationPseudoInverse, with
sequential desaturation (airmode off) -> motor thrust fractions u in [0, 1].

With PX4's hover thrust estimator (MPC_USE_HTE, HTE_*). Simplifications against PX4, stated:
no gyro low-pass (IMU_GYRO_CUTOFF) or notch filters; the estimator input is the vehicle state
(plus configured noise) instead of EKF2; offboard setpoints reach the position controller
unsmoothed, as in PX4 offboard (no jerk-limited trajectory, so MPC_ACC_HOR* do not act here; the
acceleration limit is the tilt limit g tan(MPC_TILTMAX_AIR) and the thrust limits); no takeoff
ramp (MPC_TKO_RAMP_T); the land detector is ground contact without a climb setpoint.
"""

from __future__ import annotations

import math

import numpy as np

from .frames import yaw_of

G = 9.80665  # PX4 CONSTANTS_ONE_G


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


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


def _constrain_xy2(x0: float, y0: float, x1: float, y1: float, vmax: float):
    """PX4 ControlMath::constrainXY on floats: (x0, y0) + s (x1, y1) limited to vmax."""
    x, y = x0 + x1, y0 + y1
    if math.hypot(x, y) <= vmax:
        return x, y
    n0 = math.hypot(x0, y0)
    if n0 >= vmax:
        return x0 / n0 * vmax, y0 / n0 * vmax
    if math.hypot(x1, y1) < 1e-3:
        n0 = max(n0, 1e-6)
        return x0 / n0 * vmax, y0 / n0 * vmax
    a = x1 * x1 + y1 * y1
    b = 2.0 * (x0 * x1 + y0 * y1)
    c = x0 * x0 + y0 * y0 - vmax * vmax
    sc = (-b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a)
    return x0 + sc * x1, y0 + sc * y1


def _limit_tilt3(x: float, y: float, z: float, max_angle: float):
    """PX4 ControlMath::limitTilt of unit vector (x, y, z) against (0, 0, 1), on floats."""
    dot = max(min(z, 1.0), -1.0)
    if math.acos(dot) <= max_angle:
        return x, y, z
    rx, ry = x, y  # rejection from (0, 0, 1): (x, y, z - dot) = (x, y, 0)
    n = math.hypot(rx, ry)
    if n < 1e-9:
        rx, ry, n = 1.0, 0.0, 1.0
    sa = math.sin(max_angle)
    return sa * rx / n, sa * ry / n, math.cos(max_angle)


def _quat_between(src, dst) -> tuple:
    """PX4 Quaternion(src, dst): shortest rotation taking unit vector src to dst (floats)."""
    sx, sy, sz = src
    dx, dy, dz = dst
    cx, cy, cz = sy * dz - sz * dy, sz * dx - sx * dz, sx * dy - sy * dx
    dt = sx * dx + sy * dy + sz * dz
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-6 and dt < 0:
        a = (abs(sx), abs(sy), abs(sz))
        axis = [0.0, 0.0, 0.0]
        axis[a.index(min(a))] = 1.0
        ax_, ay_, az_ = axis
        q = (0.0, sy * az_ - sz * ay_, sz * ax_ - sx * az_, sx * ay_ - sy * ax_)
    else:
        n = math.sqrt((sx * sx + sy * sy + sz * sz) * (dx * dx + dy * dy + dz * dz))
        q = (dt + n, cx, cy, cz)
    n = math.sqrt(sum(v * v for v in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _bodyz_to_quat(body_z, yaw: float) -> tuple:
    """PX4 ControlMath::bodyzToAttitude: attitude (w, x, y, z) with body z axis `body_z`
    (unit, NED) and heading yaw (rad)."""
    zx, zy, zz = body_z
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    # body_x = y_C x body_z, y_C = (ycx, ycy, 0)
    bx, by, bz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx
    if zz < 0.0:
        bx, by, bz = -bx, -by, -bz
    if abs(zz) < 1e-6:
        bx, by, bz = 0.0, 0.0, 1.0
    n = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / n, by / n, bz / n
    # body_y = body_z x body_x
    yx, yy, yz = zy * bz - zz * by, zz * bx - zx * bz, zx * by - zy * bx
    return _dcm_to_quat(bx, yx, zx, by, yy, zy, bz, yz, zz)


def _dcm_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22) -> tuple:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix given row by row."""
    tr = r00 + r11 + r22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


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


_HTE_KEYS = (
    "MPC_THR_HOVER",
    "HTE_HT_NOISE",
    "HTE_ACC_GATE",
    "HTE_HT_ERR_INIT",
    "HTE_VXY_THR",
    "HTE_VZ_THR",
    "HTE_THR_RANGE",
)


class HoverThrustEstimator:
    """PX4 ZeroOrderHoverThrustEkf (mc_hover_thrust_estimator): one-state Kalman filter of the
    hover thrust from vertical acceleration and collective thrust, with PX4's innovation gate
    and measurement-noise adaptation. Inputs: acc_up m/s^2 (upwards), thrust (norm, upwards)."""

    def __init__(self, params: dict, dt: float):
        self.dt = dt
        self.reset(params)

    def reset(self, params: dict) -> None:
        self.hover = params["MPC_THR_HOVER"]
        self.center = params["MPC_THR_HOVER"]
        self.range = params["HTE_THR_RANGE"]
        self.var = params["HTE_HT_ERR_INIT"] ** 2
        self.process_var = params["HTE_HT_NOISE"] ** 2
        self.gate = params["HTE_ACC_GATE"]
        self.vxy_thr = params["HTE_VXY_THR"]
        self.vz_thr = params["HTE_VZ_THR"]
        self.acc_var = 5.0
        self.residual_lpf = 0.0
        self.test_ratio = 0.0

    @property
    def valid(self) -> bool:
        return self.var < 0.001 and self.test_ratio < 1.0

    def update(self, acc_up: float, thrust: float, vel: list) -> None:
        dt = self.dt
        self.var += self.process_var * dt * dt
        if math.hypot(vel[0], vel[1]) > self.vxy_thr or abs(vel[2]) > self.vz_thr:
            return
        h = -G * thrust / (self.hover * self.hover)
        innov_var = h * self.var * h + self.acc_var
        innov = acc_up - (G * thrust / self.hover - G)
        k = self.var * h / innov_var
        self.test_ratio = innov * innov / (self.gate * self.gate * innov_var)
        residual = innov
        if self.test_ratio < 1.0:
            hover = self.hover + k * innov
            lo, hi = self.center - self.range, self.center + self.range
            self.hover = min(max(hover, max(lo, 0.05)), min(hi, 0.95))
            self.var = max((1.0 - k * h) * self.var, 1e-10)
            residual = acc_up - (G * thrust / self.hover - G)
        alpha = dt / (2.0 + dt)  # noise learning time constant 2 s
        res_no_bias = residual - self.residual_lpf
        p = h * self.var * h
        self.acc_var = max((1.0 - alpha) * self.acc_var + alpha * (res_no_bias**2 + p), 1.0)
        self.residual_lpf = (1.0 - alpha) * self.residual_lpf + alpha * residual


class MulticopterController:
    """State of the cascade; `update` runs all loops once and returns motor fractions (n,)."""

    def __init__(self, params: dict, mix: np.ndarray, dt: float):
        self.params = params
        self.mix = mix
        self.dt = dt
        self.reload()
        self.reset()

    def reset(self) -> None:
        """Zero integrators and filters (on arming and while landed)."""
        self.vel_int = [0.0, 0.0, 0.0]
        self.rate_int = [0.0, 0.0, 0.0]
        self.vel_prev = None
        self.vel_dot = [0.0, 0.0, 0.0]
        self.rate_prev = None
        self.ang_acc = [0.0, 0.0, 0.0]
        self.yaw_torque_f = 0.0
        self.saturated = False
        self.thrust_sp = np.zeros(3)
        self.q_sp = (1.0, 0.0, 0.0, 0.0)  # attitude setpoint w x y z
        self.rate_sp = np.zeros(3)
        self.torque_sp = np.zeros(3)
        self.acc_sp_z = 0.0
        self.thr_hover = self.params["MPC_THR_HOVER"]
        self.hte.reset(self.params)

    def reload(self) -> None:
        """Recompute gains from `params` (call after a parameter change)."""
        p = self.params
        self.pos_p = np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]])
        self.vel_p = np.array([p["MPC_XY_VEL_P_ACC"]] * 2 + [p["MPC_Z_VEL_P_ACC"]])
        self.vel_i = np.array([p["MPC_XY_VEL_I_ACC"]] * 2 + [p["MPC_Z_VEL_I_ACC"]])
        self.vel_d = np.array([p["MPC_XY_VEL_D_ACC"]] * 2 + [p["MPC_Z_VEL_D_ACC"]])
        self.pos_p_l = self.pos_p.tolist()
        self.vel_p_l = self.vel_p.tolist()
        self.vel_i_l = self.vel_i.tolist()
        self.vel_d_l = self.vel_d.tolist()
        self.vel_max_xy = p["MPC_XY_VEL_MAX"]
        self.vel_max_up = p["MPC_Z_VEL_MAX_UP"]
        self.vel_max_dn = p["MPC_Z_VEL_MAX_DN"]
        self.tilt_max = math.radians(p["MPC_TILTMAX_AIR"])
        self.thr_min = p["MPC_THR_MIN"]
        self.thr_max = p["MPC_THR_MAX"]
        self.use_hte = p["MPC_USE_HTE"] > 0.5
        hte_key = tuple(p[k] for k in _HTE_KEYS)
        if hte_key != getattr(self, "_hte_key", None):  # keep a running estimate otherwise
            self._hte_key = hte_key
            self.thr_hover = p["MPC_THR_HOVER"]
            self.hte = HoverThrustEstimator(p, self.dt)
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
        self.rate_gains = tuple(
            v.tolist()
            for v in (self.rate_p, self.rate_i, self.rate_d, self.rate_ff, self.rate_int_lim)
        )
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
        Computed on Python floats (3-vectors as lists) for speed.
        """
        dt = self.dt
        isnan = math.isnan
        pos = pos.tolist()
        vel = vel.tolist()
        pos_sp = pos_sp.tolist()
        vff = vel_sp_ff.tolist()
        aff = acc_sp_ff.tolist()
        # velocity derivative for the D term (MPC_VELD_LP)
        prev = self.vel_prev if self.vel_prev is not None else vel
        a = self.veld_alpha
        vd = self.vel_dot
        vd = [vd[i] + a * ((vel[i] - prev[i]) / dt - vd[i]) for i in range(3)]
        self.vel_dot = vd
        self.vel_prev = vel

        # _positionControl: vel_sp = vel_ff (+) pos_p * (pos_sp - pos), addIfNotNan
        kp = self.pos_p_l
        vsp_pos = [(pos_sp[i] - pos[i]) * kp[i] for i in range(3)]
        vel_sp = []
        for i in range(3):
            if isnan(vff[i]):
                vel_sp.append(vsp_pos[i])
            elif isnan(vsp_pos[i]):
                vel_sp.append(vff[i])
            else:
                vel_sp.append(vff[i] + vsp_pos[i])
        v0 = [0.0 if isnan(v) else v for v in vsp_pos]
        dvx = 0.0 if isnan(vel_sp[0]) else vel_sp[0] - v0[0]
        dvy = 0.0 if isnan(vel_sp[1]) else vel_sp[1] - v0[1]
        cx, cy = _constrain_xy2(v0[0], v0[1], dvx, dvy, self.vel_max_xy)
        vel_sp[0] = math.nan if isnan(vel_sp[0]) else cx
        vel_sp[1] = math.nan if isnan(vel_sp[1]) else cy
        if not isnan(vel_sp[2]):
            vel_sp[2] = min(max(vel_sp[2], -self.vel_max_up), self.vel_max_dn)
        # an axis with neither position nor velocity setpoint is acceleration-controlled if it
        # has an acceleration setpoint (as PX4), else it holds zero velocity (PX4's failsafe)
        acc_only = [isnan(vel_sp[i]) and not isnan(aff[i]) for i in range(3)]
        vel_sp = [0.0 if isnan(v) else v for v in vel_sp]

        # _velocityControl
        vi = self.vel_int
        vi[2] = min(max(vi[2], -G), G)
        kv, kd = self.vel_p_l, self.vel_d_l
        vel_err = [vel_sp[i] - vel[i] for i in range(3)]
        acc_sp = []
        for i in range(3):
            if acc_only[i]:
                vel_err[i] = 0.0
                acc_sp.append(aff[i])
                continue
            acc = vel_err[i] * kv[i] + vi[i] - vd[i] * kd[i]
            acc_sp.append(acc if isnan(aff[i]) else aff[i] + acc)

        self.acc_sp_z = acc_sp[2]
        # _accelerationControl
        z_specific = -G if self.decouple else -G + acc_sp[2]
        bx, by, bz = -acc_sp[0], -acc_sp[1], -z_specific
        n = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = _limit_tilt3(bx / n, by / n, bz / n, self.tilt_max)
        hover = self.thr_hover
        thrust_ned_z = acc_sp[2] * (hover / G) - hover
        collective = min(thrust_ned_z / bz, -self.thr_min)
        tx, ty, tz = bx * collective, by * collective, bz * collective

        # anti-windup vertical
        if (tz >= -self.thr_min and vel_err[2] >= 0.0) or (
            tz <= -self.thr_max and vel_err[2] <= 0.0
        ):
            vel_err[2] = 0.0
        # vertical priority with horizontal margin
        thr_xy_norm = math.hypot(tx, ty)
        thr_max2 = self.thr_max * self.thr_max
        alloc_h = min(thr_xy_norm, self.thr_xy_marg)
        tz = max(tz, -math.sqrt(max(thr_max2 - alloc_h * alloc_h, 0.0)))
        thr_max_xy2 = thr_max2 - tz * tz
        thr_max_xy = math.sqrt(thr_max_xy2) if thr_max_xy2 > 0 else 0.0
        if thr_xy_norm > thr_max_xy:
            tx, ty = tx / thr_xy_norm * thr_max_xy, ty / thr_xy_norm * thr_max_xy
        # tracking anti-windup horizontal
        px, py = tx * (G / hover), ty * (G / hover)
        arw_gain = 2.0 / kv[0]
        ax, ay = acc_sp[0], acc_sp[1]
        if ax * ax + ay * ay > px * px + py * py:
            vel_err[0] -= arw_gain * (ax - px)
            vel_err[1] -= arw_gain * (ay - py)
        if not landed:
            ki = self.vel_i_l
            for i in range(3):
                if not isnan(vel_err[i]):
                    vi[i] += vel_err[i] * ki[i] * dt
        thr_sp = np.array([tx, ty, tz])
        self.thrust_sp = thr_sp
        return thr_sp

    # ------------------------------------------------------------------ attitude
    def attitude(self, q: np.ndarray, thr_sp: np.ndarray, yaw_sp: float) -> np.ndarray:
        """Thrust vector + yaw -> attitude setpoint -> body rate setpoint (3,) rad/s (PX4
        AttitudeControl::update; quaternions as float tuples for speed)."""
        tx, ty, tz = thr_sp.tolist()
        n = max(math.sqrt(tx * tx + ty * ty + tz * tz), 1e-9)
        body_z = (-tx / n, -ty / n, -tz / n)
        qd = _bodyz_to_quat(body_z, yaw_sp)
        self.q_sp = qd
        qc = tuple(q.tolist())
        w, x, y, z = qc
        e_z = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
        qd_red = _quat_between(e_z, body_z)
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
        """PX4 RateControl::update: normalized torque setpoint (3,) (floats for speed)."""
        dt = self.dt
        om = omega.tolist()
        sp = rate_sp.tolist()
        prev = self.rate_prev if self.rate_prev is not None else om
        self.rate_prev = om
        a = self.dgyro_alpha
        acc = self.ang_acc
        acc = [acc[i] + a * ((om[i] - prev[i]) / dt - acc[i]) for i in range(3)]
        self.ang_acc = acc
        kp, ki, kd, kff, lim = self.rate_gains
        ri = self.rate_int
        err = [sp[i] - om[i] for i in range(3)]
        torque = [kp[i] * err[i] + ri[i] - kd[i] * acc[i] + kff[i] * sp[i] for i in range(3)]
        if not landed and not self.saturated:
            for i in range(3):
                f = err[i] / math.radians(400.0)
                f = max(0.0, 1.0 - f * f)
                ri[i] = min(max(ri[i] + f * ki[i] * err[i] * dt, -lim[i]), lim[i])
        # MC_YAW_TQ_CUTOFF low-pass on the yaw torque
        self.yaw_torque_f += self.yaw_tq_alpha * (torque[2] - self.yaw_torque_f)
        torque[2] = self.yaw_torque_f
        self.torque_sp = torque
        return np.array(torque)

    def allocate(self, torque: np.ndarray, thrust: float) -> np.ndarray:
        """PX4 sequential desaturation, airmode off (mixAirmodeDisabled + mixYaw): u (n,)."""
        m = self.mix
        u = m[:, 3] * thrust + m[:, 0] * torque[0] + m[:, 1] * torque[1]
        u_full = u + m[:, 2] * torque[2]
        if min(u.min(), u_full.min()) >= 0.0 and max(u.max(), u_full.max()) <= 1.0:
            self.saturated = False  # nothing to desaturate (the common case)
            return u_full
        u = _desaturate(u, m[:, 3], reduce_only=True)  # only ever reduce thrust
        u = _desaturate(u, m[:, 0])
        u = _desaturate(u, m[:, 1])
        u = u + m[:, 2] * torque[2]
        u = _desaturate(u, m[:, 2], hi=1.15)  # yaw margin MINIMUM_YAW_MARGIN = 0.15
        u = _desaturate(u, m[:, 3], reduce_only=True)
        self.saturated = bool(np.any(u < -1e-6) or np.any(u > 1.0 + 1e-6))
        return np.clip(u, 0.0, 1.0)

    def _update_hover_thrust(self) -> None:
        """Feed the estimator with the last thrust and the measured vertical acceleration,
        then move MPC_THR_HOVER's role to the estimate as PX4's PositionControl::
        updateHoverThrust (the vertical integrator absorbs the change)."""
        if self.vel_prev is None:
            return
        self.hte.update(-self.vel_dot[2], -float(self.thrust_sp[2]), self.vel_prev)
        if self.hte.valid and self.hte.hover != self.thr_hover:
            prev = self.thr_hover
            self.thr_hover = self.hte.hover
            a = self.acc_sp_z
            self.vel_int[2] += (a - G) * prev / self.thr_hover + G - a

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
            self.vel_prev = vel.tolist()
            self.rate_prev = omega.tolist()
            return np.zeros(self.mix.shape[0])
        if self.use_hte:
            self._update_hover_thrust()
        thr_sp = self.position_velocity(pos, vel, pos_sp, vel_sp, acc_sp, landed)
        if math.isnan(yaw_sp):
            yaw_sp = yaw_of(q)
        rate_sp = self.attitude(q, thr_sp, yaw_sp)
        torque = self.rates(omega, rate_sp, landed)
        return self.allocate(torque, float(_norm(thr_sp)))
