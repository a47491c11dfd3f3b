"""Fitting from a PX4 ULog written by pyulog's writer (fast)."""

from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from gcs import identify as gid
from learner import identification as idf

from .ulog_writer import write_ulog

T0_US = 5_000_000  # log start [us]
# Known per-axis closed loops (K, wn, zeta, delay) used to synthesise the log.
TRUE = {"n": (1.0, 1.5, 0.7, 0.10), "e": (0.95, 1.2, 0.8, 0.12), "d": (1.0, 2.5, 0.9, 0.06)}


def _make_log(path: Path, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Hover, then a 0.5 m doublet on N, E and D in turn; setpoints 50 Hz, positions 100 Hz.

    Setpoints are NaN for the first 2 s (take-off in a non-position mode) and between the
    experiments (3 separate stretches of position control).
    """
    hover = np.array([0.2, -0.1, -1.5])
    t_y = np.arange(0.0, 41.0, 0.01)
    t_u = np.arange(0.0, 41.0, 0.02)
    u = np.full((t_u.size, 3), np.nan)
    y = np.tile(hover, (t_y.size, 1))
    for i, name in enumerate("ned"):
        k, wn, zeta, delay = TRUE[name]
        a, b = 2.0 + 13.0 * i, 2.0 + 13.0 * i + 12.0  # a 12 s stretch per axis
        sel_u = (t_u >= a) & (t_u < b)
        tau = t_u[sel_u] - a
        u[sel_u] = hover
        u[sel_u, i] += 0.5 * ((tau >= 1.0) * 1.0 - 2.0 * (tau >= 5.0) + (tau >= 9.0))
        # The plant sees the held setpoint; simulate on the 100 Hz grid of the positions.
        sel_y = (t_y >= a) & (t_y < b)
        idx = np.searchsorted(t_u, t_y[sel_y], side="right") - 1
        u_y = u[idx, i]
        resp = idf.simulate(
            [k * wn**2], [1.0, 2 * zeta * wn, wn**2], delay, t_y[sel_y], u_y - u_y[0]
        )
        y[sel_y, i] = hover[i] + resp
    y += rng.normal(0.0, 0.002, y.shape)
    write_ulog(
        path,
        {
            "vehicle_local_position": {
                "timestamp": ("uint64_t", (T0_US + t_y * 1e6).round().astype(np.uint64)),
                "x": ("float", y[:, 0]),
                "y": ("float", y[:, 1]),
                "z": ("float", y[:, 2]),
                "vx": ("float", np.zeros(t_y.size)),
            },
            "vehicle_local_position_setpoint": {
                "timestamp": ("uint64_t", (T0_US + t_u * 1e6).round().astype(np.uint64)),
                "x": ("float", u[:, 0]),
                "y": ("float", u[:, 1]),
                "z": ("float", u[:, 2]),
                "yaw": ("float", np.zeros(t_u.size)),
            },
        },
    )
    return {"t_y": t_y, "y": y, "t_u": t_u, "u": u}


@pytest.fixture(scope="module")
def ulog_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("ulog") / "steps.ulg"
    return path, _make_log(path, np.random.default_rng(7))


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
