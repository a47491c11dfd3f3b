"""`gcs fly --sim --trials 2` with mocap.source = ros2: the simulator's poses reach the GCS only
over DDS (relayed by tools.dds_mocap, as a ROS 2 driver publishes them), the campaign learns as
over Zenoh; then `gcs export --mcap` of that session read back with an independent reader
(mcap, and a protobuf decoder that parses the schemas in the file) gives the session's arrays."""

from __future__ import annotations

import numpy as np
import pytest
from fly_helpers import only_session, read_summary, run_gcs, set_args, short_overrides

from gcs.mocap.formats import enu_to_ned
from gcs.session import Session
from tests.gcs.live.mcapread import read_mcap

pytestmark = pytest.mark.integration


def _xyz(d: dict) -> list[float]:
    return [d["x"], d["y"], d["z"]]


@pytest.mark.timeout(240)
def test_fly_sim_over_ros2_learns_and_exports_to_mcap(tmp_path):
    sessions = tmp_path / "sessions"
    over = short_overrides(**{"mocap.source": "ros2", "mocap.topic": "/vrpn_mocap/cf1/pose"})
    proc = run_gcs("fly", "--sim", "--trials", "2", "--out", str(sessions), *set_args(over),
                   timeout=200)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    session = only_session(sessions)
    trials = read_summary(session)["trials"]
    assert [t["status"] for t in trials] == ["ok", "ok"]
    assert trials[0]["e_pos"] > 0.03 and trials[1]["ratio"] <= 0.5, trials
    s = Session.open(session)
    assert s.config()["mocap"]["source"] == "ros2"

    out = tmp_path / "flight.mcap"
    proc = run_gcs("export", str(session), "--mcap", str(out), timeout=120)
    assert proc.returncode == 0, proc.stderr
    kinds, m = read_mcap(out)
    mocap = [s.load_arrays(j, "mocap") for j in (0, 1)]
    pos = np.concatenate([a["pos"] for a in mocap])
    q = np.concatenate([a["q"] for a in mocap])
    ned = m["/mocap/pose_ned"]
    assert kinds["/mocap/pose_ned"] == ("foxglove.PoseInFrame", "protobuf")
    got = np.array([_xyz(p["pose"]["position"]) for _, p in ned])
    np.testing.assert_allclose(got, pos, atol=1e-12)
    got_q = np.array([[o["w"], o["x"], o["y"], o["z"]] for o in (p["pose"]["orientation"]
                                                                  for _, p in ned)])  # fmt: skip
    np.testing.assert_allclose(got_q, q, atol=1e-12)
    # the log times are the GCS times shifted by one offset: their differences are the same
    t = np.concatenate([a["t"] for a in mocap])
    lt = np.array([x[0] for x in ned], np.int64)
    np.testing.assert_allclose(np.diff(lt) * 1e-9, np.diff(t), atol=2e-9)
    enu = m["/mocap/pose_enu"][len(mocap[0]["t"])]  # the first pose of trial 1
    pe, _ = enu_to_ned(mocap[1]["pos"][0], mocap[1]["q"][0])
    assert enu[1]["frame_id"] == "enu"
    np.testing.assert_allclose(_xyz(enu[1]["pose"]["position"])[:2], pe[:2])
    sp = np.concatenate([s.load_arrays(j, "setpoints")["pos"] for j in (0, 1)])
    got = np.array([_xyz(p["point"]) for _, p in m["/setpoint/position"]])
    np.testing.assert_allclose(got, sp, atol=1e-12)
    for topic, key in (("/trial/input", "U"), ("/trial/desired", "y_desired")):
        want = np.concatenate([s.load_arrays(j, "ilc")[key] for j in (0, 1)])  # axes n, e
        strips = [u["entities"][0] for _, u in m[topic]]  # one line strip per trial
        assert [int(e["metadata"][0]["value"]) for e in strips] == [0, 1]
        got = np.array([_xyz(p) for e in strips for p in e["lines"][0]["points"]])
        np.testing.assert_allclose(got[:, :2], want, atol=1e-12)
        # the unlearned axis d: that of the setpoints sent
        assert sp[:, 2].min() - 1e-9 <= got[:, 2].min() <= got[:, 2].max() <= sp[:, 2].max() + 1e-9
    texts = [u["entities"][0]["texts"][0]["text"] for _, u in m["/trial/boundary"]]
    assert texts == ["trial 0 start", "trial 0 end: ok", "trial 1 start", "trial 1 end: ok"]
    events = s.events()
    assert [lg["message"] for _, lg in m["/rosout"]] == [e["message"] for e in events]
    assert [r["j"] for _, r in m["/trial/e_pos"]] == [0, 1]

    # gcs fly downloaded PX4's ULog of the flight once landed; pyulog reads it and it matches
    # the session: the flight's duration, and PX4's estimate along the mocap path
    from pyulog import ULog

    files = sorted((session / "px4").glob("*.ulg"))
    # PX4's log ids are 0-based, in directory order (mavlink_log_handler.cpp: _next_entry = 0)
    assert [f.name for f in files] == ["log_000.ulg"]
    ulog = ULog(str(files[0]))
    lp = ulog.get_dataset("vehicle_local_position").data
    t_log = lp["timestamp"] * 1e-6
    armed = [e["t"] for e in events if e["message"] == "armed"]
    disarmed = [e["t"] for e in events if e["message"] == "disarmed"]
    assert len(armed) == len(disarmed) == 1
    assert t_log[-1] - t_log[0] == pytest.approx(disarmed[0] - armed[0], abs=0.3)
    t_gcs = t - (armed[0] - t_log[0])  # the two clocks aligned at arming
    est = np.column_stack([np.interp(t_gcs, t_log, lp[k]) for k in ("x", "y", "z")])
    err = np.linalg.norm(est - pos, axis=1)
    assert np.median(err) < 0.03 and err.max() < 0.15, (np.median(err), err.max())
    # gcs report overlays that estimate on the mocap path
    proc = run_gcs("report", str(session), "--out", str(tmp_path / "report"), timeout=120)
    assert proc.returncode == 0, proc.stderr
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## PX4 estimate" in md and (tmp_path / "report" / "px4_estimate.png").is_file()
    rows = [line for line in md.splitlines() if line.startswith(("| 0 |", "| 1 |"))]
    medians = [float(r.split("|")[2]) for r in rows[-2:]]
    assert all(m < 3.0 for m in medians), rows
