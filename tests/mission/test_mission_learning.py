"""Configuration -> lifted model and learner, checked by learning on a simulated plant."""

import dataclasses

import numpy as np
import pytest
from scipy import signal

from learner import KalmanILC, LiftedModel, PTypeILC, QuadraticILC
from mission.config import load_config
from mission.learning import (
    build_grid,
    build_learner,
    build_model,
    nominal_input,
    start_state,
)
from mission.model_file import AxisModel, ModelFile, model_to_toml, px4_nominal_model

NONE = {"trajectory.feedforward": "none"}
"""Position-only: these tests use position-loop models and plants."""


def _e_pos(Y, Yd):
    return float(np.linalg.norm(Y - Yd, axis=1).mean())


def test_default_model_is_the_zoh_discretised_default_transfer_functions() -> None:
    from mission.model_file import default_model

    cfg = load_config(overrides={"trajectory.axes": "ned"})
    _, grid = build_grid(cfg)
    model = build_model(cfg.model, grid)
    assert (model.nu, model.ny, model.n_samples) == (3, 3, grid.n_samples)
    assert model.dt == pytest.approx(0.05)
    # unit step on each axis vs scipy's ZOH discretisation, delayed by the model's delay rounded
    # to whole samples (0.144 s -> 3 on N, E; 0.044 s -> 1 on D)
    U = np.ones((grid.n_samples, 3))
    Y = model.predict(U)
    N = grid.n_samples
    for i, (num, den, delay) in enumerate(default_model().transfer_functions()):
        d = round(delay / 0.05)
        assert d == (3 if i < 2 else 1)
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete(signal.tf2ss(num, den), 0.05, method="zoh")
        _, y, _ = signal.dlsim((Ad, Bd, Cd, Dd, 0.05), np.ones(N + 2))
        # y(k) of dlsim is the response at k dt to u from 0; our Y[k] is at (k + 1) dt with a
        # d-sample input delay, i.e. dlsim's y(k + 1 - d)
        expected = np.concatenate([np.zeros(d - 1), y[: N - d + 1, 0]])
        np.testing.assert_allclose(Y[:, i], expected, atol=1e-9)
        assert Y[-1, i] == pytest.approx(num[-1] / den[-1], abs=1e-3)


def test_model_file_text_is_used_and_required_when_configured() -> None:
    cfg = load_config(None, NONE)
    _, grid = build_grid(cfg)
    slow = AxisModel((1.0,), (1.0, 2.0, 1.0), 0.1)
    text = model_to_toml(ModelFile(axes={"n": slow, "e": slow, "d": slow}))
    model = build_model(cfg, grid, model_text=text)
    step = model.predict(np.ones((grid.n_samples, 2)))
    assert np.abs(step[:2]).max() < 1e-12 and step[2, 0] > 1e-4  # two samples of delay (0.1 s)
    assert not np.allclose(step, build_model(cfg, grid).predict(np.ones((grid.n_samples, 2))))
    with_file = load_config(overrides={"model.file": "identified.toml"})
    with pytest.raises(ValueError, match="model_text"):
        build_model(with_file.model, grid)


def test_each_algorithm_gets_its_configured_parameters() -> None:
    cfg = load_config('[learner]\npreset = "reference"\n', NONE)
    _, grid = build_grid(cfg)
    model = build_model(cfg, grid)
    kilc = build_learner(cfg.learner, model, grid)
    assert isinstance(kilc, KalmanILC)
    kp = kilc.kalman_params
    assert (kp.p0, kp.sigma, kp.eta) == (100.0, 0.1, 0.01)
    w = kilc.weights
    assert (w.e, w.du, w.u, w.v) == (1.0, 0.6, 0.0, 0.0)
    c = kilc.constraints
    assert (c.u_abs, c.du_dt, c.d2u_dt2, c.dt) == (4.0, 25.0, 20.0, pytest.approx(0.05))
    # the shipped defaults pin both ends to the hover point (equality constraints)
    hover = np.asarray(grid.start)[list(grid.axes)]
    np.testing.assert_allclose(c.first, hover)
    np.testing.assert_allclose(c.last, hover)
    free = dataclasses.replace(cfg.learner, first_equality=False, last_equality=False)
    c_free = build_learner(free, model, grid).constraints
    assert c_free.first is None and c_free.last is None
    q = build_learner(dataclasses.replace(cfg.learner, algorithm="qilc"), model, grid)
    assert isinstance(q, QuadraticILC)
    p = build_learner(
        dataclasses.replace(cfg.learner, algorithm="ptype", ptype_shift=2, ptype_cutoff=3.0),
        model,
        grid,
    )
    assert isinstance(p, PTypeILC)
    assert list(p.shift) == [2, 2] and p.cutoff_hz == 3.0 and list(p.gain) == [0.5, 0.5]
    auto = build_learner(
        dataclasses.replace(cfg.learner, algorithm="ptype", ptype_cutoff=0.0), model, grid
    )
    assert auto.filter_ba is None and np.all(auto.shift >= 1)  # the delay of the model
    # a schedule of sigma (per iteration) passes through
    sched = build_learner(dataclasses.replace(cfg.learner, sigma=(0.1, 0.05, 0.01)), model, grid)
    assert sched.kalman_params.sigma == (0.1, 0.05, 0.01)
    # a y_desired array instead of a grid (no start point: no equality constraints)
    arr = build_learner(free, model, grid.y_desired)
    np.testing.assert_allclose(arr.initial_input(), grid.y_desired)


class _Plant:
    """A decoupled 'true' plant unlike the default model, starting at rest at the start point,
    plus a repeating disturbance and seeded measurement noise."""

    def __init__(self, grid, seed=0):
        tfs = [
            ((1.5,), (1.0, 1.5, 1.5), 0.1),
            ((2.0,), (1.0, 2.2, 2.0), 0.05),
            ((3.0,), (1.0, 3.5, 3.0), 0.1),
        ]
        self.model = LiftedModel.from_transfer_functions(
            [tfs[i] for i in grid.axes], dt=grid.dt, n_samples=grid.n_samples
        )
        self.x0 = self.model.equilibrium_state(np.asarray(grid.start)[list(grid.axes)])
        t = grid.t_y[:, None]
        self.disturbance = 0.03 * np.sin(0.7 * t + np.arange(grid.ny))
        self.rng = np.random.default_rng(seed)

    def fly(self, U):
        Y = self.model.predict(U, x0=self.x0) + self.disturbance
        return Y + 0.001 * self.rng.normal(size=Y.shape)


@pytest.mark.parametrize("algorithm", ["kilc", "qilc"])
def test_learning_reduces_the_error_on_a_mismatched_plant(algorithm: str) -> None:
    # 3D learning around an off-centre hover point: the offset must not disturb learning
    cfg = load_config(
        overrides={
            **NONE,  # the plant is a position-only loop
            "learner.algorithm": algorithm,
            "trajectory.axes": "ned",
            "trajectory.hover_ne": [1.0, -0.5],
            "trajectory.omega": 0.8,
        }
    )
    _, grid = build_grid(cfg)
    model = build_model(cfg, grid)
    ilc = build_learner(cfg, model, grid)
    plant = _Plant(grid, seed=1)
    U = ilc.initial_input()
    errors = []
    for _ in range(5):
        Y = plant.fly(U)
        errors.append(_e_pos(Y, grid.y_desired))
        U = ilc.update(U, Y)
        assert np.all(np.isfinite(U))
    errors.append(_e_pos(plant.fly(U), grid.y_desired))
    ratios = np.array(errors) / errors[0]
    assert np.all(np.diff(errors) < 0), ratios
    assert ratios[-1] < 0.25, ratios


def test_equality_toggles_pin_the_ends_to_the_start_and_hover_point() -> None:
    cfg = load_config(
        overrides={
            "learner.first_equality": True,
            "learner.last_equality": True,
            "trajectory.hover_ne": [0.5, 0.2],
        }
    )
    _, grid = build_grid(cfg)
    model = build_model(cfg, grid)
    ilc = build_learner(cfg, model, grid)
    plant = _Plant(grid)
    U0 = ilc.initial_input()
    U1 = ilc.update(U0, plant.fly(U0))
    np.testing.assert_allclose(U1[0], [0.5, 0.2], atol=1e-6)
    np.testing.assert_allclose(U1[-1], [0.5, 0.2], atol=1e-6)
    assert np.abs(U1 - U0).max() > 0.05  # it did learn something
    with pytest.raises(ValueError, match="IlcGrid"):
        build_learner(cfg.learner, model, grid.y_desired)


def test_nominal_input_inverts_the_model() -> None:
    cfg = load_config(
        overrides={
            **NONE,
            "learner.initial_input": "nominal",
            "trajectory.hover_ne": [0.5, 0.0],
            # the inverse starts ahead of the start point: pinned ends would move it
            "learner.first_equality": False,
            "learner.last_equality": False,
        }
    )
    _, grid = build_grid(cfg)
    # the slow, short-delay loop, whose inverse stays inside the rate constraints (the
    # default model's 0.144 s delay asks for faster input changes at the start)
    model = build_model(cfg, grid, model_text=model_to_toml(px4_nominal_model()))
    U_nom = nominal_input(model, grid)
    x0 = model.equilibrium_state(np.asarray(grid.start)[:2])
    follow = _e_pos(model.predict(U_nom, x0=x0), grid.y_desired)
    raw = _e_pos(model.predict(grid.y_desired, x0=x0), grid.y_desired)
    assert follow < 0.02 * raw
    ilc = build_learner(cfg, model, grid)
    np.testing.assert_allclose(ilc.initial_input(), U_nom, atol=1e-9)  # within the constraints


# ---------------------------------------------------------------------- start state (D0)
def _start_case():
    from mission.model_file import default_model

    cfg = load_config()  # learning axes N, E
    _, grid = build_grid(cfg)
    model = build_model(cfg.model, grid)
    tfs = default_model().transfer_functions(grid.axes)
    return grid, model, tfs


def _kicked_state(model, tfs, s, dx):
    """Per axis the model state held at setpoint offset s[i] with plant state moved by dx[i]
    (continuous coordinates of scipy's tf2ss, which the ZOH model keeps), and the output and
    output rate of that state from the continuous transfer function."""
    xs, p, v = [], [], []
    for i, (block, (num, den, _)) in enumerate(zip(model.blocks, tfs, strict=True)):
        Ac, _, Cc, _ = signal.tf2ss(num, den)
        n = Ac.shape[0]
        x = block.equilibrium_state([s[i]])
        x[:n] += dx[i]
        xs.append(x)
        p.append(float((block.C @ x)[0]))
        v.append(float((Cc @ Ac @ dx[i])[0]))
    return np.concatenate(xs), np.array(p), np.array(v)


def _equilibrium_at(model, grid, pos):
    """The state of a vehicle at rest at `pos` whose setpoint was there too (a moved gate
    target): the equilibrium at the offset, not the start state of a flight."""
    return start_state(model, grid, pos, [0.0], pos[None, :], np.zeros((1, 3)))


def test_start_state_has_the_measured_position_and_velocity_and_the_held_setpoint():
    grid, model, tfs = _start_case()
    start = np.asarray(grid.start, dtype=float)
    s = np.array([0.0, 0.0])  # setpoint at the start point, as in a flight
    dx = [np.array([0.02, -0.03]), np.array([-0.01, 0.05])]  # e.g. after a gust
    x_true, p, v = _kicked_state(model, tfs, s, dx)
    pos, vel = start.copy(), np.zeros(3)
    pos[list(grid.axes)] += p
    vel[list(grid.axes)] = v
    x0 = start_state(model, grid, start, [0.0], pos[None], vel[None])
    np.testing.assert_allclose(x0, x_true, atol=1e-9)
    np.testing.assert_allclose(model.free_response(x0), model.free_response(x_true), atol=1e-9)
    # the equilibrium at the offset (a moved setpoint) predicts another free response
    D_eq = model.free_response(_equilibrium_at(model, grid, pos))
    assert np.max(np.abs(D_eq - model.free_response(x_true))) > 0.01


def test_start_state_averages_the_dwell_window():
    grid, model, _ = _start_case()
    start = np.asarray(grid.start, dtype=float)
    rng = np.random.default_rng(0)
    offset = np.array([0.04, -0.03, 0.0])  # at rest 4 / 3 cm off, setpoint at the start
    t = np.arange(0.0, 1.0, 0.01)  # a 1 s dwell of mocap at 100 Hz, 2 mm noise
    pos = start + offset + rng.normal(0.0, 0.002, (t.size, 3))
    x0 = start_state(model, grid, start, t, pos)  # velocity from the positions' slope
    y0 = model.predict(np.zeros((grid.n_samples, 2)), x0=x0)  # free response
    held = [b.equilibrium_state([0.0]) for b in model.blocks]
    for i, b in enumerate(model.blocks):
        xi = x0[i * b.nx : (i + 1) * b.nx]
        assert abs((b.C @ xi)[0] - offset[i]) < 0.001  # the averaged position
        n = b.nx - model.delays[i]
        np.testing.assert_allclose(xi[n:], held[i][n:], atol=1e-12)  # register: the setpoint
    assert np.all(np.abs(y0[-1]) < 1e-3)  # the vehicle returns to the setpoint
    with pytest.raises(ValueError, match="pos"):
        start_state(model, grid, start, t, pos[:, :2])
    with pytest.raises(ValueError, match="setpoint"):
        start_state(model, grid, start[:2], t, pos)
    with pytest.raises(ValueError, match="vel"):
        start_state(model, grid, start, t, pos, np.full((t.size, 3), np.nan))


def test_start_state_correction_recovers_the_on_target_update():
    # the plant is the model: trial 0 starts on target, trial 1 kicked off the start point
    # (setpoint there). With the start state of the gate window the learner knows the kick:
    # predicted from the start point it expects what a learner of two on-target trials does
    grid, model, tfs = _start_case()
    start = np.asarray(grid.start, dtype=float)
    x_kick, p, v = _kicked_state(model, tfs, [0.0, 0.0], [np.array([0.03, 0.02])] * 2)
    pos, vel = start.copy(), np.zeros(3)
    pos[list(grid.axes)] += p
    vel[list(grid.axes)] = v
    at_rest = start_state(model, grid, start, [0.0], start[None], np.zeros((1, 3)))
    kicked = start_state(model, grid, start, [0.0], pos[None], vel[None])
    moved = _equilibrium_at(model, grid, pos)  # a moved target
    cfg = load_config()
    a, b, c = (build_learner(cfg.learner, model, grid) for _ in range(3))
    U = a.initial_input()
    start_ax = start[list(grid.axes)]
    Y_on = model.predict(U - start_ax) + start_ax  # from rest at the start
    Y_off = Y_on + model.free_response(x_kick)
    for ilc, x1 in ((a, at_rest), (b, kicked), (c, moved)):
        ilc.update(U, Y_on, x0=at_rest)
        ilc.update(U, Y_on if ilc is a else Y_off, x0=x1)
    np.testing.assert_allclose(at_rest, 0.0, atol=1e-12)
    expect = a.predicted_output(U, x0=at_rest)
    np.testing.assert_allclose(b.predicted_output(U, x0=at_rest), expect, atol=1e-8)
    assert np.max(np.abs(c.predicted_output(U, x0=at_rest) - expect)) > 1e-3
