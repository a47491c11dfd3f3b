"""`gcs identify --sim` against mockpx4 over real UDP MAVLink and Zenoh (slow: ~1 min).

The simulated vehicle is tuned stiffer than PX4's defaults (as a real vehicle may be), so the
shipped default model (the default-gain closed loop) no longer describes it. Two flights run at
the same time on their own free ports: one identifies N and E from doublets, the other
(another simulator seed, another amplitude) records fresh steps. The identified model must
predict the fresh steps better than the default model.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs import identify as gid
from learner import identification as idf
from mission import model_file as mf

REPO = Path(__file__).resolve().parents[3]
# mocap.max_age_s is relaxed: the test machine is shared and busy; the abort itself is
# tested in the flight tests.
CONFIG = """
[mocap]
max_age_s = 0.5
[gate]
timeout = 30.0
[sim]
seed = {seed}
[sim.params]
MPC_XY_P = 1.6
MPC_XY_VEL_P_ACC = 3.0
"""


def _identify(tmp: Path, name: str, seed: int, *extra: str) -> subprocess.Popen:
    cfg = tmp / f"{name}.toml"
    cfg.write_text(CONFIG.format(seed=seed))
    argv = [sys.executable, "-m", "gcs", "identify", "--sim", "--config", str(cfg)]
    argv += ["--axes", "ne", "--out", str(tmp / f"{name}-model.toml")]
    argv += ["--record", str(tmp / f"{name}-rec"), *extra]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        argv, cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _nrmse(model: mf.ModelFile, experiments, axis: int) -> float:
    ts, us, ys = gid.axis_segments(experiments, axis, 0.02)
    assert ts, "no experiment on this axis"
    name = "ned"[axis]
    pred = [
        idf.predict(model.axes[name].tf, t, u, y[0]) for t, u, y in zip(ts, us, ys, strict=True)
    ]
    return idf.nrmse(ys, pred)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_identified_model_predicts_fresh_steps_better_than_the_default(tmp_path: Path) -> None:
    fit = _identify(tmp_path, "fit", 0, "--doublet", "--hold", "4")
    fresh = _identify(tmp_path, "fresh", 5, "--amplitude", "0.35", "--hold", "4")
    outs = {}
    for name, proc in (("fit", fit), ("fresh", fresh)):
        out, err = proc.communicate(timeout=280)
        outs[name] = out
        assert proc.returncode == 0, f"{name}: rc={proc.returncode}\n{out}\n{err}"
    assert "VAF" in outs["fit"] and "model written" in outs["fit"]
    model = mf.parse_model((tmp_path / "fit-model.toml").read_text())
    assert model.meta["fitted_axes"] == "ne"
    for name in "ne":
        assert model.axes[name].fit["vaf"] > 95.0
        assert 0.8 < model.axes[name].dc_gain < 1.2
    experiments = gid.load_source(tmp_path / "fresh-rec")
    assert [e.axis for e in experiments] == [0, 1]
    default = mf.default_model()
    errs = {
        n: (_nrmse(model, experiments, i), _nrmse(default, experiments, i))
        for i, n in enumerate("ne")
    }
    print("fresh-step NRMSE (identified, default):", errs)
    for name, (ident, dflt) in errs.items():
        assert ident < 0.85 * dflt, (name, errs)
    assert sum(e[0] for e in errs.values()) < 0.6 * sum(e[1] for e in errs.values()), errs
