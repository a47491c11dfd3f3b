"""Closed-loop tracking: per-axis step responses and the reference figure-eight."""

import numpy as np
import pytest

from tools.sim import SimConfig, Simulator

HOVER = np.array([0.0, 0.0, -1.5])


def _hovering(preset="micro270", **cfg) -> Simulator:
    sim = Simulator(SimConfig.from_dict({"vehicle": {"preset": preset}, **cfg}), seed=0)
    sim.arm()
    sim.set_target(pos=HOVER)
    sim.step(8.0)
    return sim


def _step(sim: Simulator, axis: int, size: float, duration: float = 8.0, dt: float = 0.02):
    target = HOVER.copy()
    target[axis] += size
    sim.set_target(pos=target)
    y = []
    for _ in range(round(duration / dt)):
        y.append(sim.step(dt).pos[axis])
    return np.arange(1, len(y) + 1) * dt, (np.array(y) - HOVER[axis]) / size


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_step_response_is_px4_like(axis):
    """1 m steps (down axis: 1 m up): 10-90 % rise 0.8-3 s, overshoot < 25 %, settles."""
    sim = _hovering()
    size = -1.0 if axis == 2 else 1.0
    t, y = _step(sim, axis, size)
    t10 = t[np.argmax(y >= 0.1)]
    t90 = t[np.argmax(y >= 0.9)]
    assert 0.8 < t90 - t10 < 3.0
    assert y.max() < 1.25
    assert np.all(np.abs(y[t > 6.0] - 1.0) < 0.05)


def _figure_eight(sim: Simulator, feedforward: bool, duration: float = 4 * np.pi):
    """north = 0.5 sin(2t), east = cos(t), down = -1.5 at 50 Hz; mean error after one lap.

    feedforward: also send the velocity and acceleration of the path.
    """
    sim.set_target(pos=(0.0, 1.0, -1.5))
    sim.step(6.0)
    errs = []
    dt = 0.02
    for k in range(int(duration / dt)):
        t = k * dt
        pos = np.array([0.5 * np.sin(2 * t), np.cos(t), -1.5])
        vel = np.array([np.cos(2 * t), -np.sin(t), 0.0]) if feedforward else None
        acc = np.array([-2 * np.sin(2 * t), -np.cos(t), 0.0]) if feedforward else None
        sim.set_target(pos=pos, vel=vel, acc=acc)
        st = sim.step(dt)
        t1 = t + dt
        if t1 >= 2 * np.pi:
            want = np.array([0.5 * np.sin(2 * t1), np.cos(t1), -1.5])
            errs.append(np.linalg.norm(st.pos - want))
    return float(np.mean(errs))


def test_figure_eight_shows_lag_and_drag():
    """Position-only setpoints: the feedback alone lags by tens of centimetres."""
    e_pos = _figure_eight(_hovering(), feedforward=False)
    assert 0.3 < e_pos < 1.5
    # feed-forward removes most of it: what a learned input series can exploit
    e_ff = _figure_eight(_hovering(), feedforward=True)
    assert e_ff < 0.3 * e_pos


def test_drag_adds_repetitive_error():
    """More drag, larger error on the same figure-eight (a repetitive disturbance)."""
    base = _figure_eight(_hovering(), feedforward=True, duration=3 * np.pi)
    draggy = _figure_eight(
        _hovering(vehicle={"preset": "micro270", "drag_scale": 8.0}),
        feedforward=True,
        duration=3 * np.pi,
    )
    assert draggy > 1.5 * base


def test_velocity_and_tilt_limits_hold_on_a_large_step():
    params = {
        "MPC_XY_VEL_MAX": 2.0,
        "MPC_TILTMAX_AIR": 20.0,
        "MPC_XY_VEL_P_ACC": 4.0,
        "MPC_Z_VEL_MAX_UP": 1.0,
    }
    sim = _hovering(params=params)
    sim.set_target(pos=(8.0, 0.0, -4.0))
    speeds, tilts, climbs = [], [], []
    for _ in range(300):
        st = sim.step(0.02)
        speeds.append(np.hypot(st.vel[0], st.vel[1]))
        climbs.append(-st.vel[2])
        _w, x, y, _z = st.q
        tilts.append(np.degrees(np.arccos(1 - 2 * (x * x + y * y))))
    assert 1.8 < max(speeds) < 2.15
    assert 15.0 < max(tilts) < 22.0
    assert 0.9 < max(climbs) < 1.1
