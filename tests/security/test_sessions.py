"""A session folder is input like any other: `gcs fly --resume`, `gcs export`, `gcs report` and
`gcs identify --from` refuse a session whose trial folders were swapped, renamed or copied,
whose JSON has the wrong types or whose arrays declare more than they may hold, naming the file
and the field (or the trial), with exit 2, no traceback, and nothing written, flown or
overwritten. Fast: no flight (a refused `--resume` stops before any simulator starts)."""

from __future__ import annotations

import re
import shutil
import subprocess
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from session_cases import bomb, edit_json, gcs, record_session, snapshot

from gcs.engine.campaign import Campaign
from gcs.identify.data import STEPS_FILE, Experiment, save_steps
from gcs.report import export_mcap
from gcs.runner import _side_texts
from gcs.session import Session, SessionError, SessionFormatError
from gcs.session.files import read_npz
from mission.config import load_config
from mission.plan import build_plan

RESUME = ("fly", "--sim", "--resume")
Damage = Callable[[Path], None]


@pytest.fixture
def session(tmp_path: Path) -> Path:
    """A consistent two-trial session, as `gcs fly` leaves it."""
    return record_session(tmp_path / "root")


def resume(path: Path) -> Campaign:
    """What `gcs fly --resume PATH` builds before anything starts (the campaign checks it)."""
    s = Session.open(path)
    cfg = load_config(s.config_toml())
    csv_text, model_text = _side_texts(cfg, str(path))
    return Campaign(build_plan(cfg, csv_text=csv_text, model_text=model_text), session=s)


def assert_refused(
    proc: subprocess.CompletedProcess, elapsed: float, named: str, limit_s: float = 30.0
) -> None:
    """Exit 2 with one line naming ``named`` (a regex), no traceback, quickly."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert re.search(named, lines[0]), (named, lines[0])
    assert elapsed < limit_s


# ------------------------------------------------- --resume: the trial folders, every trial checked


def _swap(p: Path, fix_j: bool = False) -> None:
    (p / "trial_000").rename(p / "tmp")
    (p / "trial_001").rename(p / "trial_000")
    (p / "tmp").rename(p / "trial_001")
    if fix_j:
        for j in (0, 1):
            edit_json(p / f"trial_{j:03d}" / "trial.json", lambda v, j=j: v.update(j=j))


def _copy(p: Path, fix_j: bool = False, to: str = "trial_002") -> None:
    shutil.copytree(p / "trial_001", p / to)
    if fix_j:
        edit_json(p / to / "trial.json", lambda v: v.update(j=2))


def _prov(j: int, **values: object) -> Damage:
    def damage(p: Path) -> None:
        edit_json(p / f"trial_{j:03d}" / "trial.json",
                  lambda v: v["meta"]["provenance"].update(values))  # fmt: skip

    return damage


def _state_iteration(j: int, it: int, record: bool = False) -> Damage:
    def damage(p: Path) -> None:
        f = p / f"trial_{j:03d}" / "learner_state.npz"
        with np.load(f) as z:
            state = {k: z[k] for k in z.files}
        state["iteration"] = np.array(it)
        np.savez(f, **state)
        if record:
            _prov(j, learner_iteration=it)(p)

    return damage


def _link(p: Path) -> None:
    shutil.rmtree(p / "trial_001")
    (p / "trial_001").symlink_to(p / "trial_000", target_is_directory=True)


RESUME_DAMAGE = {
    "swapped": (_swap, r"trial_000/trial\.json: j: is 1 in the folder of trial 0"),
    "renamed": (lambda p: (p / "trial_001").rename(p / "trial_1"),
                r"/trial_1: an unexpected trial folder"),
    "duplicated": (_copy, r"trial_002/trial\.json: j: is 1 in the folder of trial 2"),
    "duplicated-j-edited": (lambda p: _copy(p, fix_j=True),
                            r"trial_002: a copy of trial_001 \(the same mocap\.npz\)"),
    "swapped-j-edited": (lambda p: _swap(p, fix_j=True),
                         r"trial_000/trial\.json: learner iteration 2 cannot follow 0 at the "
                         r"start"),
    "gap": (lambda p: _copy(p, fix_j=True, to="trial_003"),
            r"trial_002: missing, but the trials go on to trial_003"),
    "wider-number": (lambda p: (p / "trial_001").rename(p / "trial_0001"),
                     r"/trial_0001: an unexpected trial folder"),
    "copy-beside": (lambda p: _copy(p, to="trial_001.bak"),
                    r"/trial_001\.bak: an unexpected trial folder"),
    "linked": (_link, r"/trial_001: not a folder \(a trial is a folder, never a link\)"),
    "earlier-config": (_prov(0, config_sha256="0" * 64),
                       r"config\.toml: differs from the one trial 0 was flown with "
                       r"\(trial_000/trial\.json config_sha256\)"),
    "earlier-model": (_prov(0, model_sha256="1" * 64),
                      r"model\.toml: differs from the one trial 0 was flown with"),
    "earlier-trajectory": (_prov(0, trajectory_sha256="2" * 64),
                           r"the trajectory differs from the one trial 0 was flown with"),
    "iteration-skips": (_state_iteration(1, 5, record=True),
                        r"trial_001/trial\.json: learner iteration 5 cannot follow 1 of trial 0"),
    "earlier-state": (_state_iteration(0, 7),
                      r"trial_000/learner_state\.npz: iteration 7 is not the 1 recorded in "
                      r"trial_000/trial\.json"),
    "U_next-shape": (lambda p: _ilc(p / "trial_001" / "ilc.npz", U_next=np.zeros((3, 2))),
                     r"trial_001/ilc\.npz: array U_next: shape \(3, 2\) does not fit"),
}  # fmt: skip


def _ilc(f: Path, **arrays: np.ndarray) -> None:
    with np.load(f) as z:
        ilc = {k: z[k] for k in z.files}
    np.savez(f, **{**ilc, **arrays})


def test_a_consistent_session_resumes(session: Path) -> None:
    camp = resume(session)
    assert camp.next_j == 2 and camp.ilc.iteration == 2


@pytest.mark.parametrize("case", list(RESUME_DAMAGE))
def test_resume_refuses_an_inconsistent_session_naming_the_trial(session: Path, case) -> None:
    damage, named = RESUME_DAMAGE[case]
    damage(session)
    before = snapshot(session)
    with pytest.raises(SessionError, match=named):
        resume(session)
    proc, elapsed = gcs(*RESUME, str(session), "--trials", "3")
    assert_refused(proc, elapsed, named)
    assert "session:" not in proc.stdout and "already flown" not in proc.stdout
    assert snapshot(session) == before


# ---------------------------------------------------------- JSON of the wrong type, every reader


def _raw(rel: str, text: str) -> Damage:
    return lambda p: (p / rel).write_text(text)


JSON_DAMAGE = {
    "trial-list": (_raw("trial_001/trial.json", "[1, 2]"), "trial_001/trial.json",
                   r"\(top level\): expected an object, got a list"),
    "meta-string": (lambda p: edit_json(p / "trial_001/trial.json", lambda v: v.update(meta="x")),
                    "trial_001/trial.json", r"meta: expected an object, got a string"),
    "e_pos-NaN-string": (lambda p: edit_json(p / "trial_001/trial.json",
                                             lambda v: v.update(e_pos="NaN")),
                         "trial_001/trial.json",
                         r"e_pos: expected a finite number or null, got a string"),
    "e_pos-NaN": (lambda p: (p / "trial_000/trial.json").write_text(
        (p / "trial_000/trial.json").read_text().replace('"e_pos": 0.1', '"e_pos": NaN')),
        "trial_000/trial.json", r"e_pos: expected a finite number or null, got a non-finite"),
    "j-boolean": (lambda p: edit_json(p / "trial_000/trial.json", lambda v: v.update(j=False)),
                  "trial_000/trial.json", r"j: expected an integer >= 0, got a boolean"),
    "status-number": (lambda p: edit_json(p / "trial_000/trial.json",
                                          lambda v: v.update(status=1)),
                      "trial_000/trial.json", r"status: expected 'ok' or 'aborted: <why>'"),
    "axes": (lambda p: edit_json(p / "trial_000/trial.json", lambda v: v.update(axes=["x"])),
             "trial_000/trial.json", r"axes: expected null or distinct letters"),
    "provenance-list": (lambda p: edit_json(p / "trial_001/trial.json",
                                            lambda v: v["meta"].update(provenance=[])),
                        "trial_001/trial.json", r"meta\.provenance: expected an object"),
    "iteration-string": (_prov(1, learner_iteration="2"), "trial_001/trial.json",
                         r"meta\.provenance\.learner_iteration: expected an integer"),
    "t0-string": (lambda p: edit_json(p / "trial_000/trial.json",
                                      lambda v: v["meta"].update(t0="now")),
                  "trial_000/trial.json", r"meta\.t0: expected a finite number or null"),
    "not-json": (_raw("trial_000/trial.json", "{"), "trial_000/trial.json",
                 r"not valid JSON \(JSONDecodeError\)"),
    "deep": (_raw("trial_000/trial.json", "[" * 100_000), "trial_000/trial.json",
             r"not valid JSON \(RecursionError\)"),
    "summary-list": (_raw("summary.json", "[]"), "summary.json",
                     r"\(top level\): expected an object, got a list"),
    "summary-final": (lambda p: edit_json(p / "summary.json", lambda v: v.update(final="x")),
                      "summary.json", r"final: expected an object, got a string"),
    "summary-trials": (lambda p: edit_json(p / "summary.json", lambda v: v.update(trials=3)),
                       "summary.json", r"trials: expected a list, got an integer"),
    "version-string": (lambda p: edit_json(p / "session.json",
                                           lambda v: v.update(format_version="1")),
                       "session.json", r"has no valid format_version \(a string\)"),
}  # fmt: skip
MAIN_JSON_CASES = ("trial-list", "meta-string", "e_pos-NaN-string")


@pytest.mark.parametrize("case", list(JSON_DAMAGE))
def test_every_reader_refuses_json_of_the_wrong_type(session: Path, tmp_path, case) -> None:
    damage, rel, named = JSON_DAMAGE[case]
    damage(session)
    before = snapshot(session)
    with pytest.raises(SessionFormatError, match=named) as err:
        Session.open(session)
    assert str(session / rel) in str(err.value) and err.value.path == session / rel
    with pytest.raises(SessionError, match=named):
        resume(session)
    with pytest.raises(export_mcap.ExportError, match=named):
        export_mcap.export_session(session, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    assert snapshot(session) == before


@pytest.mark.parametrize("case", MAIN_JSON_CASES)
def test_resume_export_and_report_of_wrong_json_exit_2(session: Path, tmp_path, case) -> None:
    damage, rel, named = JSON_DAMAGE[case]
    damage(session)
    before = snapshot(session)
    named = f"{session / rel}: {named}"
    proc, elapsed = gcs(*RESUME, str(session), "--trials", "3")
    assert_refused(proc, elapsed, named)
    assert "session:" not in proc.stdout
    proc, elapsed = gcs("export", str(session), "--mcap", str(tmp_path / "o.mcap"))
    assert_refused(proc, elapsed, named)
    proc, elapsed = gcs("report", str(session), "--out", str(tmp_path / "r"))
    assert_refused(proc, elapsed, named)
    assert not (tmp_path / "o.mcap").exists() and not list(tmp_path.glob("r/*"))
    assert snapshot(session) == before


EVENT_DAMAGE = {
    "row-list": ("events.jsonl", "[1, 2]\n", r"line 2: expected an object, got a list"),
    "wall-list": ("events.jsonl", '{"t": 1.0, "wall": []}\n', r"line 2: wall: expected a number"),
    "t-string": ("events.jsonl", '{"t": "1", "kind": "x"}\n', r"line 2: t: expected a finite"),
    "trial-kind": ("trial_000/events.jsonl", '{"kind": 3}\n', r"line 2: kind: expected a string"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(EVENT_DAMAGE))
def test_export_and_report_refuse_event_rows_of_the_wrong_type(session, tmp_path, case) -> None:
    rel, line, named = EVENT_DAMAGE[case]
    with open(session / rel, "a") as f:
        f.write(line)
    before = snapshot(session)
    named = f"{session / rel}: {named}"
    if rel == "events.jsonl":
        proc, elapsed = gcs("export", str(session), "--mcap", str(tmp_path / "o.mcap"))
        assert_refused(proc, elapsed, named)
        assert not (tmp_path / "o.mcap").exists()
    proc, elapsed = gcs("report", str(session), "--out", str(tmp_path / "r"))
    assert_refused(proc, elapsed, named)
    assert snapshot(session) == before


# ------------------------------------------------------ export and report: where they write


@pytest.mark.parametrize("target", ["summary.json", "trial_000/ilc.npz", "new.mcap", "."])
@pytest.mark.parametrize("force", [False, True])
def test_export_never_writes_into_the_session(session: Path, target, force) -> None:
    before = snapshot(session)
    out = session / target
    proc, elapsed = gcs("export", str(session), "--mcap", str(out), *(["--force"] * force))
    assert_refused(proc, elapsed, rf"--mcap {re.escape(str(out))}: inside the session folder")
    assert snapshot(session) == before


def test_export_refuses_a_link_into_the_session(session: Path, tmp_path) -> None:
    link = tmp_path / "flight.mcap"
    link.symlink_to(session / "summary.json")
    before = snapshot(session)
    proc, elapsed = gcs("export", str(session), "--mcap", str(link), "--force")
    assert_refused(proc, elapsed, r"flight\.mcap: inside the session folder")
    assert snapshot(session) == before and link.is_symlink()


def test_export_overwrites_an_existing_file_only_with_force(session: Path, tmp_path) -> None:
    out = tmp_path / "flight.mcap"
    out.write_bytes(b"an earlier export")
    before = snapshot(session)
    proc, elapsed = gcs("export", str(session), "--mcap", str(out))
    assert_refused(proc, elapsed, rf"--mcap {re.escape(str(out))}: exists \(pass --force")
    assert out.read_bytes() == b"an earlier export"
    proc, _ = gcs("export", str(session), "--mcap", str(out), "--force")
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:5] == b"\x89MCAP" and snapshot(session) == before
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize("target", [".", "trial_000", "px4"])
def test_report_never_writes_into_the_session_but_its_report_folder(session, target) -> None:
    before = snapshot(session)
    out = session / target
    proc, elapsed = gcs("report", str(session), "--out", str(out), "--force")
    assert_refused(proc, elapsed, rf"--out {re.escape(str(out))}: inside the session folder")
    assert snapshot(session) == before


def test_report_overwrites_a_report_only_with_force(session: Path, tmp_path) -> None:
    out = tmp_path / "r"
    out.mkdir()
    (out / "report.md").write_text("an earlier report")
    proc, elapsed = gcs("report", str(session), "--out", str(out))
    assert_refused(proc, elapsed, rf"{re.escape(str(out / 'report.md'))}: exists \(pass --force")
    assert [p.name for p in out.iterdir()] == ["report.md"]
    assert (out / "report.md").read_text() == "an earlier report"
    proc, _ = gcs("report", str(session), "--out", str(out), "--force")
    assert proc.returncode == 0, proc.stderr
    assert "# Campaign report" in (out / "report.md").read_text()
    # the default folder, SESSION/report: the first report is written, a second needs --force
    before = snapshot(session)
    proc, _ = gcs("report", str(session))
    assert proc.returncode == 0, proc.stderr
    written = snapshot(session)
    assert {k: v for k, v in written.items() if not k.startswith("report")} == before
    proc, elapsed = gcs("report", str(session))
    assert_refused(proc, elapsed, r"/report/paths_ne\.png: exists \(pass --force")
    assert snapshot(session) == written


# ------------------------------------------------ npz arrays bounded by their headers


@pytest.mark.parametrize(
    "array",
    [np.arange(12.0).reshape(3, 4), np.asfortranarray(np.arange(6).reshape(2, 3)),
     np.array(3), np.zeros((0, 3)), np.array([True, False]), np.array("kilc"),
     np.arange(4, dtype=">i2"), np.array([1 + 2j])],
    ids=["float", "fortran", "0-d", "empty", "bool", "text", "big-endian", "complex"],
)  # fmt: skip
def test_the_bounded_reader_reads_what_numpy_writes(tmp_path: Path, array) -> None:
    np.savez(tmp_path / "a.npz", a=array, b=np.ones(2))
    got = read_npz(tmp_path / "a.npz")
    assert set(got) == {"a", "b"} and got["a"].dtype == array.dtype
    np.testing.assert_array_equal(got["a"], array)
    assert got["a"].flags.writeable
    assert set(read_npz(tmp_path / "a.npz", ("b", "c"))) == {"b"}


BOMBS = {
    "huge": ((1 << 28, 2), "<f8", r"needs 4294967296 bytes, more than"),
    "object": ((3,), "|O", r"dtype \|O: objects and records are not read"),
    "record": ((3,), [("a", "<f8")], r"objects and records are not read"),
    "date": ((3,), "<M8[s]", r"not plain numbers or short text"),
    "truncated": ((1000,), "<f8", r"holds 64 of the 8000 bytes its header declares"),
}  # fmt: skip


@pytest.mark.parametrize("name", ["mocap", "setpoints", "ilc", "learner_state"])
@pytest.mark.parametrize("case", list(BOMBS))
def test_arrays_are_bounded_before_anything_is_allocated(session: Path, name, case) -> None:
    shape, descr, named = BOMBS[case]
    key = {"mocap": "pos", "setpoints": "t", "ilc": "U", "learner_state": "P"}[name]
    f = session / "trial_001" / f"{name}.npz"
    bomb(f, key, shape, descr)
    s = Session.open(session)
    tracemalloc.start()
    try:
        with pytest.raises(SessionFormatError, match=rf"{key}: .*{named}") as err:
            s.load_arrays(1, name)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert err.value.path == f and err.value.field == key
    assert str(f) in str(err.value) and peak < 32 << 20


def test_identify_from_a_session_with_an_npz_bomb_exits_2(session: Path, tmp_path) -> None:
    bomb(session / "trial_000" / "mocap.npz", "pos")
    before = snapshot(session)
    proc, elapsed = gcs("identify", "--from", str(session), "--out", str(tmp_path / "m.toml"))
    assert_refused(proc, elapsed, r"trial_000/mocap\.npz: array pos: shape \(268435456, 2\)")
    assert not (tmp_path / "m.toml").exists() and snapshot(session) == before


def test_identify_from_a_steps_bomb_exits_2(tmp_path: Path) -> None:
    steps = tmp_path / STEPS_FILE
    t = np.linspace(0.0, 2.0, 50)
    save_steps(steps, [Experiment(t, np.zeros((50, 3)), np.zeros((50, 3)), 0)])
    bomb(steps, "y_0")
    proc, elapsed = gcs("identify", "--from", str(steps), "--out", str(tmp_path / "m.toml"))
    assert_refused(proc, elapsed, r"steps\.npz: array y_0: shape \(268435456, 2\)")
    assert not (tmp_path / "m.toml").exists()


@pytest.mark.parametrize(
    ("name", "key", "command"),
    [("learner_state", "P", "fly"), ("setpoints", "t", "export"), ("ilc", "U", "report")],
)
def test_commands_refuse_an_npz_bomb_with_exit_2(session, tmp_path, name, key, command) -> None:
    bomb(session / "trial_001" / f"{name}.npz", key)
    before = snapshot(session)
    out = tmp_path / "out"
    args = {"fly": (*RESUME, str(session), "--trials", "3"),
            "export": ("export", str(session), "--mcap", str(out)),
            "report": ("report", str(session), "--out", str(out))}[command]  # fmt: skip
    proc, elapsed = gcs(*args)
    assert_refused(proc, elapsed, rf"trial_001/{name}\.npz: array {key}: shape \(268435456, 2\)")
    assert "session:" not in proc.stdout
    assert not out.exists() or not list(out.iterdir())
    assert snapshot(session) == before
