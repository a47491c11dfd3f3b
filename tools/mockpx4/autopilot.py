"""The flight stack of the mock autopilot on top of the simulator: EKF2 model, commander and
battery, advanced one controller tick at a time. No I/O and no clocks: the simulated time is
``sim.state.t``, so it runs in real time (in ``MockVehicle``) or as fast as it can (in tests).

Frames: the estimator and the commander work in the EKF frame, whose heading differs from the
true NED frame by ``est.delta``; the simulator's controller uses the true attitude, so the
estimate and the target are rotated by ``-delta`` before they reach it. The controller then
commands the same thrust directions PX4's controller would with its own (possibly wrong)
heading, and a vehicle whose vision frame disagrees with its heading flies a rotated frame.
Simplification: in Descend without a position (PX4 flies it level at a fixed descent thrust),
the controller uses the simulator's own velocity, i.e. an ideal level descent.
"""

from __future__ import annotations

import math

import numpy as np

from tools.sim.frames import quat_from_yaw, quat_mul, yaw_of

from .battery import Battery
from .commander import Commander, Links
from .estimator import Estimate, VisionEstimator, rotate_xy
from .modes import FlightMode
from .px4params import DEFAULT_PX4, ParamTable

GRAVITY = 9.80665


class FlightParams:
    """The parameter view of the flight stack: the autopilot table (active values) over the
    simulator's controller parameters."""

    def __init__(self, table: ParamTable, sim_params: dict[str, float]) -> None:
        self.table = table
        self.sim_params = sim_params

    def get(self, name: str, default: float | None = None) -> float | None:
        v = self.table.active.get(name)
        return v if v is not None else self.sim_params.get(name, default)

    def __getitem__(self, name: str) -> float:
        v = self.get(name)
        if v is None:
            raise KeyError(name)
        return v


class Autopilot:
    """EKF2 model + commander + battery over a ``tools.sim.Simulator``.

    ``est`` is the estimate after the last ``step`` (EKF frame: what LOCAL_POSITION_NED and
    ATTITUDE report); ``target`` the position controller's input of that step (EKF frame: what
    POSITION_TARGET_LOCAL_NED reports, None while disarmed); ``links`` the RC / GCS links the
    commander sees.
    """

    def __init__(
        self,
        sim,
        table: ParamTable | None = None,
        seed: int = 0,
        px4: str = DEFAULT_PX4,
        lag_s: tuple[float, float, float] | None = None,
    ) -> None:
        self.sim = sim
        self.px4 = px4  # the PX4 line followed ("1.14" or "1.17")
        self.table = table if table is not None else ParamTable("fresh")
        self.params = FlightParams(self.table, sim.params)
        self.commander = Commander(sim, self.params, px4)
        rng = np.random.default_rng(seed + 7919)
        self.estimator = VisionEstimator(self.params, rng, px4, lag_s)
        self.battery = Battery()
        self.links = Links()
        st = sim.state
        self.est = Estimate(np.full(3, np.nan), np.zeros(3), yaw_of(st.q), False, False, 0.0)
        self.target = None  # the commander's target of the last step (EKF frame), None disarmed

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return float(self.sim.state.t)

    @property
    def est_valid(self) -> bool:
        """PX4's local position is valid (horizontal and vertical)."""
        return bool(self.est.xy_valid and self.est.z_valid)

    def add_vision(self, t_rx: float, p: np.ndarray, yaw: float | None, frame: str) -> str | None:
        """A vision sample (3,) [m] in ``frame`` with yaw [rad] (or None) received at simulated
        time ``t_rx`` [s]; returns why EKF2 dropped it, or None."""
        st = self.sim.state
        return self.estimator.add_vision(t_rx, p, yaw, frame, st.pos, yaw_of(st.q))

    def set_origin(self, lat: float, lon: float, alt: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: lat, lon [deg], alt AMSL [m]; False when refused."""
        if not self.commander.set_origin(lat, lon, alt):
            return False
        self.estimator.on_origin(float(alt))
        return True

    def step(self) -> None:
        """Estimate, decide, command, and advance the simulator by one controller tick."""
        sim = self.sim
        st = sim.state
        est = self.estimator.update(st.t, st.pos, st.vel, yaw_of(st.q), self.commander.armed)
        self.est = est
        d = est.delta
        descend = self.commander.mode == FlightMode.DESCEND and not self.est_valid
        p = est.pos
        if math.isfinite(p[0] + p[1] + p[2]) and not descend:
            sim.set_position_estimate(rotate_xy(est.pos, -d), rotate_xy(est.vel, -d))
        else:  # no estimate yet, or Descend on the IMU alone: the simulator's own
            sim.set_position_estimate(None)
        target = self.commander.update(st.t, est, self.links, bool(st.landed))
        self.target = target
        if target is not None:

            def rot(v):
                return None if v is None else rotate_xy(np.asarray(v, float), -d)

            yaw = None if target.yaw is None else target.yaw - d
            sim.set_target(pos=rot(target.pos), vel=rot(target.vel), acc=rot(target.acc), yaw=yaw)
        thrust_ratio = float(np.linalg.norm(st.acc - np.array([0.0, 0.0, GRAVITY])) / GRAVITY)
        self.battery.step(sim.dt, bool(st.armed), thrust_ratio)
        sim.step(sim.dt)

    def attitude_q(self) -> np.ndarray:
        """The EKF's attitude (w, x, y, z): the true attitude with the heading error."""
        return quat_mul(quat_from_yaw(self.est.delta), self.sim.state.q)
