"""The session folder: round trip, summary schema, atomicity under crashes, resume and
format checks. Fast (the two crash tests start a Python subprocess each, ~1 s)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gcs.session import (
    FORMAT_VERSION,
    Session,
    SessionError,
    SessionFormatError,
    StorageError,
    TrialRecord,
)

REPO = Path(__file__).resolve().parents[3]
CFG = '[mocap]\nkey = "mocap/vehicle/pose"\n\n[trajectory]\nomega = 1.0\n'
MODEL = '[[axes]]\nname = "n"\nnum = [1.71]\nden = [1.0, 1.8, 1.71]\ndelay = 0.05\n'


def make_record(j: int, n: int = 40, *, status: str = "ok", seed: int = 0) -> TrialRecord:
    rng = np.random.default_rng(seed + j)
    t_u = np.arange(n) * 0.05
    y_d = np.column_stack([np.sin(t_u), np.cos(t_u)])
    Y = y_d + rng.normal(0.0, 0.01, (n, 2))
    m = 6 * n
    e_pos = float(np.mean(np.linalg.norm(Y - y_d, axis=1)))
    return TrialRecord(
        j=j,
        status=status,
        t_u=t_u,
        t_y=t_u + 0.05,
        U=rng.normal(0.0, 1.0, (n, 2)),
        e_pos=e_pos,
        ratio=1.0 if j == 0 else 0.5,
        change=None if j == 0 else -0.5,
        update_ms=12.5 + j,
        Y=Y,
        E=y_d - Y,
        y_desired=y_d,
        D_hat=rng.normal(0.0, 0.1, (n, 2)),
        P=np.eye(2 * n) * 0.1,
        window_mask=(t_u > 0.3) & (t_u < 1.5),
        U_next=rng.normal(0.0, 1.0, (n, 2)),
        axes=("n", "e"),
        learner_state={"D_hat": rng.normal(0.0, 1.0, 2 * n), "P": np.eye(2 * n), "j": np.int64(j)},
        mocap={
            "t": 100.0 + np.arange(m) / 240.0,
            "pos": rng.normal(0.0, 1.0, (m, 3)),
            "q": np.tile([1.0, 0.0, 0.0, 0.0], (m, 1)),
            "t_source": np.arange(m) / 240.0,
        },
        setpoints={"t": np.arange(n) * 0.02, "pos": rng.normal(0, 1, (n, 3)), "vel": None},
        gate_log=[
            {"t": 0.0, "state": "WAIT", "distance": 0.2, "speed": 0.01, "dwell_left": 1.0},
            {"t": 1.0, "state": "PASS", "distance": 0.01, "speed": 0.0, "dwell_left": 0.0},
        ],
        events=[{"kind": "phase", "phase": "trial", "j": j}],
        meta={"e_pos_window": e_pos * 0.9, "note": None},
    )


def test_create_layout_and_round_trip(tmp_path) -> None:
    s = Session.create(tmp_path, CFG, MODEL, name="run1")
    assert s.path == tmp_path / "run1"
    assert tomllib.loads((s.path / "config.toml").read_text())["trajectory"]["omega"] == 1.0
    assert s.model_toml() == MODEL and s.config_text() == CFG
    meta = json.loads((s.path / "session.json").read_text())
    assert meta["format_version"] == FORMAT_VERSION
    rec = make_record(0)
    s.write_trial(rec)
    s.write_trial(make_record(1, status="aborted: mocap lost (age 0.31 s)"))

    back = Session.open(s.path).load_trial(0)
    for name in ("t_u", "t_y", "U", "Y", "E", "y_desired", "D_hat", "P", "U_next", "window_mask"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name), err_msg=name)
    for k in ("t", "pos", "q", "t_source"):
        np.testing.assert_array_equal(back.mocap[k], rec.mocap[k])
    assert back.setpoints["vel"] is None
    np.testing.assert_array_equal(back.setpoints["pos"], rec.setpoints["pos"])
    assert back.learner_state.keys() == rec.learner_state.keys()
    np.testing.assert_array_equal(back.learner_state["P"], rec.learner_state["P"])
    assert [r["state"] for r in back.gate_log] == ["WAIT", "PASS"]
    assert back.events == [{"kind": "phase", "phase": "trial", "j": 0}]
    assert back.meta == {"e_pos_window": rec.e_pos * 0.9, "note": None}
    assert back.summary() == rec.summary()
    assert list(back.axes) == ["n", "e"]


def test_files_read_with_numpy_and_pandas_alone(tmp_path) -> None:
    s = Session.create(tmp_path, CFG)
    rec = make_record(0)
    tdir = s.write_trial(rec)
    ilc = pd.read_csv(tdir / "ilc.csv")
    assert list(ilc.columns[:4]) == ["t_u", "t_y", "U_n", "U_e"]
    np.testing.assert_allclose(ilc[["Y_n", "Y_e"]].to_numpy(), rec.Y, rtol=0, atol=0)
    assert ilc["window_mask"].sum() == rec.window_mask.sum()
    mocap = pd.read_csv(tdir / "mocap.csv")
    assert list(mocap.columns) == ["t", "n", "e", "d", "qw", "qx", "qy", "qz", "t_source"]
    np.testing.assert_array_equal(mocap[["n", "e", "d"]].to_numpy(), rec.mocap["pos"])
    sp = pd.read_csv(tdir / "setpoints.csv")
    assert sp["vn"].isna().all() and len(sp) == len(rec.setpoints["t"])
    gate = pd.read_csv(tdir / "gate.csv")
    assert list(gate["state"]) == ["WAIT", "PASS"]
    with np.load(tdir / "ilc.npz") as z:
        assert z["P"].shape == (80, 80)
    state = np.load(tdir / "learner_state.npz")
    assert int(state["j"]) == 0


def test_summary_json_schema_and_csv(tmp_path) -> None:
    s = Session.create(tmp_path, CFG)
    assert json.loads((s.path / "summary.json").read_text())["trials"] == []
    s.write_trial(make_record(0))
    s.write_trial(make_record(1, status="aborted: deviation 0.62 m > safety.max_deviation"))
    s.set_final({"e_pos_final": np.float64(0.01), "ratio_window": [1.0, 0.2]})
    summary = json.loads((s.path / "summary.json").read_text())
    assert summary["format_version"] == FORMAT_VERSION
    assert summary["final"] == {"e_pos_final": 0.01, "ratio_window": [1.0, 0.2]}
    trials = summary["trials"]
    assert [t["j"] for t in trials] == [0, 1]
    for t in trials:
        assert list(t) == ["j", "e_pos", "ratio", "change", "update_ms", "status"]
        assert isinstance(t["j"], int)
        assert isinstance(t["e_pos"], float) and isinstance(t["update_ms"], float)
        assert t["status"] == "ok" or t["status"].startswith("aborted: ")
    assert trials[0]["change"] is None and trials[1]["change"] == -0.5
    table = pd.read_csv(s.path / "summary.csv")
    assert list(table.columns) == ["j", "e_pos", "ratio", "change", "update_ms", "status"]
    assert list(table["status"]) == [t["status"] for t in trials]
    np.testing.assert_allclose(table["e_pos"], [t["e_pos"] for t in trials])
    assert np.isnan(table["change"][0])


def test_write_trial_rejects_bad_records(tmp_path) -> None:
    s = Session.create(tmp_path, CFG)
    with pytest.raises(SessionError, match="expected trial 0"):
        s.write_trial(make_record(1))
    with pytest.raises(SessionError, match="status"):
        s.write_trial(make_record(0, status="failed"))
    rec = make_record(0)
    rec.Y = rec.Y[:-1]
    with pytest.raises(SessionError, match="Y: expected 40 rows"):
        s.write_trial(rec)
    rec = make_record(0)
    rec.mocap["pos"] = rec.mocap["pos"][:, :2]
    with pytest.raises(SessionError, match=r"mocap\.pos"):
        s.write_trial(rec)
    # nothing was left behind by the refused writes
    assert sorted(p.name for p in s.path.iterdir()) == sorted(
        ["session.json", "config.toml", "events.jsonl", "summary.json", "summary.csv"]
    )
    s.write_trial(make_record(0))
    with pytest.raises(SessionError, match="expected trial 1"):
        s.write_trial(make_record(0))


def test_create_rejects_invalid_toml(tmp_path) -> None:
    with pytest.raises(SessionError, match="cfg_toml"):
        Session.create(tmp_path, "a = [1,")
    with pytest.raises(SessionError, match="model_toml"):
        Session.create(tmp_path, CFG, "= 3")


def test_resume_learner_state_next_input_and_events(tmp_path) -> None:
    s = Session.create(tmp_path, CFG)
    s.log_event("phase", t=12.5, phase="takeoff")
    s.write_trial(make_record(0))
    s.write_trial(make_record(1))
    s.append_event({"kind": "trial_result", "j": 1, "value": np.float32(1.5)})

    r = Session.open(s.path)
    assert [t["j"] for t in r.completed_trials()] == [0, 1]
    assert r.next_j == 2
    state = r.learner_state()
    np.testing.assert_array_equal(state["D_hat"], make_record(1).learner_state["D_hat"])
    np.testing.assert_array_equal(r.next_input(), make_record(1).U_next)
    events = r.events()
    assert [e["kind"] for e in events] == ["phase", "trial_result"]
    assert events[0]["t"] == 12.5 and events[0]["phase"] == "takeoff" and "wall" in events[0]
    assert events[1]["value"] == 1.5
    r.write_trial(make_record(2))
    assert [t["j"] for t in Session.open(s.path).completed_trials()] == [0, 1, 2]


def test_resume_never_falls_back_to_an_earlier_trial(tmp_path) -> None:
    s = Session.create(tmp_path, CFG)
    s.write_trial(make_record(0))
    s.write_trial(make_record(1))
    no_state = make_record(2, status="aborted: vehicle left offboard")
    no_state.learner_state = None
    no_state.U_next = None
    s.write_trial(no_state)
    r = Session.open(s.path)
    with pytest.raises(SessionError, match=r"trial_002/learner_state\.npz: missing"):
        r.learner_state()  # trial 1's state would learn trial 3 from the wrong iteration
    with pytest.raises(SessionError, match=r"trial_002/ilc\.npz: has no U_next"):
        r.next_input()
    (s.trial_dir(2) / "ilc.npz").unlink()
    with pytest.raises(SessionError, match=r"trial_002/ilc\.npz: missing"):
        r.next_input()
    (s.trial_dir(1) / "learner_state.npz").write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(SessionError, match=r"trial_001/learner_state\.npz: unreadable"):
        r.load_arrays(1, "learner_state")


def test_interrupted_trial_kept_beside_and_flown_again(tmp_path) -> None:
    s = Session.create(tmp_path, CFG)
    s.write_trial(make_record(0))
    with pytest.raises(SessionError, match="interrupted trial must be 1"):
        s.write_partial(make_record(0, status="aborted: interrupted"))
    first = s.write_partial(make_record(1, status="aborted: interrupted"))
    second = s.write_partial(make_record(1, status="aborted: interrupted"))
    assert (first.name, second.name) == ("interrupted_001", "interrupted_001-1")
    assert np.load(first / "mocap.npz")["pos"].shape == (240, 3)
    r = Session.open(s.path)
    assert r.next_j == 1 and r.interrupted() == [first, second]
    assert [t["j"] for t in r.summary()["trials"]] == [0]
    r.write_trial(make_record(1))
    assert [t["j"] for t in Session.open(s.path).completed_trials()] == [0, 1]


def test_open_rejects_non_sessions_and_newer_formats(tmp_path) -> None:
    with pytest.raises(SessionError, match="not a folder"):
        Session.open(tmp_path / "missing")
    (tmp_path / "plain").mkdir()
    with pytest.raises(SessionError, match="not a session folder"):
        Session.open(tmp_path / "plain")
    s = Session.create(tmp_path, CFG, name="new")
    meta = json.loads((s.path / "session.json").read_text())
    meta["format_version"] = FORMAT_VERSION + 1
    (s.path / "session.json").write_text(json.dumps(meta))
    with pytest.raises(SessionFormatError, match=f"format {FORMAT_VERSION + 1}"):
        Session.open(s.path)
    (s.path / "session.json").write_text('{"kind": "something else", "format_version": 1}')
    with pytest.raises(SessionError, match="does not describe"):
        Session.open(s.path)


def test_exception_mid_write_keeps_previous_trials(tmp_path) -> None:
    s = Session.create(tmp_path, CFG)
    s.write_trial(make_record(0))
    before = (s.path / "summary.json").read_bytes()

    def explode(stage: str) -> None:
        if stage == "files_written":
            raise OSError("disk gone")

    s.stage_hook = explode
    with pytest.raises(StorageError, match=r"trial 1 was NOT saved.*disk gone") as info:
        s.write_trial(make_record(1))
    assert info.value.j == 1 and not info.value.saved
    assert not (s.path / "trial_001").exists()
    assert not list(s.path.glob(".tmp_trial_*"))
    assert (s.path / "summary.json").read_bytes() == before
    s.stage_hook = None
    s.write_trial(make_record(1))  # the same j can be written after the failure
    assert [t["j"] for t in Session.open(s.path).completed_trials()] == [0, 1]


CHILD = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_session_store import CFG, make_record
    from gcs.session import Session
    s = Session.create({root!r}, CFG, name="crash")
    s.write_trial(make_record(0))
    s.write_trial(make_record(1))
    def hang(stage):
        if stage == {stage!r}:
            print("STAGE", stage, flush=True)
            time.sleep(60)
    s.stage_hook = hang
    s.write_trial(make_record(2, n=300))
    """
)


@pytest.mark.parametrize(("stage", "expect"), [("files_written", 2), ("renamed", 3)])
def test_killed_mid_write_leaves_completed_trials_intact(tmp_path, stage, expect) -> None:
    code = CHILD.format(tests=str(Path(__file__).parent), root=str(tmp_path), stage=stage)
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=REPO
    )
    try:
        line = proc.stdout.readline()
        assert line.strip() == f"STAGE {stage}", line
        os.kill(proc.pid, signal.SIGKILL)  # a crash, not a clean exit
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    path = tmp_path / "crash"
    if stage == "files_written":
        assert list(path.glob(".tmp_trial_002_*")), "the kill did not land mid-write"
    else:  # renamed but summary.json not yet updated
        assert len(json.loads((path / "summary.json").read_text())["trials"]) == 2
    before = sorted(p.name for p in path.iterdir())
    s = Session.open(path)
    assert sorted(p.name for p in path.iterdir()) == before  # opening and reading change nothing
    assert [t["j"] for t in s.completed_trials()] == list(range(expect))
    assert [t["j"] for t in s.summary()["trials"]] == list(range(expect))
    for j in range(expect):  # every listed trial is complete and readable
        rec = s.load_trial(j)
        assert rec.Y is not None and len(rec.mocap["t"]) == 6 * len(rec.t_u)
    s.write_trial(make_record(expect))  # the campaign continues; the first write repairs
    assert not list(path.glob(".tmp_trial_*"))
    done = list(range(expect + 1))
    assert [t["j"] for t in json.loads((path / "summary.json").read_text())["trials"]] == done
    with open(path / "summary.csv", newline="") as f:
        assert [int(r["j"]) for r in csv.DictReader(f)] == done
