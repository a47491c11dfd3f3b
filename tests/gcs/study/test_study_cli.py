"""`gcs study` end to end on a tiny case: sweep, sessions, comparison, errors naming the key."""

import json

import numpy as np
import pytest
from study_helpers import TINY
from study_helpers import run_study_cli as _run

from gcs.session import Session
from gcs.study.spec import StudyError, plan_runs


def test_sweep_writes_sessions_comparison_and_figures(tmp_path, capsys):
    cfg = tmp_path / "study.toml"
    cfg.write_text(TINY)
    out = tmp_path / "out"
    rc = _run(["--config", str(cfg), "--iterations", "1", "--out", str(out),
               "--sweep", "w_du=0.1,0.6"])  # fmt: skip
    assert rc == 0
    for name in ("comparison.md", "comparison.csv", "learning_curves.png", "error_curves.svg"):
        assert (out / name).stat().st_size > 0
    results = json.loads((out / "comparison.json").read_text())
    assert [r["name"] for r in results] == ["w_du=0.1", "w_du=0.6"]
    for r in results:
        s = Session.open(out / r["name"])
        rows = s.summary()["trials"]
        assert [row["j"] for row in rows] == [0, 1, 2, 3]  # 2 learning + 2 floor trials
        assert rows[0]["ratio"] == 1.0 and rows[0]["change"] is None
        assert np.allclose([row["e_pos"] for row in rows[:2]], r["e_pos"])
        assert r["ratio"][1] < 0.8
        assert np.isfinite(r["floor"]) and r["floor"] > 0
        assert s.summary()["final"]["study"] is True
    # a smaller input-change weight learns faster (Fig. 3.23 of the reference)
    assert results[0]["ratio"][1] < results[1]["ratio"][1]
    md = (out / "comparison.md").read_text()
    assert "| w_du=0.1 |" in md and "Table 3.3" in md
    assert "w_du=0.6" in capsys.readouterr().out


def test_bad_keys_are_named(tmp_path, capsys):
    out = tmp_path / "o"
    assert _run(["--out", str(out), "--set", "study.bogus=1"]) == 2
    assert "study.bogus" in capsys.readouterr().err
    assert _run(["--out", str(out), "--sweep", "learner.w_du=-1,0.1"]) == 2
    assert "learner.w_du" in capsys.readouterr().err
    assert _run(["--out", str(out), "--sweep", "nonsense=1,2"]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert _run(["--out", str(out), "--set", 'study.bias_direction="sideways"']) == 2
    assert "study.bias_direction" in capsys.readouterr().err
    with pytest.raises(StudyError, match=r"sweep\.learner\.w_du"):
        plan_runs('[sweep]\n"learner.w_du" = []\n', {}, {}, None, out)


def test_sigma_eta_sweep_sets_the_ratio(tmp_path):
    runs = plan_runs(None, {"eta": 0.02}, {"sigma_eta": [1.0, 10.0]}, 3, tmp_path)
    sig = [tomllib_loads(r.config_toml)["learner"]["sigma"] for r in runs]
    assert sig == pytest.approx([0.02, 0.2])
    assert all(r.options["iterations"] == 3 for r in runs)
    assert [r.name for r in runs] == ["sigma_eta=1", "sigma_eta=10"]


def tomllib_loads(text):
    import tomllib

    return tomllib.loads(text)
