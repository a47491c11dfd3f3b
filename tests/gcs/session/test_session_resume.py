"""`--resume` continues only from a consistent session: the last trial's files are all there and
were produced by the session's own config.toml and model.toml, this trajectory and the
recorded learner iteration; the session's model.toml is the model; metadata survives. No flight:
the campaign is built (everything it checks before connecting) and `gcs fly --resume` is run
without a simulator, so a refusal is shown before anything starts."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.engine.campaign import Campaign
from gcs.engine.records import provenance, write_final
from gcs.runner import _side_texts
from gcs.session import Session, SessionError, TrialRecord
from mission.config import config_to_toml, load_config
from mission.model_file import default_model, model_to_toml
from mission.plan import build_plan

REPO = Path(__file__).resolve().parents[3]


def record_session(root: Path, cfg=None) -> tuple[Session, Campaign, np.ndarray]:
    """A session with one completed trial, written as the campaign writes it (provenance)."""
    cfg = cfg or load_config()
    model_text = Path(cfg.model.file).read_text() if cfg.model.file else None
    camp = Campaign(build_plan(cfg, model_text=model_text))
    model_text = model_text or model_to_toml(default_model(cfg.trajectory.feedforward))
    s = Session.create(root, config_to_toml(cfg), model_text, name="s")
    state = dict(camp.ilc.state_dict())
    g = camp.grid
    U_next = np.asarray(camp.U) + 0.01
    meta = {"n_mocap": 1234, "gate_wait_s": 2.5, "max_deviation": 0.12, "learner_note": "kf"}
    s.write_trial(
        TrialRecord(
            j=0, status="ok", t_u=g.t_u, t_y=g.t_y, U=camp.U, e_pos=0.2, ratio=1.0,
            y_desired=g.y_desired, U_next=U_next, learner_state=state,
            meta={**meta, "provenance": provenance(s, g, state)},
        )
    )  # fmt: skip
    return s, camp, U_next


def resume(path: Path) -> Campaign:
    """What `gcs fly --resume` builds: the session's config and its own model."""
    s = Session.open(path)
    cfg = load_config(s.config_toml())
    csv_text, model_text = _side_texts(cfg, str(path))
    return Campaign(build_plan(cfg, csv_text=csv_text, model_text=model_text), session=s)


def test_a_consistent_session_resumes_with_its_input_and_metadata(tmp_path) -> None:
    s, _, U_next = record_session(tmp_path)
    camp = resume(s.path)
    assert camp.next_j == 1
    np.testing.assert_array_equal(camp.U, U_next)
    write_final(camp.session, camp.results)  # what shutdown writes after a resume
    row = json.loads((s.path / "summary.json").read_text())["final"]["trials"][0]
    assert row["n_mocap"] == 1234 and row["gate_wait_s"] == 2.5 and row["learner_note"] == "kf"
    assert row["max_deviation"] == pytest.approx(0.12)


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        (lambda p: (p / "trial_000" / "ilc.npz").unlink(), r"trial_000/ilc\.npz: missing"),
        (
            lambda p: (p / "trial_000" / "learner_state.npz").unlink(),
            r"learner_state\.npz: missing",
        ),
        (lambda p: (p / "trial_000" / "ilc.npz").write_bytes(b"junk"), r"ilc\.npz: unreadable"),
        (
            lambda p: (p / "config.toml").write_text(
                (p / "config.toml")
                .read_text()
                .replace('shape = "figure_eight"', 'shape = "circle"')
            ),
            r"config\.toml: differs from the one trial 0 was flown with",
        ),
        (
            lambda p: (p / "model.toml").write_text(
                (p / "model.toml").read_text() + "\n# edited\n"
            ),
            r"model\.toml: differs",
        ),
        (lambda p: (p / "model.toml").unlink(), r"model\.toml: missing"),
    ],
    ids=["no-ilc", "no-state", "bad-ilc", "trajectory-changed", "model-edited", "no-model"],
)
def test_resume_refuses_naming_the_file(tmp_path, damage, named) -> None:
    s, _, _ = record_session(tmp_path)
    damage(s.path)
    with pytest.raises(SessionError, match=named):
        resume(s.path)


def test_resume_refuses_a_trajectory_changed_by_an_override(tmp_path) -> None:
    s, _, _ = record_session(tmp_path)
    cfg = load_config(Session.open(s.path).config_toml(), {"trajectory.omega": 0.8})
    with pytest.raises(SessionError, match="the trajectory differs"):
        model_text = Session.open(s.path).model_toml()
        Campaign(build_plan(cfg, model_text=model_text), session=Session.open(s.path))


def test_resume_refuses_a_learner_state_of_another_iteration(tmp_path) -> None:
    s, _, _ = record_session(tmp_path)
    f = s.path / "trial_000" / "learner_state.npz"
    with np.load(f) as z:
        state = {k: z[k] for k in z.files}
    state["iteration"] = np.asarray(int(state["iteration"]) + 1)
    np.savez(f, **state)
    with pytest.raises(SessionError, match=r"learner_state\.npz: iteration"):
        resume(s.path)


def test_the_sessions_own_model_is_used_not_model_file(tmp_path) -> None:
    model = tmp_path / "lab.toml"
    model.write_text(model_to_toml(default_model(load_config().trajectory.feedforward)))
    cfg = load_config(None, {"model.file": str(model)})
    s, _, _ = record_session(tmp_path / "root", cfg)  # model.toml = default model text
    model.write_text("this file has changed since the campaign began")
    camp = resume(s.path)  # the changed model.file is never read
    assert camp.next_j == 1


def test_gcs_fly_resume_with_a_missing_ilc_npz_refuses_before_anything_starts(tmp_path) -> None:
    s, _, _ = record_session(tmp_path)
    (s.path / "trial_000" / "ilc.npz").unlink()
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "fly", "--resume", str(s.path), "--trials", "3"],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "trial_000/ilc.npz: missing" in proc.stderr
    assert "Traceback" not in proc.stderr and "session:" not in proc.stdout
    assert time.monotonic() - t0 < 30
