"""`gcs report` on a session recorded by `gcs fly --sim` (slow, ~40 s) and on sessions written
with `gcs.session` (fast)."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.report import report as gr
from gcs.report.data import load_session
from gcs.session import Session, TrialRecord
from mission import plan
from mission.config import config_to_toml, load_config

REPO = Path(__file__).resolve().parents[3]
FIGURES = ("paths_ne", "axis_n", "axis_e", "learning_curve", "disturbance")
# A short figure-eight: two trials of about 8 s each.
SHORT = [
    "trajectory.scale=0.8",
    "trajectory.omega=1.2",
    "trajectory.spline_time=1.5",
    "gate.fit_s=0",  # no hover measurement before the first trial
    "mocap.max_age_s=0.5",  # the test machine is shared and busy
    # learner settings of the flight tests, so the recorded trials learn
    "learner.w_du=0.1",
    "learner.first_equality=true",
    "geofence.max_step=0.25",
]


def _gcs(*args: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args],
        capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env,
    )  # fmt: skip


@pytest.fixture(scope="module")
def sim_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sessions")
    sets = [a for s in SHORT for a in ("--set", s)]
    proc = _gcs("fly", "--sim", "--trials", "2", "--out", str(root), *sets, cwd=root, timeout=200)
    dirs = [p for p in root.iterdir() if p.is_dir()]
    assert len(dirs) == 1, f"rc={proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    assert len(Session.open(dirs[0]).completed_trials()) == 2, proc.stdout + proc.stderr
    return dirs[0]


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _check_files(out: Path, figures=FIGURES) -> None:
    for stem in figures:
        png = (out / f"{stem}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, stem
        svg = (out / f"{stem}.svg").read_text()
        assert "<svg" in svg and svg.rstrip().endswith("</svg>"), stem
    md = (out / "report.md").read_text()
    for stem in figures:
        assert f"]({stem}.png)" in md
    assert "/tmp" not in md and "](http" not in md  # relative links only: opens offline


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_report_of_a_recorded_sim_session(sim_session: Path) -> None:
    proc = _gcs("report", str(sim_session), cwd=sim_session, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = sim_session / "report"
    _check_files(out)
    summary = json.loads((sim_session / "summary.json").read_text())["trials"]
    rows = _read_csv(out / "learning.csv")
    whole = [r for r in rows if r["trajectory"] == "whole"]
    window = [r for r in rows if r["trajectory"] == "window"]
    assert len(whole) == len(window) == len(summary) == 2
    # Whole-trajectory rows are summary.json, to the last digit.
    for row, s in zip(whole, summary, strict=True):
        assert int(row["j"]) == s["j"] and row["status"] == s["status"]
        assert float(row["e_pos_m"]) == s["e_pos"]
        assert float(row["ratio"]) == s["ratio"]
        assert (row["change"] == "") if s["change"] is None else float(row["change"]) == s["change"]
    # Window rows: eq. 3.2 over the figure-eight samples, recomputed here from the arrays.
    e_win = []
    for j in range(2):
        with np.load(sim_session / f"trial_{j:03d}" / "ilc.npz") as z:
            err = np.linalg.norm(z["Y"] - z["y_desired"], axis=1)[z["window_mask"]]
        e_win.append(float(err.mean()))
        meta = json.loads((sim_session / f"trial_{j:03d}" / "trial.json").read_text())["meta"]
        assert e_win[j] == pytest.approx(meta["e_pos_window"], rel=1e-9)
    assert float(window[0]["e_pos_m"]) == pytest.approx(e_win[0], rel=1e-12)
    assert float(window[1]["ratio"]) == pytest.approx(e_win[1] / e_win[0], rel=1e-12)
    assert float(window[1]["change"]) == pytest.approx((e_win[1] - e_win[0]) / e_win[0])
    md = (out / "learning.md").read_text()
    s1 = summary[1]
    assert f"| whole trajectory | j = 1 | {s1['e_pos']:.4f} | {100 * s1['ratio']:.1f} |" in md
    assert "report.md" in proc.stdout
    assert "| `learner.w_du` | 0.1 |" in (out / "report.md").read_text()


# -------------------------------------------------------------------- synthetic sessions (fast)


def _synthetic(root: Path, statuses=("ok", "ok", "aborted: mocap lost"), store_desired=True):
    cfg = load_config("[trajectory]\nscale = 0.8\nomega = 1.2\nspline_time = 1.5\n")
    _, grid = plan.build_grid(cfg)
    sess = Session.create(root, config_to_toml(cfg), None, name="synthetic")
    rng = np.random.default_rng(3)
    yd = np.asarray(grid.y_desired)
    e = []
    for j, status in enumerate(statuses):
        ok = status == "ok"
        Y = yd + rng.normal(0.0, 0.2 / (j + 1), yd.shape) if ok else None
        if ok:
            e.append(float(np.mean(np.linalg.norm(Y - yd, axis=1))))
        sess.write_trial(
            TrialRecord(
                j=j, status=status, t_u=grid.t_u, t_y=grid.t_y, U=yd.copy(), Y=Y,
                e_pos=e[-1] if ok else None,
                ratio=e[-1] / e[0] if ok else None,
                change=(e[-1] - e[-2]) / e[-2] if ok and len(e) > 1 else None,
                update_ms=12.0 if ok else None,
                y_desired=yd if store_desired else None,
                window_mask=grid.window_mask if store_desired else None,
                D_hat=(yd - Y) * 0.5 if ok else None, axes=("n", "e"),
            )
        )  # fmt: skip
    return sess.path, grid


def test_report_with_an_aborted_trial(tmp_path: Path) -> None:
    path, _ = _synthetic(tmp_path)
    written = gr.write_report(load_session(path), tmp_path / "out")
    _check_files(tmp_path / "out")
    assert len(written["figures"]) == 2 * len(FIGURES)
    rows = _read_csv(tmp_path / "out" / "learning.csv")
    aborted = [r for r in rows if r["j"] == "2"]
    assert [r["status"] for r in aborted] == ["aborted: mocap lost"] * 2
    assert all(r["e_pos_m"] == "" for r in aborted)
    summary = json.loads((path / "summary.json").read_text())["trials"]
    assert float(rows[1]["ratio"]) == summary[1]["ratio"]
    md = (tmp_path / "out" / "report.md").read_text()
    assert "aborted: mocap lost" in md
    assert "| `trajectory.omega` | 1.2 |" in md  # the parameters table (like Table 4.3)


def test_report_of_a_session_whose_only_trial_aborted(tmp_path: Path) -> None:
    path, _ = _synthetic(tmp_path, statuses=("aborted: mocap lost",))
    assert gr.run_report(_args(path, tmp_path / "out")) == 0
    _check_files(tmp_path / "out", figures=("paths_ne", "learning_curve"))
    assert not (tmp_path / "out" / "axis_n.png").exists()
    rows = _read_csv(tmp_path / "out" / "learning.csv")
    assert [r["status"] for r in rows] == ["aborted: mocap lost"] * 2


def test_report_rebuilds_the_desired_path_from_the_config(tmp_path: Path) -> None:
    path, grid = _synthetic(tmp_path, statuses=("ok", "ok"), store_desired=False)
    data = load_session(path)
    assert np.allclose(data.y_desired, grid.y_desired)
    assert np.array_equal(data.window, grid.window_mask)
    assert any("rebuilt" in n for n in data.notes)
    assert gr.run_report(_args(path, tmp_path / "r")) == 0
    assert "rebuilt" in (tmp_path / "r" / "report.md").read_text()


def _args(session: Path, out: Path | None = None):
    import argparse

    parser = argparse.ArgumentParser()
    gr.add_report_parser(parser.add_subparsers(dest="command"))
    argv = ["report", str(session)] + (["--out", str(out)] if out else [])
    return parser.parse_args(argv)


def test_report_says_clearly_when_it_cannot_read(tmp_path: Path, capsys) -> None:
    path, _ = _synthetic(tmp_path, statuses=("ok",))
    meta = json.loads((path / "session.json").read_text())
    meta["format_version"] = 99
    (path / "session.json").write_text(json.dumps(meta))
    assert gr.run_report(_args(path)) == 2
    err = capsys.readouterr().err
    assert "format 99" in err and "cannot read session" in err
    assert gr.run_report(_args(tmp_path / "nothing")) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "plain").mkdir()
    assert gr.run_report(_args(tmp_path / "plain")) == 2
    assert "not a session folder" in capsys.readouterr().err
    empty = Session.create(tmp_path, "[vehicle]\n", None, name="empty").path
    assert gr.run_report(_args(empty)) == 2
    assert "no completed trial" in capsys.readouterr().err
