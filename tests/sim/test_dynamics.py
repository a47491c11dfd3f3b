"""The NED/FRD dynamics equal rotorpy's (ENU/FLU) state derivative, frames converted."""

import numpy as np
import pytest
from rotorpy.vehicles.multirotor import Multirotor

from tools.sim import build_vehicle
from tools.sim.dynamics import Dynamics
from tools.sim.frames import (
    T_NED_ENU,
    q_enu_flu_to_ned_frd,
    q_ned_frd_to_enu_flu,
    quat_from_rotvec,
    quat_to_dcm,
)


def _to_rotorpy(s_ned: np.ndarray, wind_ned: np.ndarray) -> np.ndarray:
    """NED/FRD state (17,) -> rotorpy ENU/FLU state (20,) [x, v, q xyzw, w, wind, rotors]."""
    q_enu = q_ned_frd_to_enu_flu(s_ned[6:10])
    out = np.zeros(20)
    out[0:3] = T_NED_ENU @ s_ned[0:3]
    out[3:6] = T_NED_ENU @ s_ned[3:6]
    out[6:10] = [q_enu[1], q_enu[2], q_enu[3], q_enu[0]]
    out[10:13] = np.diag([1.0, -1.0, -1.0]) @ s_ned[10:13]
    out[13:16] = T_NED_ENU @ wind_ned
    out[16:20] = s_ned[13:17]
    return out


@pytest.mark.parametrize("preset", ["micro270", "sih"])
def test_derivative_matches_rotorpy(preset):
    rng = np.random.default_rng(3)
    model = build_vehicle(preset)
    ours = Dynamics(model)
    ref = Multirotor(model.to_rotorpy(), aero=True, enable_ground=False)
    P = np.diag([1.0, -1.0, -1.0])
    for _ in range(20):
        s = np.zeros(17)
        s[0:3] = rng.normal(0, 1, 3) - [0, 0, 3]  # well above the ground
        s[3:6] = rng.normal(0, 2, 3)
        s[6:10] = quat_from_rotvec(rng.normal(0, 0.5, 3))
        s[10:13] = rng.normal(0, 2, 3)
        s[13:17] = rng.uniform(0.3, 0.9, 4) * model.w_max
        wind = rng.normal(0, 1, 3)
        w_cmd = rng.uniform(0.2, 1.0, 4) * model.w_max
        d_ours = ours.derivative(s, w_cmd, wind)
        d_ref = ref._s_dot_fn(0.0, _to_rotorpy(s, wind), w_cmd)
        np.testing.assert_allclose(d_ours[0:3], T_NED_ENU @ d_ref[0:3], atol=1e-9)
        np.testing.assert_allclose(d_ours[3:6], T_NED_ENU @ d_ref[3:6], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(d_ours[10:13], P @ d_ref[10:13], rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(d_ours[13:17], d_ref[16:20], rtol=1e-12)
        # attitude rate: compare dR/dt of both
        q_ref = np.r_[d_ref[9], d_ref[6:9]]  # dq/dt, w x y z, ENU/FLU
        dq_ned = q_enu_flu_to_ned_frd(q_ref)
        h = 1e-7
        R1 = quat_to_dcm(s[6:10] + h * d_ours[6:10])
        R2 = quat_to_dcm(s[6:10] + h * dq_ned)
        np.testing.assert_allclose(R1, R2, atol=1e-12)


def test_rk4_tracks_rotorpy_solve_ivp():
    """A 1 s free flight with fixed rotor commands: RK4 at 250 Hz vs rotorpy's RK45 step."""
    model = build_vehicle("micro270")
    ours = Dynamics(model)
    ref = Multirotor(model.to_rotorpy(), aero=True, enable_ground=False)
    s = np.zeros(17)
    s[2] = -5.0
    s[6:10] = quat_from_rotvec(np.array([0.1, -0.05, 0.3]))
    s[13:17] = 0.65 * model.w_max
    w_cmd = model.w_max * np.array([0.66, 0.65, 0.655, 0.657])
    wind = np.array([0.5, -0.2, 0.0])
    state = ref._unpack_state(_to_rotorpy(s, wind))
    state = {k: np.array(v) for k, v in state.items()}
    for _ in range(250):
        s = ours.rk4(s, w_cmd, wind, 1 / 250)
        state = ref.step(state, {"cmd_motor_speeds": w_cmd}, 1 / 250)
        state["wind"] = T_NED_ENU @ wind
    np.testing.assert_allclose(s[0:3], T_NED_ENU @ state["x"], atol=2e-4)
    np.testing.assert_allclose(s[3:6], T_NED_ENU @ state["v"], atol=5e-4)


def test_frames_conversions():
    q_north = np.array([1.0, 0.0, 0.0, 0.0])  # level, nose north
    q_enu = q_ned_frd_to_enu_flu(q_north)
    R = quat_to_dcm(q_enu)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)  # nose +y (N)
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-12)  # FLU up = up
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = quat_from_rotvec(rng.normal(0, 1, 3))
        back = q_enu_flu_to_ned_frd(q_ned_frd_to_enu_flu(q))
        np.testing.assert_allclose(quat_to_dcm(back), quat_to_dcm(q), atol=1e-12)
        v_frd = rng.normal(0, 1, 3)
        np.testing.assert_allclose(
            T_NED_ENU @ (quat_to_dcm(q) @ v_frd),
            quat_to_dcm(q_ned_frd_to_enu_flu(q)) @ (np.diag([1.0, -1.0, -1.0]) @ v_frd),
            atol=1e-12,
        )


def test_px4_mixer_normalization_for_quad_x():
    from tools.sim.controller import px4_mixer

    for preset in ("micro270", "sih"):
        m = build_vehicle(preset)
        mix = px4_mixer(m.rotor_pos, m.yaw_dir, m.k_m / m.k_eta)
        np.testing.assert_allclose(np.abs(mix[:, 0:2]), np.sqrt(0.5), rtol=1e-9)
        np.testing.assert_allclose(np.abs(mix[:, 2]), 1.0, rtol=1e-9)
        np.testing.assert_allclose(mix[:, 3], 1.0, rtol=1e-9)
        # positive roll torque (right side down, FRD +x) raises the left rotors (y < 0)
        assert np.all((mix[:, 0] > 0) == (m.rotor_pos[:, 1] < 0))


def test_sih_preset_is_rotorpys_px4_sihsim_quadx():
    from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params

    back = build_vehicle("sih").to_rotorpy()
    for key in ("mass", "Ixx", "Iyy", "Izz", "k_eta", "k_m", "tau_m", "rotor_speed_max"):
        assert back[key] == pytest.approx(quad_params[key])
    for k, v in quad_params["rotor_pos"].items():
        np.testing.assert_allclose(back["rotor_pos"][k], v)
    np.testing.assert_array_equal(back["rotor_directions"], quad_params["rotor_directions"])


def test_micro270_matches_table_4_1():
    m = build_vehicle("micro270")
    assert m.mass == 0.270
    span = np.ptp(m.rotor_pos[:, 0]) + 3 * 0.0254  # motor spacing + one propeller diameter
    assert span == pytest.approx(0.20, abs=0.005)
    assert 2.0 < 4 * m.thrust_max / (m.mass * 9.81) < 3.0  # thrust/weight of a 3S 3" micro
    assert m.param_defaults["MPC_THR_HOVER"] == pytest.approx(m.hover_throttle, abs=0.005)
