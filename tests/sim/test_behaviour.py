"""Determinism, ground contact, landing, parameters, config errors, disturbances, mocap."""

import math

import numpy as np
import pytest

from tools.sim import PX4_PARAMS, SimConfig, Simulator
from tools.sim.frames import quat_conj, quat_mul

NOISY = {
    "wind": {"steady": [0.5, 0.0, 0.0], "dryden_sigma": [0.3, 0.3, 0.1]},
    "noise": {"pos_std": 0.002, "vel_std": 0.01, "gyro_std": 0.001, "motor_std": 10.0},
}


def _fly(seed: int, cfg: dict = NOISY, t: float = 4.0) -> np.ndarray:
    sim = Simulator(SimConfig.from_dict(cfg), seed=seed)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0))
    out = []
    for _ in range(int(t / 0.1)):
        out.append(sim.step(0.1).pos)
    return np.array(out)


def test_same_seed_same_flight_different_seed_different_flight():
    a = _fly(7)
    b = _fly(7)
    c = _fly(8)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-4


def test_reset_replays_the_same_flight():
    sim = Simulator(SimConfig.from_dict(NOISY), seed=3)
    runs = []
    for _ in range(2):
        sim.reset()
        sim.arm()
        sim.set_target(pos=(0.0, 0.0, -1.0))
        runs.append(sim.step(2.0).pos)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_armed_without_climb_setpoint_stays_on_ground():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -0.05))  # below the takeoff threshold
    st = sim.step(3.0)
    assert st.on_ground and st.landed and st.armed
    assert st.pos[2] == 0.0


def test_takeoff_land_never_falls_through_ground():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0))
    z = []
    for _ in range(300):
        z.append(sim.step(0.02).pos[2])
    assert min(z) < -0.9
    sim.set_target(pos=(np.nan, np.nan, np.nan), vel=(0.0, 0.0, 0.7))  # descend like PX4 Land
    for _ in range(400):
        st = sim.step(0.02)
        z.append(st.pos[2])
    assert max(z) <= 0.0
    assert st.on_ground and st.landed
    assert np.all(st.motors == 0.0)
    sim.disarm()
    st = sim.step(1.0)
    assert st.on_ground and not st.armed and np.all(st.rotor_speeds < 1.0)


def test_kill_in_air_falls_to_ground_and_stays():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0))
    sim.step(5.0)
    sim.kill()
    st = sim.step(0.2)
    assert st.vel[2] > 1.0  # falling
    st = sim.step(2.0)
    assert st.on_ground and st.pos[2] == 0.0 and not st.armed
    assert np.linalg.norm(st.vel) < 1e-6


def test_velocity_only_target():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0))
    sim.step(5.0)
    sim.set_target(vel=(0.5, -0.3, 0.0))
    st = sim.step(4.0)
    np.testing.assert_allclose(st.vel, [0.5, -0.3, 0.0], atol=0.03)


def test_yaw_target_is_followed():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0), yaw=math.radians(60))
    st = sim.step(8.0)
    assert abs(math.degrees(2 * math.atan2(st.q[3], st.q[0])) - 60.0) < 2.0
    assert np.linalg.norm(st.pos - [0, 0, -1.0]) < 0.03


def test_set_param_validates_range_and_keeps_old_value():
    sim = Simulator(SimConfig(), seed=0)
    assert sim.params["MPC_XY_P"] == PX4_PARAMS["MPC_XY_P"].default == 0.95
    with pytest.raises(ValueError, match="MPC_XY_P"):
        sim.set_param("MPC_XY_P", 5.0)
    assert sim.params["MPC_XY_P"] == 0.95
    with pytest.raises(ValueError, match="NOT_A_PARAM"):
        sim.set_param("NOT_A_PARAM", 1.0)
    with pytest.raises(ValueError, match="EKF2_EV_CTRL"):
        sim.set_param("EKF2_EV_CTRL", 2.5)
    assert sim.set_param("MPC_XY_P", 1.2) == 1.2
    assert sim.controller.pos_p[0] == 1.2


def test_param_gain_changes_the_response():
    def rise(gain: float) -> float:
        sim = Simulator(SimConfig.from_dict({"params": {"MPC_XY_P": gain}}), seed=0)
        sim.arm()
        sim.set_target(pos=(0.0, 0.0, -1.0))
        sim.step(6.0)
        sim.set_target(pos=(1.0, 0.0, -1.0))
        return sim.step(1.0).pos[0]

    assert rise(1.8) > rise(0.5) + 0.1


@pytest.mark.parametrize(
    ("cfg", "key"),
    [
        ({"wnd": {}}, "wnd"),
        ({"wind": {"stedy": [0, 0, 0]}}, "wind.stedy"),
        ({"wind": {"steady": [0, 0]}}, "wind.steady"),
        ({"vehicle": {"preset": "x500"}}, "vehicle.preset"),
        ({"vehicle": {"mas": 1.0}}, "vehicle.mas"),
        ({"vehicle": {"mass": -1.0}}, "vehicle.mass"),
        ({"noise": {"pos_std": -1.0}}, "noise.pos_std"),
        ({"mocap": {"delay_s": 0.1}}, "mocap.delay_s"),
        ({"params": {"MPC_Z_P": 3.0}}, "MPC_Z_P"),
        ({"controller": {"rate_hz": 10}}, "controller.rate_hz"),
    ],
)
def test_config_errors_name_the_key(cfg, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        SimConfig.from_dict(cfg)


def test_bad_inputs_raise():
    sim = Simulator(SimConfig(), seed=0)
    with pytest.raises(ValueError, match="pos"):
        sim.set_target(pos=(1.0, 2.0))
    with pytest.raises(ValueError, match="dt"):
        sim.step(-1.0)
    with pytest.raises(ValueError, match="pos_ned"):
        sim.reset(pos_ned=(0.0, 0.0, 1.0))


def test_steady_wind_is_rejected_with_tilt():
    sim = Simulator(SimConfig.from_dict({"wind": {"steady": [3.0, 0.0, 0.0]}}), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0))
    st = sim.step(15.0)
    assert np.linalg.norm(st.pos - [0.0, 0.0, -1.0]) < 0.03
    # the air moves north and drags the vehicle north: it leans south, into the wind
    w, x, y, z = st.q
    assert 2 * (x * z + w * y) > 0.01  # R[0, 2] > 0: thrust (-body z) points south, upwind


def test_dryden_turbulence_has_configured_intensity():
    wind = {"dryden_sigma": [0.5, 0.5, 0.2], "dryden_airspeed": 10.0}
    sim = Simulator(SimConfig.from_dict({"wind": wind}), seed=0)
    samples = []
    for _ in range(50000):
        sim.wind.advance()
        samples.append(sim.wind.at(np.zeros(3)))
    std = np.std(np.array(samples)[2000:], axis=0)
    np.testing.assert_allclose(std, [0.5, 0.5, 0.2], rtol=0.25)


def test_wind_field_varies_in_space():
    cfg = {
        "wind": {
            "gradient": [[0, 0.5, 0], [0, 0, 0], [0, 0, 0]],
            "column_speed": 2.0,
            "column_direction": [0, 1, 0],
            "column_radius": 0.5,
            "column_center": [3, 0, -1],
        }
    }
    sim = Simulator(SimConfig.from_dict(cfg), seed=0)
    np.testing.assert_allclose(sim.wind_at([0, 2, -1]), [1.0, 0, 0])
    np.testing.assert_allclose(sim.wind_at([3, 0, -1.2]), [0.0, 2.0, 0])


def test_setpoint_latency_delays_the_response():
    def first_move(latency: float) -> float:
        sim = Simulator(SimConfig.from_dict({"latency": {"setpoint": latency}}), seed=0)
        sim.arm()
        sim.set_target(pos=(0.0, 0.0, -1.0))
        sim.step(6.0)
        x0 = sim.state.pos[0]
        sim.set_target(pos=(1.0, 0.0, -1.0))
        for k in range(200):
            if sim.step(0.004).pos[0] - x0 > 0.01:
                return k * 0.004
        return math.inf

    assert first_move(0.2) - first_move(0.0) == pytest.approx(0.2, abs=0.02)


def test_mocap_pose_noise_and_delay():
    cfg = {"mocap": {"pos_std": 0.0005, "att_std_deg": 0.1, "delay": 0.048}}  # 12 ticks
    sim = Simulator(SimConfig.from_dict(cfg), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0))
    sim.step(5.0)
    sim.set_target(vel=(1.0, 0.0, 0.0))
    sim.step(3.0)
    pos_err, ang_err = [], []
    for _ in range(300):
        sim.step(0.004)
        hist = {round(t, 6): (p, q) for t, p, q in sim._history}
        pose = sim.mocap_pose()
        assert pose.t == pytest.approx(sim.t - 0.048, abs=1e-9)
        p_true, q_true = hist[round(pose.t, 6)]
        pos_err.append(pose.pos - p_true)
        dq = quat_mul(quat_conj(q_true), pose.q)
        ang_err.append(2 * np.asarray(dq[1:]) * np.sign(dq[0]))
    assert np.std(pos_err) == pytest.approx(0.0005, rel=0.2)
    assert np.degrees(np.std(ang_err)) == pytest.approx(0.1, rel=0.2)
    # delayed: at 1 m/s the pose lags the truth by about 5 cm
    assert sim.state.pos[0] - pose.pos[0] == pytest.approx(0.05, abs=0.01)


def test_external_position_estimate_drives_the_controller():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm()
    sim.set_target(pos=(0.0, 0.0, -1.0))
    sim.step(5.0)
    for _ in range(2000):  # a biased position source: believes it is 30 cm further east
        sim.set_position_estimate(sim.state.pos + np.array([0.0, 0.3, 0.0]))
        st = sim.step(0.004)
    assert st.pos[1] == pytest.approx(-0.3, abs=0.03)
    assert sim.estimate.pos[1] == pytest.approx(0.0, abs=0.03)
    sim.set_position_estimate(None)
    st = sim.step(8.0)
    assert abs(st.pos[1]) < 0.05


def test_arming_keeps_a_fresh_setpoint_but_not_a_stale_one():
    sim = Simulator(SimConfig(), seed=0)
    sim.set_target(pos=(0.0, 0.0, -1.0))  # streamed before arming (offboard)
    sim.arm()
    assert sim.step(4.0).pos[2] < -0.8
    sim.set_target(vel=(0.0, 0.0, 0.7))
    sim.step(5.0)
    sim.disarm()
    sim.arm()  # the old setpoint is stale: hold on the ground
    st = sim.step(2.0)
    assert st.on_ground and st.landed
