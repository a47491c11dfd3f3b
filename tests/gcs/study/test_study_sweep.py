"""`gcs study` sweeps on a Dask cluster and on the local pool: the same numbers either way, a
failing run reported while the others finish, `--resume` flying only what is missing, and a clear
error without the `cluster` extra. A real `dask.distributed.LocalCluster` on loopback (2 worker
processes, 1 thread each); tiny studies of a few seconds each."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dask.distributed import LocalCluster
from study_helpers import TINY
from study_helpers import run_study_cli as _run

from gcs.session import Session

REPO = Path(__file__).resolve().parents[3]
TIMING = ("wall_s", "update_ms_median", "update_ms_max", "update_ms", "wall")
"""Summary keys and table columns that measure the machine, not the learning."""
SWEEP = ["--iterations", "1", "--sweep", "w_du=0.1,0.6", "--sweep", "study.seed=1,2"]


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as c:
        yield c


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text(TINY.replace("turbulence = 0.0", "turbulence = 0.02"))
    return str(path)


def _numbers(results):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in results]


def _table(md):
    """The comparison table of comparison.md without its timing columns."""
    lines = [ln for ln in md.split("\n## ")[0].splitlines() if ln.startswith("|")]
    rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    keep = [i for i, c in enumerate(rows[0]) if c not in TIMING]
    return [[row[i] for i in keep] for row in rows]


def test_a_dask_cluster_gives_the_numbers_of_the_local_pool(tmp_path, config, cluster, capsys):
    local, dask = tmp_path / "local", tmp_path / "dask"
    assert _run(["--config", config, *SWEEP, "--out", str(local), "--jobs", "2"]) == 0
    assert "local, 2 processes" in capsys.readouterr().err
    argv = ["--config", config, *SWEEP, "--out", str(dask), "--executor", "dask"]
    assert _run([*argv, "--scheduler", cluster.scheduler_address]) == 0
    err = capsys.readouterr().err
    assert f"dask {cluster.scheduler_address}" in err and "4/4 runs, 0 failed" in err

    a = json.loads((local / "comparison.json").read_text())
    b = json.loads((dask / "comparison.json").read_text())
    names = ["w_du=0.1_seed=1", "w_du=0.1_seed=2", "w_du=0.6_seed=1", "w_du=0.6_seed=2"]
    assert [r["name"] for r in a] == [r["name"] for r in b] == names
    assert _numbers(a) == _numbers(b)
    assert [r["seed"] for r in b] == [1, 2, 1, 2]
    # the seeds travel with the runs: the two seeds fly differently, each the same everywhere
    assert a[0]["e_pos"] != a[1]["e_pos"] and a[0]["floor"] != a[1]["floor"]
    md = [(d / "comparison.md").read_text() for d in (local, dask)]
    assert _table(md[0]) == _table(md[1]) and len(_table(md[0])) == 2 + 4
    # the sessions (written by the client from the returned data) hold the same flights
    for name in names:
        sa, sb = Session.open(local / name), Session.open(dask / name)
        assert sa.summary()["final"]["study"] is sb.summary()["final"]["study"] is True
        assert [t["j"] for t in sb.completed_trials()] == [0, 1, 2, 3]
        for j in range(4):
            ya, yb = sa.load_trial(j), sb.load_trial(j)
            assert np.array_equal(ya.Y, yb.Y) and np.array_equal(ya.U, yb.U)
            assert np.array_equal(ya.mocap["pos"], yb.mocap["pos"])


def test_a_failing_run_is_reported_while_the_others_finish(
    tmp_path, config, cluster, capsys, monkeypatch
):
    """A gate radius below the mocap noise never passes: that run fails on its worker with the
    gate's error; the other run flies, and the comparison names the failure."""
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", cluster.scheduler_address)
    out = tmp_path / "out"
    argv = ["--config", config, "--iterations", "1", "--sweep", "gate.radius=0.0001,0.05"]
    argv += ["--out", str(out), "--executor", "dask"]
    assert _run(argv) == 1
    cap = capsys.readouterr()
    assert "run radius=0.0001 failed on" in cap.err
    assert "swept: gate.radius = 0.0001; seed 0" in cap.err
    assert "Traceback (most recent call last)" in cap.err
    assert "RuntimeError: gate: no pass within 30.0 s" in cap.err
    assert "2/2 runs, 1 failed" in cap.err and "1 of 2 run(s) failed" in cap.err
    report = (out / "radius=0.0001.failed.txt").read_text()
    assert "RuntimeError: gate: no pass" in report and "in gate" in report
    assert "radius = 0.0001" in report and "[study]" in report  # its configuration
    assert not (out / "radius=0.0001").exists()
    good = Session.open(out / "radius=0.05")
    assert [t["status"] for t in good.completed_trials()] == ["ok"] * 4
    results = json.loads((out / "comparison.json").read_text())
    assert [r["name"] for r in results] == ["radius=0.05"]
    assert results[0]["ratio"][1] < 0.8
    md = (out / "comparison.md").read_text()
    assert "## Failed runs" in md and "- radius=0.0001: RuntimeError: gate: no pass" in md
    assert "radius=0.05:" in cap.out


def test_resume_flies_only_the_runs_that_are_not_complete(tmp_path, config, capsys):
    out = tmp_path / "out"
    argv = ["--config", config, "--iterations", "1", "--set", "study.floor_trials=0"]
    argv += ["--sweep", "w_du=0.1,0.3,0.6", "--jobs", "1"]
    assert _run([*argv, "--out", str(out)]) == 0
    first = json.loads((out / "comparison.json").read_text())
    kept = {n: (out / n / "session.json").read_text() for n in ("w_du=0.1", "w_du=0.6")}
    mtimes = {n: (out / n / "trial_000" / "ilc.npz").stat().st_mtime_ns for n in kept}
    # as if the study had been stopped while the client wrote the session of w_du=0.3
    (out / "w_du=0.3").rename(out / ".w_du=0.3.tmp-999")
    capsys.readouterr()

    assert _run([*argv, "--out", str(out)]) == 2  # would overwrite: asks for --resume
    assert f"--resume {out}" in capsys.readouterr().err
    assert _run([*argv, "--resume", str(out)]) == 0
    cap = capsys.readouterr()
    assert "2 complete run(s) skipped, 1 to fly" in cap.out
    assert "1/1 runs, 0 failed" in cap.err
    assert "w_du=0.3:" in cap.out and "w_du=0.1:" not in cap.out
    for name, text in kept.items():
        assert (out / name / "session.json").read_text() == text
        assert (out / name / "trial_000" / "ilc.npz").stat().st_mtime_ns == mtimes[name]
    assert not (out / ".w_du=0.3.tmp-999").exists()
    again = json.loads((out / "comparison.json").read_text())
    assert [r["name"] for r in again] == ["w_du=0.1", "w_du=0.3", "w_du=0.6"]
    assert _numbers(again) == _numbers(first)

    assert _run([*argv, "--resume", str(out)]) == 0  # nothing left to fly
    assert "3 complete run(s) skipped, 0 to fly" in capsys.readouterr().out
    # another configuration is not the same study: refused, nothing flown
    assert _run([*argv, "--set", "sim.turbulence=0.03", "--resume", str(out)]) == 2
    assert "recorded with another configuration" in capsys.readouterr().err


def test_dask_executor_without_the_extra_names_it(tmp_path):
    """With dask and distributed unimportable, --executor dask fails before anything flies."""
    out = tmp_path / "out"
    code = (
        "import sys; sys.modules['dask'] = None; sys.modules['distributed'] = None\n"
        "from gcs.cli import main\n"
        f"sys.exit(main(['study', '--out', {str(out)!r}, '--iterations', '1',"
        " '--executor', 'dask', '--scheduler', 'tcp://127.0.0.1:8786']))"
    )
    env = {k: v for k, v in os.environ.items() if k != "DASK_SCHEDULER_ADDRESS"}
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "--executor dask needs dask.distributed" in proc.stderr
    assert "pip install 'kilc-gcs[cluster]'" in proc.stderr
    assert not out.exists()


def test_executor_options_are_checked(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    out = str(tmp_path / "o")
    assert _run(["--out", out, "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert "--scheduler: only with --executor dask" in capsys.readouterr().err
    assert _run(["--out", out, "--executor", "dask"]) == 2
    assert "DASK_SCHEDULER_ADDRESS" in capsys.readouterr().err
    assert _run(["--out", out, "--executor", "dask", "--scheduler", "x:1", "--jobs", "2"]) == 2
    assert "--jobs: only with --executor local" in capsys.readouterr().err
    assert not Path(out).exists()
