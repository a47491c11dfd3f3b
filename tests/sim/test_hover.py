"""Hover, ground contact and arming behaviour of the in-process simulator."""

import numpy as np
import pytest

from tools.sim import SimConfig, Simulator


@pytest.mark.parametrize("preset", ["micro270", "sih"])
def test_hover_is_stable_at_commanded_point(preset):
    sim = Simulator(SimConfig.from_dict({"vehicle": {"preset": preset}}), seed=1)
    sim.arm()
    target = np.array([0.3, -0.2, -1.5])
    sim.set_target(pos=target)
    sim.step(10.0)
    errs = []
    for _ in range(50):
        st = sim.step(0.1)
        errs.append(np.linalg.norm(st.pos - target))
    assert max(errs) < 0.02
    assert np.linalg.norm(st.vel) < 0.02
    assert not st.on_ground and not st.landed


def test_disarmed_vehicle_sits_on_ground():
    sim = Simulator(SimConfig(), seed=0)
    sim.set_target(pos=(0.0, 0.0, -2.0))
    st = sim.step(2.0)
    assert st.on_ground and not st.armed
    assert st.pos[2] == 0.0
    assert np.all(st.rotor_speeds == 0.0)


def test_hover_with_non_repetitive_disturbances_stays_close():
    cfg = {
        "wind": {"steady": [1.0, -0.5, 0.0], "dryden_sigma": [0.3, 0.3, 0.1]},
        "noise": {"pos_std": 0.001, "vel_std": 0.01, "gyro_std": 0.002, "motor_std": 20.0},
    }
    sim = Simulator(SimConfig.from_dict(cfg), seed=5)
    sim.arm()
    target = np.array([0.0, 0.0, -1.5])
    sim.set_target(pos=target)
    sim.step(10.0)
    errs = [np.linalg.norm(sim.step(0.1).pos - target) for _ in range(100)]
    assert 0.002 < np.mean(errs) < 0.15  # it moves, but it holds its point


@pytest.mark.parametrize("mass", [0.22, 0.33])
def test_hover_thrust_estimator_learns_an_unexpected_mass(mass):
    """MPC_THR_HOVER is the nominal airframe's; PX4's estimator finds the real hover thrust."""
    sim = Simulator(SimConfig.from_dict({"vehicle": {"mass": mass}}), seed=0)
    assert sim.params["MPC_THR_HOVER"] == pytest.approx(0.43)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.5))
    sim.step(12.0)
    assert sim.controller.thr_hover == pytest.approx(sim.model.hover_throttle, abs=0.01)
    assert abs(sim.state.pos[2] + 1.5) < 0.01


def test_thrust_loss_is_absorbed_in_flight():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.5))
    sim.step(8.0)
    sim.set_thrust_scale(0.85)  # battery sag
    dips = [sim.step(0.05).pos[2] for _ in range(200)]
    assert max(dips) > -1.47  # it sinks first ...
    assert abs(dips[-1] + 1.5) < 0.01  # ... and recovers
    assert sim.controller.thr_hover > sim.params["MPC_THR_HOVER"] + 0.04
    with pytest.raises(ValueError, match="scale"):
        sim.set_thrust_scale(0.1)
