"""The initial-state gate as a state machine fed with samples."""

import numpy as np
import pytest

from mission.gate import InitialStateGate

TARGET = np.array([0.0, 0.0, -1.5])


def _feed(gate, t, pos, vel):
    return [gate.update(ti, p, v) for ti, p, v in zip(t, pos, vel, strict=True)]


def test_passes_after_continuous_dwell() -> None:
    gate = InitialStateGate(radius=0.05, speed=0.05, dwell=1.0, timeout=30.0)
    gate.reset(10.0, TARGET)
    t = 10.0 + np.arange(0, 3.0, 0.01)
    # settles from 0.3 m away: exponential approach, time constant 0.3 s
    off = 0.3 * np.exp(-(t - 10.0) / 0.3)
    pos = TARGET + np.stack([off, np.zeros_like(off), np.zeros_like(off)], axis=1)
    vel = np.stack([-off / 0.3, np.zeros_like(off), np.zeros_like(off)], axis=1)
    out = _feed(gate, t, pos, vel)
    states = [s.state for s in out]
    first_pass = states.index("PASS")
    inside = [(d <= 0.05 and v <= 0.05) for d, v in zip(off, off / 0.3, strict=True)]
    t_in = t[inside.index(True)]  # from here on it stays inside
    assert t[first_pass] == pytest.approx(t_in + 1.0, abs=0.011)
    assert all(s == "WAIT" for s in states[:first_pass])
    assert all(s == "PASS" for s in states[first_pass:])  # latched
    assert out[first_pass].dwell_left == 0.0 and out[first_pass].inside
    assert out[0].distance == pytest.approx(0.3) and out[0].speed == pytest.approx(1.0)
    assert out[0].dwell_left == 1.0 and not out[0].inside
    mid = out[inside.index(True) + 50]
    assert mid.state == "WAIT" and mid.dwell_left == pytest.approx(0.5, abs=1e-9)
    assert mid.elapsed == pytest.approx(t[inside.index(True) + 50] - 10.0)


def test_leaving_the_radius_or_moving_restarts_the_dwell() -> None:
    gate = InitialStateGate(radius=0.05, speed=0.05, dwell=1.0, timeout=30.0)
    gate.reset(0.0, TARGET)
    still = np.zeros(3)
    assert gate.update(0.0, TARGET, still).state == "WAIT"
    assert gate.update(0.9, TARGET, still).dwell_left == pytest.approx(0.1)
    # one sample too fast
    s = gate.update(0.95, TARGET, [0.06, 0, 0])
    assert s.state == "WAIT" and not s.inside and s.dwell_left == 1.0
    assert gate.update(1.5, TARGET, still).state == "WAIT"
    # one sample outside the radius
    assert gate.update(2.0, TARGET + np.array([0, 0.051, 0]), still).state == "WAIT"
    assert gate.update(2.1, TARGET + np.array([0, 0.049, 0]), still).state == "WAIT"
    assert gate.update(3.09, TARGET, still).state == "WAIT"
    assert gate.update(3.1, TARGET, still).state == "PASS"


def test_timeout_latches_and_reset_rearms() -> None:
    gate = InitialStateGate(radius=0.05, speed=0.05, dwell=1.0, timeout=5.0)
    gate.reset(100.0, TARGET)
    far = TARGET + np.array([0.2, 0, 0])
    for t in np.arange(100.0, 104.99, 0.1):
        assert gate.update(t, far, np.zeros(3)).state == "WAIT"
    s = gate.update(105.0, far, np.zeros(3))
    assert s.state == "TIMEOUT" and s.elapsed == pytest.approx(5.0)
    assert gate.update(106.0, TARGET, np.zeros(3)).state == "TIMEOUT"
    gate.reset(200.0, far)  # a new target
    assert gate.update(200.0, far, np.zeros(3)).state == "WAIT"
    assert gate.update(201.0, far, np.zeros(3)).state == "PASS"
    np.testing.assert_allclose(gate.target, far)


def test_zero_dwell_passes_on_the_first_good_sample() -> None:
    gate = InitialStateGate(radius=0.1, speed=0.1, dwell=0.0, timeout=1.0)
    gate.reset(0.0, TARGET)
    assert gate.update(0.0, TARGET + 0.2, np.zeros(3)).state == "WAIT"
    assert gate.update(0.1, TARGET, np.zeros(3)).state == "PASS"


def test_bad_use_is_an_error() -> None:
    gate = InitialStateGate()
    with pytest.raises(ValueError, match="reset"):
        gate.update(0.0, TARGET, np.zeros(3))
    gate.reset(0.0, TARGET)
    gate.update(1.0, TARGET, np.zeros(3))
    with pytest.raises(ValueError, match="backwards"):
        gate.update(0.5, TARGET, np.zeros(3))
    with pytest.raises(ValueError, match="pos_ned"):
        gate.update(2.0, TARGET[:2], np.zeros(3))
    # a non-finite sample never counts as inside
    assert not gate.update(2.0, [np.nan, 0, -1.5], np.zeros(3)).inside
    with pytest.raises(ValueError, match="target"):
        gate.reset(0.0, [0, 0])
    for kwargs, name in (
        ({"radius": 0.0}, "radius"),
        ({"speed": -1.0}, "speed"),
        ({"dwell": -0.1}, "dwell"),
        ({"dwell": 5.0, "timeout": 5.0}, "timeout"),
    ):
        with pytest.raises(ValueError, match=name):
            InitialStateGate(**kwargs)
