"""The autopilot's position estimate: external vision (as EKF2 fuses it) or truth plus noise.

Model. With EKF2_EV_CTRL bit 0 (horizontal position) set, a vision sample received at wall
time ``t_rx`` becomes usable EKF2_EV_DELAY ms later. The estimate keeps that sample's error
(vision minus the true position at ``t_rx``) and propagates it with the true motion, as an
IMU-propagated filter would; so a vision stream that equals the truth plus noise gives an
estimate equal to the truth plus that noise, and a biased vision frame biases the estimate (and,
through the controller, the vehicle) by the same amount. Vision is "fresh" while the newest
sample is at most ``timeout`` (0.5 s) old. Without vision fusion the estimate is the simulator's
own (truth plus its configured ``[noise]``).

Frames: LOCAL_NED and LOCAL_FRD vision positions are both taken as the vehicle's NED frame (a
mocap frame aligned with north, as a lab sets it up); PX4 would additionally rotate LOCAL_FRD by
the yaw alignment it estimates, which is the identity for an aligned mocap frame.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

EV_CTRL_HPOS = 1
EV_CTRL_VPOS = 2


@dataclass
class Estimate:
    """Position/velocity estimate, NED [m, m/s], and whether it is valid."""

    pos: np.ndarray
    vel: np.ndarray
    valid: bool


class PositionEstimator:
    """Local position estimate from vision samples or ground truth (see module docstring)."""

    def __init__(self, timeout: float = 0.5) -> None:
        self.timeout = timeout
        self._pending: deque[tuple[float, np.ndarray]] = deque()  # (t_rx, error NED)
        self._error: np.ndarray | None = None
        self._t_last_rx: float | None = None
        self.samples = 0

    def add_vision(self, t_rx: float, p_ned: np.ndarray, p_true: np.ndarray) -> None:
        """A vision position (NED, 3,) received at wall time ``t_rx`` [s]; NaN entries ignored."""
        err = np.asarray(p_ned, float) - p_true
        if not np.all(np.isfinite(err)):
            return
        self._pending.append((t_rx, err))
        self._t_last_rx = t_rx
        self.samples += 1

    def vision_age(self, t: float) -> float:
        """Seconds since the last vision sample arrived (inf if none ever)."""
        return float("inf") if self._t_last_rx is None else t - self._t_last_rx

    def vision_fresh(self, t: float) -> bool:
        """A vision sample arrived within ``timeout``."""
        return self.vision_age(t) <= self.timeout

    def update(
        self,
        t: float,
        p_true: np.ndarray,
        base_pos: np.ndarray,
        base_vel: np.ndarray,
        ev_ctrl: int,
        ev_delay_s: float,
    ) -> Estimate:
        """The estimate at simulated time ``t`` [s].

        ``base_pos``/``base_vel`` (3,) NED: the estimate without vision (the simulator's truth
        plus its configured noise); vision replaces the position axes EKF2_EV_CTRL selects.
        """
        while self._pending and self._pending[0][0] + ev_delay_s <= t:
            self._error = self._pending.popleft()[1]
        if not ev_ctrl & (EV_CTRL_HPOS | EV_CTRL_VPOS):
            return Estimate(np.asarray(base_pos, float), np.asarray(base_vel, float), True)
        pos = np.array(base_pos, float)
        if self._error is not None:
            fused = p_true + self._error
            if ev_ctrl & EV_CTRL_HPOS:
                pos[:2] = fused[:2]
            if ev_ctrl & EV_CTRL_VPOS:
                pos[2] = fused[2]
        fresh = self._error is not None and self.vision_fresh(t)
        return Estimate(pos, np.asarray(base_vel, float), fresh)
