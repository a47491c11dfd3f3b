"""`gcs identify --from ...` end to end on recorded data, and the step plan (fast)."""

import argparse
from pathlib import Path

import numpy as np
import pytest
from identify_ulog_helpers import TRUE, make_log

from gcs import identify as gid
from learner import identification as idf
from mission import model_file as mf
from mission.config import load_config
from mission.setpoints import Geofence, check_series


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="gcs")
    sub = parser.add_subparsers(dest="command", required=True)
    gid.add_identify_parser(sub)
    return parser.parse_args(argv)


def test_identify_from_ulog_writes_a_model_file_gcs_fly_loads(tmp_path: Path, capsys) -> None:
    log = tmp_path / "flight.ulg"
    make_log(log, np.random.default_rng(11))
    out = tmp_path / "model.toml"
    argv = ["identify", "--from", str(log), "--out", str(out), "--dt", "0.01"]
    argv += ["--set", 'trajectory.feedforward="none"']  # a ULog of position-only steps
    rc = gid.run_identify(_parse(argv))
    assert rc == 0
    text = capsys.readouterr().out
    assert "VAF" in text and "model written" in text
    model = mf.parse_model(out.read_text())
    for name, (k, wn, zeta, delay) in TRUE.items():
        ax = model.axes[name]
        assert ax.fit["structure"] == "second"
        assert ax.fit["vaf"] > 99.0
        assert ax.dc_gain == pytest.approx(k, rel=0.03)
        assert ax.den[1] == pytest.approx(2 * zeta * wn, rel=0.06)
        assert ax.delay == pytest.approx(delay, abs=0.02)
    assert "flight.ulg" in str(model.meta["source"])
    # The configuration accepts it as [model] file.
    load_config(f'[trajectory]\nfeedforward = "none"\n[model]\nfile = "{out}"\n')


def test_identify_steps_npz_roundtrip_and_partial_axes(tmp_path: Path) -> None:
    rng = np.random.default_rng(12)
    t = np.arange(0.0, 8.0, 0.01)
    experiments = []
    for axis in (0, 1):
        u = np.tile([0.0, 0.0, -1.5], (t.size, 1))
        u[t >= 1.0, axis] += 0.5
        y = u.copy()
        y[:, axis] = idf.simulate([2.0], [1.0, 2.0, 2.0], 0.08, t, u[:, axis])
        y += rng.normal(0, 0.002, y.shape)
        experiments.append(gid.Experiment(t, u, y, axis))
    gid.save_steps(tmp_path / gid.STEPS_FILE, experiments)
    back = gid.load_source(tmp_path)
    assert [e.axis for e in back] == [0, 1]
    assert np.array_equal(back[1].y, experiments[1].y)
    out = tmp_path / "m.toml"
    argv = ["identify", "--from", str(tmp_path), "--out", str(out), "--axes", "en"]
    assert gid.run_identify(_parse([*argv, "--structure", "first"])) == 0
    model = mf.parse_model(out.read_text())
    assert model.axes["n"].fit["structure"] == "first"
    # D was not identified: it keeps the default model ...
    assert model.axes["d"].tf == mf.default_model().axes["d"].tf
    assert model.meta["fitted_axes"] == "ne"
    # ... or the configuration's current model file.
    current = mf.ModelFile(
        axes={**mf.default_model().axes, "d": mf.AxisModel((3.0,), (1.0, 3.5, 3.0), 0.07)},
        meta={"source": "my vehicle"},
    )
    (tmp_path / "current.toml").write_text(mf.model_to_toml(current))
    argv += ["--set", f'model.file="{tmp_path / "current.toml"}"']
    assert gid.run_identify(_parse(argv)) == 0
    model = mf.parse_model(out.read_text())
    assert model.axes["d"].tf == ((3.0,), (1.0, 3.5, 3.0), 0.07)
    assert model.meta["kept_axes_from"] == "my vehicle"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--axes", "nx"], "--axes"),
        (["--amplitude", "-1"], "--amplitude"),
        (["--repeats", "0"], "--repeats"),
        (["--from", "missing-folder"], "no such file"),
        # validated before any simulator starts
        (["--sim", "--set", "trajectory.scale=-1"], "trajectory.scale"),
        (["--sim", "--set", "gate.nonsense=1"], "gate.nonsense"),
    ],
)
def test_identify_bad_arguments(tmp_path: Path, capsys, argv: list[str], message: str) -> None:
    rc = gid.run_identify(_parse(["identify", "--out", str(tmp_path / "m.toml"), *argv]))
    assert rc == 2
    assert message in capsys.readouterr().err


def test_identify_refuses_an_axis_without_steps(tmp_path: Path, capsys) -> None:
    t = np.arange(0.0, 3.0, 0.01)
    u = np.zeros((t.size, 3))
    u[t > 1.0, 0] = 0.5
    gid.save_steps(tmp_path / gid.STEPS_FILE, [gid.Experiment(t, u, u.copy(), 0)])
    argv = ["identify", "--from", str(tmp_path), "--out", str(tmp_path / "x.toml")]
    assert gid.run_identify(_parse([*argv, "--axes", "ne"])) == 2
    assert "axis E" in capsys.readouterr().err
    u[:] = 0.0
    gid.save_steps(tmp_path / gid.STEPS_FILE, [gid.Experiment(t, u, u.copy(), 0)])
    assert gid.run_identify(_parse(argv)) == 2
    assert "nothing to identify" in capsys.readouterr().err


def test_step_series_respects_the_setpoint_checks() -> None:
    cfg = load_config()
    start = np.array([0.0, 0.0, -1.5])
    gf = cfg.geofence
    series = gid.step_series(start, 1, 0.5, 3.0, 50.0, gf.max_step, doublet=True)
    check_series(series, Geofence.from_config(gf), gf.margin, gf.max_step, start=start)
    e = series.pos[:, 1]
    assert np.allclose(series.pos[:, [0, 2]], start[[0, 2]])
    assert e.max() == pytest.approx(0.5) and e.min() == pytest.approx(-0.5)
    assert e[0] == 0.0 and e[-1] == 0.0
    assert np.max(np.abs(np.diff(e))) <= gf.max_step
    # 3 s holds after the last ramp sample (which is already at the level)
    assert np.count_nonzero(e == 0.5) == np.count_nonzero(e == -0.5) == 151
    assert np.count_nonzero(series.t < 1.0) == 50 and np.all(e[:50] == 0.0)
    args = argparse.Namespace(amplitude=2.8, hold=2.0, doublet=False, repeats=1)
    with pytest.raises(gid.IdentifyError, match=r"E step of \+2\.80 m"):
        gid.plan_experiments(cfg, start, "e", args)
    args.amplitude = 0.5
    plan = gid.plan_experiments(cfg, start, "ned", args)
    assert [a for a, _ in plan] == [0, 1, 2]
    assert plan[2][1].pos[:, 2].min() == pytest.approx(-2.0)  # D steps go up first


def test_identify_from_a_session_folder_of_figure_eight_trials(tmp_path: Path) -> None:
    """Each trial of a `gcs fly` session (setpoints sent + mocap, from rest) is an experiment."""
    from gcs.session import Session, TrialRecord
    from mission import plan
    from mission.config import config_to_toml

    cfg = load_config("[trajectory]\nscale = 0.8\nomega = 1.2\nspline_time = 1.5\n")
    traj, grid = plan.build_grid(cfg)
    sess = Session.create(tmp_path, config_to_toml(cfg), None, name="s")
    rng = np.random.default_rng(13)
    k, wn, zeta, delay = 0.98, 1.3, 0.55, 0.13
    for j in range(2):
        t0 = 100.0 + 30.0 * j  # monotonic clock of the GCS
        t_sp = np.arange(0.0, traj.duration + 1.0, 0.02)
        sp = np.array([traj.at(min(t, traj.duration))[0] for t in t_sp])
        t_mo = np.arange(0.0, t_sp[-1], 1 / 120) + rng.uniform(0, 1e-3)
        idx = np.searchsorted(t_sp, t_mo, side="right") - 1
        mo = sp[idx].copy()
        for i in (0, 1):
            u = sp[idx, i]
            resp = idf.simulate([k * wn**2], [1, 2 * zeta * wn, wn**2], delay, t_mo, u - u[0])
            mo[:, i] = u[0] + resp
        mo += rng.normal(0, 5e-4, mo.shape)
        sess.write_trial(
            TrialRecord(
                j=j, status="ok", t_u=grid.t_u, t_y=grid.t_y, U=grid.y_desired, e_pos=0.1,
                ratio=1.0, axes=("n", "e"),
                setpoints={"t": t0 + t_sp, "pos": sp, "vel": None},
                mocap={"t": t0 + t_mo, "pos": mo, "q": None, "t_source": None},
            )
        )  # fmt: skip
    out = tmp_path / "m.toml"
    assert gid.run_identify(_parse(["identify", "--from", str(sess.path), "--out", str(out)])) == 0
    model = mf.parse_model(out.read_text())
    assert model.meta["fitted_axes"] == "ne"  # D never moves: kept from the default model
    for name in "ne":
        fit = model.axes[name].fit
        assert fit["wn"] == pytest.approx(wn, rel=0.05)
        assert fit["zeta"] == pytest.approx(zeta, rel=0.05)
        assert model.axes[name].delay == pytest.approx(delay, abs=0.02)
