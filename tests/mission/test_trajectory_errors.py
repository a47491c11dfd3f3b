"""TrajectoryError: the trajectory constructors name the wrong argument, and the configuration
maps that name to the [trajectory] key to change (no message is parsed)."""

import dataclasses
import functools
from collections.abc import Callable

import pytest

from mission.config import Config, ConfigError, TrajectoryConfig, load_config
from mission.config_checks import TRAJECTORY_KEYS, check_consistency, trajectory_config_error
from mission.flight_path import build_trajectory
from mission.trajectory import TrajectoryError, circle, figure_eight, lissajous

NAN = float("nan")


@functools.cache
def _defaults() -> Config:
    return load_config()


def test_error_keeps_its_text_and_carries_the_argument() -> None:
    exc = TrajectoryError("omega", "must be > 0, got -1.0")
    assert isinstance(exc, ValueError)
    assert str(exc) == "omega: must be > 0, got -1.0"
    assert (exc.arg, exc.why, exc.involves) == ("omega", "must be > 0, got -1.0", ("omega",))
    joint = TrajectoryError("frequency", "stuck", involves=("amplitude", "frequency"))
    assert str(joint) == "amplitude/frequency: stuck"
    assert joint.arg == "frequency"


@pytest.mark.parametrize(
    ("make", "arg", "text"),
    [
        (lambda: figure_eight(scale=0.0), "scale", "scale: must be > 0, got 0.0"),
        (lambda: circle(radius=-1.0), "radius", "radius: must be > 0, got -1.0"),
        (lambda: figure_eight(omega=-1.0), "omega", "omega: must be > 0, got -1.0"),
        (lambda: figure_eight(altitude=NAN), "altitude", "altitude: must be a finite number"),
        (lambda: figure_eight(spline_time=0.0), "spline_time", "spline_time: must be > 0"),
        (lambda: figure_eight(loops=1.5), "loops", "loops: must be an integer >= 1, got 1.5"),
        (lambda: figure_eight(hover_ne=(0.0,)), "hover_ne", "hover_ne: must be two finite"),
        (lambda: lissajous(amplitude=(-1, 1, 0)), "amplitude", "amplitude: must be >= 0 [m]"),
        (lambda: lissajous(frequency=(1.5, 1, 0)), "frequency", "frequency: must be integers"),
        (lambda: lissajous(phase=(NAN, 0, 0)), "phase", "phase: must be 3 finite numbers"),
        (
            lambda: lissajous(frequency=(0, 0, 0)),
            "frequency",
            "amplitude/frequency: the curve does not move",
        ),
        (
            lambda: lissajous(amplitude=(1, 1, 2), altitude=1.5),
            "amplitude",
            "amplitude: the down amplitude 2.0 m must stay below altitude 1.5 m",
        ),
    ],
)
def test_constructors_name_the_argument(make: Callable[[], object], arg: str, text: str) -> None:
    with pytest.raises(TrajectoryError) as info:
        make()
    assert info.value.arg == arg
    assert str(info.value).startswith(text)
    assert str(info.value).endswith(info.value.why)


def test_every_argument_maps_to_a_trajectory_key() -> None:
    names = {f.name for f in dataclasses.fields(TrajectoryConfig)}
    assert set(TRAJECTORY_KEYS.values()) <= names


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"scale": -1.0}, "scale"),
        ({"shape": "circle", "scale": -1.0}, "scale"),
        ({"omega": -1.0}, "omega"),
        ({"altitude": NAN}, "altitude"),
        ({"spline_time": -1.0}, "spline_time"),
        ({"loops": 0}, "loops"),
        ({"hover_ne": (NAN, 0.0)}, "hover_ne"),
        ({"shape": "lissajous", "lissajous_amplitude": (-1.0, 1.0, 0.0)}, "lissajous_amplitude"),
        ({"shape": "lissajous", "lissajous_amplitude": (0.5, 0.5, 2.0)}, "lissajous_amplitude"),
        ({"shape": "lissajous", "lissajous_frequency": (1.5, 1, 0)}, "lissajous_frequency"),
        ({"shape": "lissajous", "lissajous_frequency": (0, 0, 0)}, "lissajous_frequency"),
        ({"shape": "lissajous", "lissajous_phase": (NAN, 0.0, 0.0)}, "lissajous_phase"),
        ({"shape": "spiral"}, "shape"),
    ],
)
def test_consistency_blames_the_trajectory_key(changes: dict, key: str) -> None:
    """Values past the per-key ranges (set around the validation) reach the constructors."""
    cfg = _defaults()
    bad = dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, **changes))
    with pytest.raises(TrajectoryError) as built:
        build_trajectory(bad.trajectory)
    with pytest.raises(ConfigError) as info:
        check_consistency(bad)
    assert info.value.key == f"trajectory.{key}"
    assert info.value.message == built.value.why
    assert str(info.value) == f"trajectory.{key}: {built.value.why}"


def test_unknown_arguments_and_other_errors_blame_the_shape() -> None:
    unmapped = TrajectoryError("dt", "must be > 0, got 0.0")
    err = trajectory_config_error(unmapped)
    assert (err.key, err.message) == ("trajectory.shape", "dt: must be > 0, got 0.0")
    other = trajectory_config_error(ValueError("something else"))
    assert (other.key, other.message) == ("trajectory.shape", "something else")


def test_lissajous_errors_through_load_config() -> None:
    text = '[trajectory]\nshape = "lissajous"\nlissajous_amplitude = [0.5, 0.5, 2.0]\n'
    with pytest.raises(ConfigError) as info:
        load_config(text)
    assert info.value.key == "trajectory.lissajous_amplitude"
    assert info.value.message == "the down amplitude 2.0 m must stay below altitude 1.5 m"
