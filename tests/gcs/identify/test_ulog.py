"""Fitting from a PX4 ULog written by pyulog's writer (fast)."""

from pathlib import Path

import numpy as np
import pytest
from identify_ulog_helpers import T0_US, TRUE, make_log, write_ulog
from pyulog import ULog

from gcs import identify as gid


@pytest.fixture(scope="module")
def ulog_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("ulog") / "steps.ulg"
    return path, make_log(path, np.random.default_rng(7))


def test_ulog_fixture_round_trips_through_pyulog(ulog_file: tuple[Path, dict]) -> None:
    path, truth = ulog_file
    log = ULog(str(path))
    pos = log.get_dataset("vehicle_local_position").data
    sp = log.get_dataset("vehicle_local_position_setpoint").data
    assert log.start_timestamp == T0_US
    assert pos["timestamp"].size == truth["t_y"].size
    assert np.allclose(pos["x"], truth["y"][:, 0], atol=1e-6)
    assert np.array_equal(np.isnan(sp["z"]), np.isnan(truth["u"][:, 2]))


def test_ulog_experiments_are_the_position_control_stretches(ulog_file) -> None:
    path, _ = ulog_file
    experiments = gid.load_ulog(path)
    assert len(experiments) == 3
    for ex in experiments:
        assert ex.u.shape == ex.y.shape == (ex.t.size, 3)
        assert np.all(np.isfinite(ex.u))
        assert ex.t[-1] - ex.t[0] == pytest.approx(12.0, abs=0.05)
    # A window keeps only the N stretch.
    assert len(gid.load_ulog(path, window=(0.0, 14.5))) == 1


def test_fit_from_ulog_recovers_each_axis(ulog_file) -> None:
    path, _ = ulog_file
    fits = gid.fit_experiments(gid.load_source(path), "ned", dt=0.01)
    for name, (k, wn, zeta, delay) in TRUE.items():
        f = fits[name]
        assert f.params["K"] == pytest.approx(k, rel=0.03), name
        assert f.params["wn"] == pytest.approx(wn, rel=0.05), name
        assert f.params["zeta"] == pytest.approx(zeta, rel=0.05), name
        # The 50 Hz held setpoint adds about half a setpoint period of effective delay.
        assert f.delay == pytest.approx(delay, abs=0.02), name
        assert f.vaf > 99.0


def test_bad_ulog_inputs(tmp_path: Path) -> None:
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a ulog at all")
    with pytest.raises(gid.IdentifyError, match=r"junk\.ulg"):
        gid.load_source(junk)
    with pytest.raises(gid.IdentifyError, match="no such file"):
        gid.load_source(tmp_path / "missing.ulg")
    only_pos = tmp_path / "only_pos.ulg"
    t = (T0_US + np.arange(200) * 10_000).astype(np.uint64)
    fields = {"timestamp": ("uint64_t", t), "x": ("float", np.zeros(200))}
    write_ulog(only_pos, {"vehicle_local_position": fields})
    with pytest.raises(gid.IdentifyError, match="vehicle_local_position has no field"):
        gid.load_ulog(only_pos)
    fields.update(y=("float", np.zeros(200)), z=("float", np.zeros(200)))
    write_ulog(only_pos, {"vehicle_local_position": fields})
    with pytest.raises(gid.IdentifyError, match="no vehicle_local_position_setpoint"):
        gid.load_ulog(only_pos)
