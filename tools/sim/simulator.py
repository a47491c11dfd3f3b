"""`Simulator`: quadrotor physics + PX4-like controller, stepped in-process (no threads, no clock).

World frame NED (ground plane z = 0, z < 0 in the air), body FRD, SI units.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .config import SimConfig
from .controller import MulticopterController, px4_mixer
from .dynamics import N_STATE, Dynamics
from .frames import quat_from_rotvec, quat_from_yaw, quat_mul, yaw_of
from .params import PX4_PARAMS, default_params, validate_param
from .vehicles import VehicleModel, build_vehicle
from .wind import Wind

#: A target asks to take off when it is this far (m) above the vehicle, or climbs faster (m/s).
TAKEOFF_DZ = 0.2
TAKEOFF_VZ = 0.1


@dataclass(frozen=True)
class VehicleState:
    """True vehicle state at time t (s since reset).

    pos (3,) NED m; vel (3,) NED m/s; q (4,) w x y z NED->FRD; omega (3,) FRD rad/s;
    acc (3,) NED m/s^2 (kinematic acceleration dv/dt over the last step); on_ground; armed;
    landed (controller idle on the ground); motors (n,) normalized thrust commands [0, 1];
    rotor_speeds (n,) rad/s.
    """

    t: float
    pos: np.ndarray
    vel: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    acc: np.ndarray
    on_ground: bool
    armed: bool
    landed: bool
    motors: np.ndarray
    rotor_speeds: np.ndarray


@dataclass(frozen=True)
class Estimate:
    """What the autopilot believes (the controller's input): pos, vel (3,) NED; q (4,)."""

    t: float
    pos: np.ndarray
    vel: np.ndarray
    q: np.ndarray


@dataclass(frozen=True)
class MocapPose:
    """A motion-capture sample: true pose `delay` s ago (interpolated between controller ticks)
    plus noise; t (s, simulator time) is the time the pose is of, pos (3,) NED, q (4,) NED->FRD."""

    t: float
    pos: np.ndarray
    q: np.ndarray


@dataclass(frozen=True)
class Target:
    """A trajectory setpoint as PX4's: NaN entries are not controlled. (3,) NED; yaw rad."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float


_NAN3 = np.full(3, np.nan)


class Simulator:
    """Physics + controller at `cfg.controller.rate_hz`; `step(dt)` advances by whole ticks.

    Seeded: every random source (turbulence, estimator noise, mocap noise) draws from its own
    numpy Generator spawned from `seed`, so two simulators with the same config, seed and calls
    produce identical trajectories.
    """

    def __init__(self, cfg: SimConfig | None = None, seed: int = 0):
        self.cfg = cfg or SimConfig()
        self.seed = seed
        vc = self.cfg.vehicle
        self.model: VehicleModel = build_vehicle(vc.preset, vc.overrides, vc.drag_scale)
        self.dt = 1.0 / self.cfg.controller.rate_hz
        self.dynamics = Dynamics(self.model, aero=vc.aero)
        self.params: dict[str, float] = default_params()
        self.params.update(self.model.param_defaults)
        self.params.update(self.cfg.params)
        self._mix = px4_mixer(
            self.model.rotor_pos, self.model.yaw_dir, self.model.k_m / self.model.k_eta
        )
        self.controller = MulticopterController(self.params, self._mix, self.dt)
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self, pos_ned=(0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """Put the vehicle at rest at pos_ned (on the ground if z >= 0), disarmed, t = 0."""
        p = np.asarray(pos_ned, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pos_ned: expected 3 finite numbers, got {pos_ned!r}")
        if p[2] > 0.0:
            raise ValueError(f"pos_ned: z = {p[2]} is below the ground plane z = 0")
        ss = np.random.SeedSequence(self.seed)
        wind_ss, est_ss, mocap_ss = ss.spawn(3)
        self.rng_est = np.random.default_rng(est_ss)
        self.rng_mocap = np.random.default_rng(mocap_ss)
        self.wind = Wind(self.cfg.wind, self.dt, np.random.default_rng(wind_ss))
        self.dynamics.thrust_scale = 1.0
        self.t = 0.0
        self._t_req = 0.0  # requested time (the sum of step() durations)
        self._tick = 0
        self.s = np.zeros(N_STATE)
        self.s[0:3] = p
        self.s[6:10] = quat_from_yaw(float(yaw))
        self.armed = False
        self.on_ground = bool(p[2] >= 0.0)
        self.landed = True
        self._acc = np.zeros(3)
        self._u = np.zeros(self.model.n_rotors)
        self._w_cmd = np.zeros(self.model.n_rotors)
        self.controller.reset()
        self.target = Target(p.copy(), _NAN3.copy(), _NAN3.copy(), float(yaw))
        self._pending: deque[tuple[float, Target]] = deque()
        self._target_fresh = False  # set_target called since the last reset/disarm
        self._ext_pos: np.ndarray | None = None
        self._ext_vel: np.ndarray | None = None
        n_hist = math.ceil(max(self.cfg.mocap.delay, 0.0) / self.dt) + 2
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=n_hist)
        self._history.append((0.0, self.s[0:3].copy(), self.s[6:10].copy()))
        self._estimate = self._make_estimate()

    def arm(self) -> None:
        """Arm: motors enabled; the controller starts from zeroed integrators, landed.

        A setpoint given since the last reset/disarm is kept (as PX4 keeps a streamed offboard
        setpoint across arming); otherwise the target is the current position and heading.
        """
        if not self.armed:
            self.armed = True
            self.landed = True
            self.controller.reset()
            if not self._target_fresh:
                st = self.s
                pos, yaw = st[0:3].copy(), yaw_of(st[6:10])
                self.target = Target(pos, _NAN3.copy(), _NAN3.copy(), yaw)
                self._pending.clear()

    def disarm(self) -> None:
        """Disarm: motors off now (commander logic such as "denied in air" is the caller's)."""
        self.armed = False
        self.landed = True
        self._target_fresh = False

    def kill(self) -> None:
        """Emergency stop: motors off and rotors stopped immediately, disarmed."""
        self.disarm()
        self.s[13:] = 0.0

    # ------------------------------------------------------------------ inputs
    def set_target(self, pos=None, vel=None, acc=None, yaw: float | None = None) -> None:
        """New trajectory setpoint (replaces the previous one; NaN entries are not controlled).

        pos, vel, acc: (3,) NED or None (= all NaN); yaw rad, None or NaN keeps the previous
        yaw setpoint. Takes effect after the configured setpoint latency.
        """
        vecs = []
        for name, v in (("pos", pos), ("vel", vel), ("acc", acc)):
            if v is None:
                vecs.append(_NAN3.copy())
                continue
            arr = np.asarray(v, dtype=float)
            if arr.shape != (3,) or np.any(np.isinf(arr)):
                raise ValueError(f"{name}: expected 3 numbers (NaN allowed), got {v!r}")
            vecs.append(arr.copy())
        if yaw is None or math.isnan(float(yaw)):
            yaw_sp = math.nan
        elif math.isinf(float(yaw)):
            raise ValueError(f"yaw: expected a finite angle, got {yaw!r}")
        else:
            yaw_sp = float(yaw)
        tgt = Target(vecs[0], vecs[1], vecs[2], yaw_sp)
        self._target_fresh = True
        latency = self.cfg.latency.setpoint
        if latency <= 0.0:
            self._apply_target(tgt)
        else:
            self._pending.append((self.t + latency, tgt))

    def _apply_target(self, tgt: Target) -> None:
        yaw = tgt.yaw if not math.isnan(tgt.yaw) else self.target.yaw
        self.target = Target(tgt.pos, tgt.vel, tgt.acc, yaw)

    def set_position_estimate(self, pos=None, vel=None) -> None:
        """Feed an external position estimate (3,) NED (e.g. delayed vision) and optionally a
        velocity estimate (3,) NED to the controller instead of the internal ones; None returns
        to the internal estimate (truth + noise)."""
        if pos is None:
            self._ext_pos = None
            self._ext_vel = None
            return
        arr = np.asarray(pos, dtype=float)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"pos: expected 3 finite numbers, got {pos!r}")
        self._ext_pos = arr.copy()
        if vel is None:
            self._ext_vel = None
            return
        v = np.asarray(vel, dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"vel: expected 3 finite numbers, got {vel!r}")
        self._ext_vel = v.copy()

    def set_wind_gust(self, vel=(0.0, 0.0, 0.0)) -> None:
        """Add a uniform wind (3,) NED m/s on top of the configured wind until changed."""
        arr = np.asarray(vel, dtype=float)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"vel: expected 3 finite numbers, got {vel!r}")
        self.wind.extra = arr.copy()

    def set_thrust_scale(self, scale: float = 1.0) -> None:
        """Scale every rotor's thrust (and torque-producing thrust) by `scale` in [0.3, 1.5],
        e.g. a sagging battery; the autopilot is not told (its hover estimator adapts)."""
        v = float(scale)
        if not 0.3 <= v <= 1.5:
            raise ValueError(f"scale: {scale!r} outside [0.3, 1.5]")
        self.dynamics.thrust_scale = v

    def set_param(self, name: str, value: float) -> float:
        """Set a PX4 parameter after validating its range; returns the stored value.

        Raises ValueError (unknown name or out of range) and keeps the old value.
        """
        v = validate_param(name, value)
        self.params[name] = v
        self.controller.reload()
        return v

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> VehicleState:
        s = self.s
        return VehicleState(
            t=self.t,
            pos=s[0:3].copy(),
            vel=s[3:6].copy(),
            q=s[6:10].copy(),
            omega=s[10:13].copy(),
            acc=self._acc.copy(),
            on_ground=self.on_ground,
            armed=self.armed,
            landed=self.landed,
            motors=self._u.copy(),
            rotor_speeds=s[13:].copy(),
        )

    @property
    def estimate(self) -> Estimate:
        """The controller's position/velocity/attitude input at the current tick."""
        return self._estimate

    def mocap_pose(self, rng: np.random.Generator | None = None) -> MocapPose:
        """True pose `mocap.delay` s ago plus noise (pos_std m, att_std_deg per axis).

        rng: the Generator to draw noise from (default: the simulator's seeded mocap stream).
        """
        rng = self.rng_mocap if rng is None else rng
        t_want = max(self.t - self.cfg.mocap.delay, self._history[0][0])
        t, pos, q = self._history[-1]
        older = None
        for entry in reversed(self._history):
            if entry[0] <= t_want + 1e-9:
                older = entry
                break
            t, pos, q = entry
        if older is not None:
            t0, p0, q0 = older
            if t - t0 > 1e-12 and t_want > t0 + 1e-12:
                a = (t_want - t0) / (t - t0)  # linear in position, normalized lerp in attitude
                pos = p0 + a * (pos - p0)
                q1 = q if float(q @ q0) >= 0 else -q
                q = (1 - a) * q0 + a * q1
                q = q / np.linalg.norm(q)
            else:
                pos, q = p0, q0
            t = t_want
        mc = self.cfg.mocap
        pos_n = pos + rng.normal(0.0, mc.pos_std, 3) if mc.pos_std > 0 else pos.copy()
        if mc.att_std_deg > 0:
            dq = quat_from_rotvec(rng.normal(0.0, math.radians(mc.att_std_deg), 3))
            q_n = quat_mul(q, dq)
        else:
            q_n = q.copy()
        return MocapPose(t, pos_n, q_n)

    def wind_at(self, pos=None) -> np.ndarray:
        """Current wind (3,) NED m/s at pos (default: the vehicle's position)."""
        p = self.s[0:3] if pos is None else np.asarray(pos, dtype=float)
        return self.wind.at(p)

    # ------------------------------------------------------------------ stepping
    def step(self, dt: float) -> VehicleState:
        """Advance by dt seconds: runs every controller tick that ends by the requested time
        (the sum of all step durations), so fractional steps do not drift."""
        if not (dt >= 0.0) or math.isinf(dt):
            raise ValueError(f"dt: expected a finite duration >= 0, got {dt!r}")
        self._t_req += dt
        n = math.floor(self._t_req / self.dt + 1e-9) - self._tick
        for _ in range(max(n, 0)):
            self._tick_once()
        return self.state

    def _make_estimate(self) -> Estimate:
        s = self.s
        nc = self.cfg.noise
        pos = s[0:3].copy()
        vel = s[3:6].copy()
        if nc.pos_std > 0:
            pos += self.rng_est.normal(0.0, nc.pos_std, 3)
        if nc.vel_std > 0:
            vel += self.rng_est.normal(0.0, nc.vel_std, 3)
        if self._ext_pos is not None:
            pos = self._ext_pos.copy()
        if self._ext_vel is not None:
            vel = self._ext_vel.copy()
        return Estimate(self.t, pos, vel, s[6:10].copy())

    def _tick_once(self) -> None:
        dt = self.dt
        while self._pending and self._pending[0][0] <= self.t + 1e-9:
            self._apply_target(self._pending.popleft()[1])
        est = self._make_estimate()
        self._estimate = est
        s = self.s
        tgt = self.target
        omega = s[10:13]
        if self.cfg.noise.gyro_std > 0:
            omega = omega + self.rng_est.normal(0.0, self.cfg.noise.gyro_std, 3)

        if self.armed:
            if self.landed and self._wants_takeoff(est.pos, tgt):
                self.landed = False
            u = self.controller.update(
                est.pos, est.vel, est.q, omega, tgt.pos, tgt.vel, tgt.acc, tgt.yaw, self.landed
            )
        else:
            self.controller.reset()
            u = np.zeros(self.model.n_rotors)
        self._u = u
        md = self.model
        self._w_cmd = np.clip(md.w_max * np.sqrt(u), md.w_min, md.w_max) if self.armed else 0 * u

        wind = self.wind.at(s[0:3])
        v0 = s[3:6].copy()
        if self.armed or not self.on_ground or np.any(s[13:] > 1.0):
            s_new = self.dynamics.rk4(s, self._w_cmd, wind, dt)
        else:
            s_new = s.copy()  # resting on the ground with motors stopped
        if self.cfg.noise.motor_std > 0 and self.armed:
            s_new[13:] = np.clip(
                s_new[13:] + self.rng_est.normal(0.0, self.cfg.noise.motor_std, md.n_rotors),
                md.w_min,
                md.w_max,
            )
        self.on_ground = self.dynamics.ground_contact(s_new)
        self.s = s_new
        self._acc = (s_new[3:6] - v0) / dt
        self.wind.advance()
        self._tick += 1
        self.t = self._tick * dt
        self._history.append((self.t, s_new[0:3].copy(), s_new[6:10].copy()))
        if self.armed and not self.landed and self.on_ground and self._settled_on_ground(tgt):
            self.landed = True

    def _wants_takeoff(self, pos: np.ndarray, tgt: Target) -> bool:
        """PX4's takeoff gate: climb only when the setpoint asks for it."""
        if not math.isnan(tgt.pos[2]) and tgt.pos[2] < pos[2] - TAKEOFF_DZ:
            return True
        if not math.isnan(tgt.vel[2]) and tgt.vel[2] < -TAKEOFF_VZ:
            return True
        return not math.isnan(tgt.acc[2]) and tgt.acc[2] < -TAKEOFF_VZ

    def _settled_on_ground(self, tgt: Target) -> bool:
        """Land detection: on the ground and the setpoint does not ask to climb."""
        return not self._wants_takeoff(self.s[0:3], tgt)


__all__ = ["PX4_PARAMS", "Estimate", "MocapPose", "Simulator", "Target", "VehicleState"]
