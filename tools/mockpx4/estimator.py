"""The autopilot's state estimate, as EKF2 forms it from external vision in a GPS-free lab.

Follows ``src/modules/ekf2/EKF/aid_sources/external_vision/`` and the EKF2 parameters:

- ``estimator_interface.cpp`` ``setExtVisionData``: a sample is buffered at its time stamp
  minus EKF2_EV_DELAY and dropped ("EV data too fast") unless it is at least the minimum
  observation interval newer than the last one kept; that interval is the IMU buffer span
  over the observation buffer length (``_min_obs_interval_us``; 10 ms with the defaults
  EKF2_DELAY_MAX = 200 ms, EKF2_PREDICT_US = 10 ms).
- ``ev_yaw_control.cpp``: with the EKF2_EV_CTRL yaw bit (8) the vision quaternion sets the
  EKF heading; without it the heading comes from the magnetometer (EKF2_MAG_TYPE != 5, the
  mock's magnetometer reads the true heading); with neither the heading never aligns and
  vision positions are not fused.
- ``ev_pos_control.cpp``: LOCAL_FRD positions are used as they are when the EKF heading is the
  vision yaw, else rotated into the EKF's heading frame by the yaw of
  (EKF attitude x vision attitude^-1); LOCAL_NED positions are used as they are.
- ``ev_height_control.cpp`` / ``height_control.cpp``: the height follows EKF2_HGT_REF when that
  source is active (3 vision, 0 baro; 1 GPS has no receiver here), else any other active
  source (baro if EKF2_BARO_CTRL, else vision). The barometer drifts against the truth.
- ``ekf.cpp``/``control.cpp``: without aiding the estimate dead-reckons on the IMU, with an
  error that grows with time (an uncompensated accelerometer bias), until EKF2_NOAID_TOUT;
  then the horizontal (and, without another height source, vertical) position is invalid.

- ``ev_yaw_control.cpp`` (both lines): a LOCAL_NED sample aligns the heading (yaw_align), a
  LOCAL_FRD one clears yaw_align, so with the vision yaw as heading source ODOMETRY in
  LOCAL_FRD leaves "heading estimate not stable" (estimatorCheck.cpp) failing for ever.
- The EKF origin (``ekf_helper.cpp`` ``setEkfGlobalOrigin``). release/1.14: the local height is
  reset so that the new origin altitude holds, i.e. shifted by the change of the origin's
  altitude (from 0 m at boot: PX4 SITL showed a 32.31 m gap after an origin at 32 m); a start
  of vision height fusion as height reference (EKF2_HGT_REF 3, ``ev_height_control.cpp``
  ``resetVerticalPositionTo``) resets the height to the vision z. main: the local height is
  kept when the origin is set, but each start of vision height fusion as reference resets the
  altitude to the vision height (``aid_sources/external_vision/ev_height_control.cpp``
  ``resetAltitudeTo(-measurement)``), which drops the origin's altitude: the local height is
  then off by it.
- Accelerometer bias (``checks/estimatorCheck.cpp``): with no vision reaching EKF2 for longer
  than EKF2_NOAID_TOUT while disarmed, the still vehicle's estimate drifts and EKF2 learns the
  drift as accelerometer bias (``ACC_BIAS_RATE``, up to EKF2_ABL_LIM); arming is refused
  ("High Accelerometer Bias") while it exceeds 0.75 EKF2_ABL_LIM; with vision back it is
  forgotten with the time constant ``ACC_BIAS_FORGET_S``.
- Profile ``sitl`` (``px4params.SITL_HOVER``): the estimate lags the truth, a first-order lag
  per axis.

Frames. ``true`` quantities are the simulator's NED frame; the estimate is in the EKF frame,
whose heading error ``delta`` (EKF yaw minus true yaw) is zero with the magnetometer and
(vision yaw - true yaw) with vision yaw. Between fused samples the estimate moves with the
true motion rotated by ``delta`` (the EKF integrates the IMU with its own heading).

Simplifications: no Kalman gains or innovation gates (a fused sample resets the position to
the measurement, mocap being precise), the vision yaw error is not low-pass filtered, the
magnetometer has no declination or disturbance, no EV velocity fusion.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

EV_CTRL_HPOS = 1
EV_CTRL_VPOS = 2
EV_CTRL_VEL = 4
EV_CTRL_YAW = 8
MAG_TYPE_NONE = 5
HGT_REF_BARO = 0
HGT_REF_GPS = 1
HGT_REF_VISION = 3

EV_FRAME_NED = "LOCAL_NED"
EV_FRAME_FRD = "LOCAL_FRD"

EV_ACTIVE_S = 0.2  # a source counts as active while its last fused sample is this recent
DEAD_RECKON_ACC = 0.1  # m/s^2, residual accelerometer error integrated without aiding
BARO_DRIFT_STD = 0.4  # m, stationary std of the barometer's drift
BARO_DRIFT_TAU = 30.0  # s, correlation time of the drift
BARO_UPDATE_S = 0.05  # s, drift model step
ACC_BIAS_RATE = 0.01  # m/s^2 per s, learned bias growth without vision (disarmed)
ACC_BIAS_FORGET_S = 10.0  # s, time constant of the learned bias with vision back
ACC_BIAS_TEST = 0.75  # estimatorCheck.cpp: refuse arming above this fraction of EKF2_ABL_LIM


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def rotate_xy(v: np.ndarray, angle: float) -> np.ndarray:
    """``v`` (3,) with its x, y rotated by ``angle`` [rad] about z (z kept)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def min_obs_interval(delay_max_ms: float, predict_us: float) -> float:
    """EKF2's minimum observation interval [s] (estimator_interface.cpp)."""
    step_ms = max(predict_us * 1e-3, 1.0)
    imu_len = math.ceil(delay_max_ms / step_ms) + 1
    obs_len = min(round(1.5 * delay_max_ms / 10.0), imu_len)
    if obs_len < 2:
        return 0.0
    return (imu_len - 1) * step_ms * 1e-3 / (obs_len - 1)


@dataclass
class Estimate:
    """The estimate in the EKF frame: position, velocity NED [m, m/s], yaw [rad], validity
    (PX4's xy_valid / z_valid) and the heading error ``delta`` [rad] to the true frame."""

    pos: np.ndarray
    vel: np.ndarray
    yaw: float
    xy_valid: bool
    z_valid: bool
    delta: float
    accel_bias_high: bool = False  # estimatorCheck.cpp "High Accelerometer Bias"
    yaw_aligned: bool = True  # EKF2's yaw_align ("heading estimate not stable" when False)


class VisionEstimator:
    """EKF2's use of external vision (see module docstring); seeded ``rng`` for the drifts."""

    def __init__(
        self,
        params,
        rng: np.random.Generator,
        px4: str = "1.14",
        lag_s: tuple[float, float, float] | None = None,
    ) -> None:
        self.params = params  # the active PX4 parameters (mapping)
        self.rng = rng
        self.px4 = px4  # the PX4 line followed: "1.14" or "1.17"
        self.lag_s = lag_s  # estimate lag per axis [s] at EKF2_EVP_NOISE 0.1 (None: none)
        self._lagged: np.ndarray | None = None
        self._t_prev: float | None = None
        self.z_shift = 0.0  # [m] added to the height by the EKF origin's altitude
        self._origin_alt: float | None = None  # the EKF origin's altitude [m]
        self._origin_alt_prev = 0.0  # 1.14: the origin altitude at boot
        self.accel_bias = 0.0  # learned accelerometer bias [m/s^2]
        self._t_last_sample = 0.0  # last vision sample received [s]
        self._yaw_align = True
        self._ev_yaw_frame: str | None = None  # frame of the last sample that set the heading
        self._pending: deque = deque()  # (t_use, p_meas (3,), yaw_delta or None, p_true (3,))
        self._t_last_kept = -math.inf
        self._anchor_xy: tuple[np.ndarray, np.ndarray] | None = None  # (p_ekf, p_true)
        self._anchor_z: tuple[float, float] | None = None
        self.t_fused_xy = -math.inf
        self.t_fused_z = -math.inf
        self.delta = 0.0
        self._ev_heading = False  # the heading has been set from vision
        self.samples = 0
        self.dropped_fast = 0
        self.dropped_frame = 0
        self._baro = float(rng.normal(0.0, BARO_DRIFT_STD))
        self._baro0 = self._baro
        self._t_baro = 0.0
        self._baro_bias = 0.0  # [m] baro height minus the vision height while both are fused
        dr = rng.normal(0.0, 1.0, 3)
        self._dr_dir = dr / max(float(np.linalg.norm(dr)), 1e-9)

    # --- parameters ------------------------------------------------------------------------
    def _p(self, name: str) -> float:
        return float(self.params[name])

    @property
    def ev_ctrl(self) -> int:
        return int(self._p("EKF2_EV_CTRL"))

    @property
    def heading_from_vision(self) -> bool:
        return bool(self.ev_ctrl & EV_CTRL_YAW)

    @property
    def has_mag(self) -> bool:
        return int(self._p("EKF2_MAG_TYPE")) != MAG_TYPE_NONE

    # --- inputs ----------------------------------------------------------------------------
    def add_vision(
        self,
        t_rx: float,
        p: np.ndarray,
        yaw: float | None,
        frame: str,
        p_true: np.ndarray,
        yaw_true: float,
    ) -> str | None:
        """A vision sample received at ``t_rx`` [s]: position (3,) in ``frame``, yaw [rad] or
        None; ``p_true``/``yaw_true`` the truth at reception. Returns why it was dropped."""
        ev_delay = self._p("EKF2_EV_DELAY") * 1e-3
        t_sample = t_rx - ev_delay
        interval = min_obs_interval(self._p("EKF2_DELAY_MAX"), self._p("EKF2_PREDICT_US"))
        if t_sample < self._t_last_kept + interval - 1e-9:
            self.dropped_fast += 1
            return "EV data too fast"
        self._t_last_kept = t_sample
        self._t_last_sample = t_rx
        self.samples += 1
        yaw_ok = yaw is not None and math.isfinite(yaw)
        d_ev = wrap_pi(yaw - yaw_true) if yaw_ok else None  # vision yaw - true yaw
        self._pending.append(
            (t_rx + ev_delay, np.asarray(p, float), d_ev, frame, np.asarray(p_true, float).copy())
        )
        return None

    # --- the estimate ------------------------------------------------------------------------
    def _fuse(self, t: float) -> None:
        ctrl = self.ev_ctrl
        while self._pending and self._pending[0][0] <= t + 1e-9:
            t_use, p, d_ev, frame, p_true = self._pending.popleft()
            if ctrl & EV_CTRL_YAW and d_ev is not None:
                self.delta = d_ev  # ev_yaw_control: the vision yaw is the heading
                self._ev_heading = True
                self._ev_yaw_frame = frame  # LOCAL_NED sets yaw_align, LOCAL_FRD clears it
            elif not self.has_mag and not self._ev_heading:
                continue  # no heading: yaw not aligned, no position fusion
            elif not ctrl & EV_CTRL_YAW and self.has_mag:
                self.delta = 0.0
            if frame == EV_FRAME_FRD and not (ctrl & EV_CTRL_YAW and d_ev is not None):
                if d_ev is None:
                    self.dropped_frame += 1
                    continue
                # R_ev_to_ekf: yaw of (EKF attitude x vision attitude^-1)
                p = rotate_xy(p, self.delta - d_ev)
            if ctrl & EV_CTRL_HPOS and math.isfinite(p[0]) and math.isfinite(p[1]):
                self._anchor_xy = (p.copy(), p_true)
                self.t_fused_xy = t_use
            if ctrl & EV_CTRL_VPOS and math.isfinite(p[2]):
                if t_use - self.t_fused_z > EV_ACTIVE_S:
                    self._ev_height_start()
                self._anchor_z = (float(p[2]), float(p_true[2]))
                self.t_fused_z = t_use

    def _ev_height_start(self) -> None:
        """Vision height fusion starts (again): as the height reference, 1.14 resets the
        height to the vision z, main the altitude to the vision height (see module doc)."""
        if int(self._p("EKF2_HGT_REF")) != HGT_REF_VISION:
            return
        if self.px4 == "1.14":
            self.z_shift = 0.0
        else:
            self.z_shift = self._origin_alt if self._origin_alt is not None else 0.0

    def on_origin(self, alt: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN accepted with altitude ``alt`` [m AMSL] (see module doc)."""
        if self.px4 == "1.14":
            self.z_shift += alt - self._origin_alt_prev
            self._origin_alt_prev = alt
        self._origin_alt = alt

    def _learn_bias(self, t: float, dt: float, armed: bool) -> bool:
        """The learned accelerometer bias; True when it fails estimatorCheck.cpp's test."""
        without = t - self._t_last_sample
        if not armed and without > self._p("EKF2_NOAID_TOUT") * 1e-6:
            lim = self._p("EKF2_ABL_LIM")
            self.accel_bias = min(self.accel_bias + ACC_BIAS_RATE * dt, lim)
        elif without <= EV_ACTIVE_S:
            self.accel_bias *= math.exp(-dt / ACC_BIAS_FORGET_S)
        return self.accel_bias > ACC_BIAS_TEST * self._p("EKF2_ABL_LIM")

    def _baro_z(self, t: float, z_true: float) -> float:
        while self._t_baro + BARO_UPDATE_S <= t:
            self._t_baro += BARO_UPDATE_S
            a = BARO_UPDATE_S / BARO_DRIFT_TAU
            self._baro += -a * self._baro + BARO_DRIFT_STD * math.sqrt(2 * a) * float(
                self.rng.normal()
            )
        return z_true + self._baro - self._baro0

    def update(
        self,
        t: float,
        p_true: np.ndarray,
        v_true: np.ndarray,
        yaw_true: float,
        armed: bool = False,
    ) -> Estimate:
        """The estimate at simulated time ``t`` [s] from the truth (3,) NED and yaw [rad]."""
        dt = 0.0 if self._t_prev is None else max(t - self._t_prev, 0.0)
        self._t_prev = t
        self._fuse(t)
        bias_high = self._learn_bias(t, dt, armed)
        noaid = self._p("EKF2_NOAID_TOUT") * 1e-6
        d = self.delta
        pos = np.full(3, np.nan)
        vel = rotate_xy(np.asarray(v_true, float), d)
        xy_valid = False
        if self._anchor_xy is not None:
            p_e, p_n = self._anchor_xy
            pos[:2] = (p_e + rotate_xy(p_true - p_n, d))[:2]
            tau = t - self.t_fused_xy
            if tau > EV_ACTIVE_S:  # dead reckoning: the error grows (until declared invalid)
                tr = min(tau, noaid)
                pos[:2] += 0.5 * DEAD_RECKON_ACC * tr * tr * self._dr_dir[:2]
                vel[:2] += DEAD_RECKON_ACC * tr * self._dr_dir[:2]
            xy_valid = tau <= noaid
        ev_z = self._anchor_z is not None and t - self.t_fused_z <= EV_ACTIVE_S
        baro = int(self._p("EKF2_BARO_CTRL")) == 1
        ref = int(self._p("EKF2_HGT_REF"))
        z_true = float(p_true[2])
        z_valid = True
        if ev_z and (ref == HGT_REF_VISION or not baro):
            pos[2] = self._anchor_z[0] + (z_true - self._anchor_z[1])
            if baro:  # a secondary source: its bias to the reference is tracked
                self._baro_bias = self._baro_z(t, z_true) - float(pos[2])
        elif baro:  # the fallback, bias-corrected (EKF/baro_height_control.cpp _baro_b_est)
            pos[2] = self._baro_z(t, z_true) - (
                self._baro_bias if ev_z or self._anchor_z is not None else 0.0
            )
        elif self._anchor_z is not None:  # vertical dead reckoning
            tau = t - self.t_fused_z
            tr = min(tau, noaid)
            pos[2] = self._anchor_z[0] + (z_true - self._anchor_z[1])
            pos[2] += 0.5 * DEAD_RECKON_ACC * tr * tr * self._dr_dir[2]
            vel[2] += DEAD_RECKON_ACC * tr * self._dr_dir[2]
            z_valid = tau <= noaid
        else:
            z_valid = False
        if not (self.has_mag or self._ev_heading):
            xy_valid = False
        pos[2] += self.z_shift
        pos = self._lag(pos, dt)
        aligned = self._ev_yaw_frame != EV_FRAME_FRD or not self.heading_from_vision
        aligned = aligned and (self.has_mag or self._ev_heading)
        return Estimate(pos, vel, wrap_pi(yaw_true + d), xy_valid, z_valid, d, bias_high, aligned)

    def _lag(self, pos: np.ndarray, dt: float) -> np.ndarray:
        """The ``sitl`` profile's first-order lag of the position (scaled by
        sqrt(EKF2_EVP_NOISE / 0.1)); a jump over 1 m (a reset) is taken at once."""
        if self.lag_s is None or not np.all(np.isfinite(pos)):
            self._lagged = None
            return pos
        if self._lagged is None or np.max(np.abs(pos - self._lagged)) > 1.0:
            self._lagged = pos.copy()
            return pos
        scale = math.sqrt(max(self._p("EKF2_EVP_NOISE"), 1e-3) / 0.1)
        tau = np.array(self.lag_s) * scale
        self._lagged = self._lagged + (pos - self._lagged) * np.minimum(dt / tau, 1.0)
        return self._lagged.copy()

    def vision_age(self, t: float) -> float:
        """Seconds since a vision position was last fused (inf if never)."""
        return t - max(self.t_fused_xy, self.t_fused_z)
