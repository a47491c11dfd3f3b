"""The flight stack of the mock autopilot on top of the simulator: estimator, commander and
battery, advanced one controller tick at a time. No I/O and no clocks: the simulated time is
``sim.state.t``, so it runs in real time (in ``MockVehicle``) or as fast as it can (in tests).
"""

from __future__ import annotations

import numpy as np

from .battery import Battery
from .commander import Commander, CommanderConfig
from .estimator import EV_CTRL_HPOS, EV_CTRL_VPOS, PositionEstimator

GRAVITY = 9.80665


class Autopilot:
    """Estimator + commander + battery over a ``tools.sim.Simulator``.

    ``est_pos``/``est_vel`` (3,) NED [m, m/s] and ``est_valid`` are the autopilot's local
    position estimate after the last ``step`` (what LOCAL_POSITION_NED reports).
    """

    def __init__(self, sim, commander: CommanderConfig | None = None) -> None:
        self.sim = sim
        self.commander = Commander(sim, sim.params, commander)
        self.estimator = PositionEstimator()
        self.battery = Battery()
        self.est_pos = np.zeros(3)
        self.est_vel = np.zeros(3)
        self.est_valid = False

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return float(self.sim.state.t)

    @property
    def vision_required(self) -> bool:
        """EKF2_EV_CTRL asks for external vision position."""
        return bool(int(self.sim.params.get("EKF2_EV_CTRL", 0)) & (EV_CTRL_HPOS | EV_CTRL_VPOS))

    def add_vision(self, t_rx: float, p_ned: np.ndarray) -> None:
        """A vision position (3,) NED [m] received at simulated time ``t_rx`` [s]."""
        self.estimator.add_vision(t_rx, p_ned, np.asarray(self.sim.state.pos, float))

    def step(self) -> None:
        """Estimate, decide, command, and advance the simulator by one controller tick."""
        sim = self.sim
        st = sim.state
        base = sim.estimate
        need_vision = self.vision_required
        est = self.estimator.update(
            st.t,
            st.pos,
            base.pos,
            base.vel,
            int(sim.params.get("EKF2_EV_CTRL", 0)),
            float(sim.params.get("EKF2_EV_DELAY", 0.0)) * 1e-3,
        )
        self.est_pos, self.est_vel, self.est_valid = est.pos, est.vel, est.valid
        # The controller flies on the autopilot's estimate (vision-based when fused).
        sim.set_position_estimate(est.pos if need_vision and self.estimator.samples else None)
        target = self.commander.update(
            st.t,
            est.pos,
            est.vel,
            st.q,
            bool(st.landed),
            need_vision,
            self.estimator.vision_fresh(st.t),
        )
        if target is not None:
            sim.set_target(pos=target.pos, vel=target.vel, acc=target.acc, yaw=target.yaw)
        thrust_ratio = float(np.linalg.norm(st.acc - np.array([0.0, 0.0, GRAVITY])) / GRAVITY)
        self.battery.step(sim.dt, bool(st.armed), thrust_ratio)
        sim.step(sim.dt)
