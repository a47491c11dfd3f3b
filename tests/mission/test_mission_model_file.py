"""The identified-model file: default model, TOML round trip, validation."""

from dataclasses import dataclass

import numpy as np
import pytest
from scipy import signal

from mission.model_file import (
    AxisModel,
    ModelFile,
    ModelFileError,
    default_model,
    model_to_toml,
    parse_model,
    px4_nominal_model,
)


def test_default_model_is_the_identified_simulated_vehicle() -> None:
    m = default_model()
    assert m.transfer_functions() == [
        ((1.70,), (1.0, 1.46, 1.74), 0.144),
        ((1.70,), (1.0, 1.46, 1.74), 0.144),
        ((5.29,), (1.0, 4.65, 5.35), 0.044),
    ]
    assert m.transfer_functions(("e", "d")) == m.transfer_functions((1, 2))
    assert "identified" in str(m.meta["source"]) and "gcs identify" in str(m.meta["source"])
    for axis in m.axes.values():
        assert axis.dc_gain == pytest.approx(1.0, abs=0.03)
        # stable, settles near 1
        _, y = signal.step((axis.num, axis.den), T=np.linspace(0, 20, 400))
        assert y[-1] == pytest.approx(axis.dc_gain, abs=1e-3)


def test_px4_nominal_model_is_the_default_gain_closed_loop() -> None:
    assert px4_nominal_model().transfer_functions() == [
        ((1.71,), (1.0, 1.8, 1.71), 0.05),
        ((1.71,), (1.0, 1.8, 1.71), 0.05),
        ((4.0,), (1.0, 4.0, 4.0), 0.05),
    ]


def test_round_trip_with_metadata() -> None:
    m = ModelFile(
        axes={
            "n": AxisModel((2.0,), (1.0, 2.5, 2.0), 0.07, {"nrmse": 0.031, "structure": "second"}),
            "e": AxisModel((2.1,), (1.0, 2.6, 2.1), 0.06, {"vaf": 98.5}),
            "d": AxisModel((0.5, 3.0), (1.0, 3.5, 3.0), 0.0),
        },
        meta={"source": "gcs identify", "dt": 0.01, "created": "2026-01-01T00:00:00"},
    )
    text = model_to_toml(m)
    back = parse_model(text)
    assert back == m
    assert back.axes["n"].fit["nrmse"] == 0.031
    assert 'format = "kilc-model"' in text and "version = 1" in text


def test_from_fits_takes_fit_objects() -> None:
    @dataclass
    class Fit:
        num: tuple
        den: tuple
        delay: float
        nrmse: float
        vaf: float
        structure: str

    fits = {a: Fit((1.5,), (1.0, 2.0, 1.5), 0.04, 0.05, 99.0, "second") for a in "ned"}
    m = ModelFile.from_fits(fits, meta={"source": "test"})
    assert m.axes["d"].fit == {"nrmse": 0.05, "vaf": 99.0, "structure": "second"}
    assert parse_model(model_to_toml(m)) == m


GOOD = model_to_toml(px4_nominal_model())  # the replacements below match its numbers


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (GOOD.replace('format = "kilc-model"', 'format = "other"'), "format"),
        (GOOD.replace("version = 1", "version = 2"), "version"),
        (GOOD.replace("[axes.d]", "[axes.z]"), "axes.z"),
        (GOOD.replace("delay = 0.05\n\n[axes.e]", "delay = -0.1\n\n[axes.e]"), "axes.n.delay"),
        (GOOD.replace("delay = 0.05\n\n[axes.e]", 'delay = "x"\n\n[axes.e]'), "axes.n.delay"),
        (GOOD.replace("    1.8,\n", "    -1.8,\n", 1), "axes.n.den"),
        (
            GOOD.replace("    1.71,\n]\nden", "    1.0,\n    1.0,\n    1.0,\n]\nden", 1),
            "axes.n.num",
        ),
        (GOOD.replace("    4.0,\n]\nden", '    "a",\n]\nden'), "axes.d.num[0]"),
        ("format = 'kilc-model'\nversion = 1\n", "axes"),
        ("x = [", "<model>"),
    ],
)
def test_bad_files_name_the_key(text: str, key: str) -> None:
    with pytest.raises(ModelFileError) as info:
        parse_model(text)
    assert info.value.key == key, str(info.value)


def test_extra_scalars_of_an_axis_are_fit_metadata() -> None:
    assert parse_model(GOOD + "\nextra = 1\n").axes["d"].fit == {"extra": 1}
    with pytest.raises(ModelFileError) as info:
        parse_model(GOOD + "\nextra = [1]\n")
    assert info.value.key == "axes.d.extra"


def test_missing_axis_and_direct_construction_errors() -> None:
    with pytest.raises(ModelFileError, match="missing"):
        parse_model(GOOD.split("[axes.d]")[0])
    with pytest.raises(ModelFileError, match="strictly proper"):
        AxisModel((1.0, 0.0), (1.0, 1.0), 0.0)
    with pytest.raises(ModelFileError, match="stable"):
        AxisModel((1.0,), (1.0, -1.0), 0.0)
