"""`gcs fly --sim --trials 2` with mocap.source = ros2: the simulator's poses reach the GCS only
over DDS (relayed by tools.dds_mocap, as a ROS 2 driver publishes them), the campaign learns as
over Zenoh; then `gcs export --mcap` of that session read back with an independent reader
(mcap + mcap_ros2's decoder, which parses the schemas in the file) gives the session's arrays."""

from __future__ import annotations

import numpy as np
import pytest
from fly_helpers import only_session, read_summary, run_gcs, set_args, short_overrides

from gcs.mocap.formats import enu_to_ned
from gcs.session import Session

pytestmark = pytest.mark.integration


def read_mcap(path) -> dict[str, list]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((schema.name, message.log_time, msg))
    return out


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
    m = read_mcap(out)
    mocap = [s.load_arrays(j, "mocap") for j in (0, 1)]
    pos = np.concatenate([a["pos"] for a in mocap])
    q = np.concatenate([a["q"] for a in mocap])
    ned = m["/mocap/pose_ned"]
    assert {x[0] for x in ned} == {"geometry_msgs/msg/PoseStamped"}
    got = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for _, _, p in ned])
    np.testing.assert_allclose(got, pos, atol=1e-12)
    got_q = np.array([[o.w, o.x, o.y, o.z] for o in (p.pose.orientation for _, _, p in ned)])
    np.testing.assert_allclose(got_q, q, atol=1e-12)
    # the log times are the GCS times shifted by one offset: their differences are the same
    t = np.concatenate([a["t"] for a in mocap])
    lt = np.array([x[1] for x in ned], np.int64)
    np.testing.assert_allclose(np.diff(lt) * 1e-9, np.diff(t), atol=2e-9)
    enu = m["/mocap/pose_enu"][len(mocap[0]["t"])]  # the first pose of trial 1
    pe, _ = enu_to_ned(mocap[1]["pos"][0], mocap[1]["q"][0])
    assert enu[2].header.frame_id == "enu"
    np.testing.assert_allclose([enu[2].pose.position.x, enu[2].pose.position.y], pe[:2])
    sp = np.concatenate([s.load_arrays(j, "setpoints")["pos"] for j in (0, 1)])
    got = np.array([[p.point.x, p.point.y, p.point.z] for _, _, p in m["/setpoint/position"]])
    np.testing.assert_allclose(got, sp, atol=1e-12)
    for topic, key in (("/trial/input", "U"), ("/trial/desired", "y_desired")):
        want = np.concatenate([s.load_arrays(j, "ilc")[key] for j in (0, 1)])  # axes n, e
        got = np.array([[p.point.x, p.point.y, p.point.z] for _, _, p in m[topic]])
        np.testing.assert_allclose(got[:, :2], want, atol=1e-12)
        assert np.isnan(got[:, 2]).all(), "the unlearned axis d is NaN"
    texts = [mk.text for _, _, mk in m["/trial/boundary"]]
    assert texts == ["trial 0 start", "trial 0 end: ok", "trial 1 start", "trial 1 end: ok"]
    events = s.events()
    assert [lg.msg for _, _, lg in m["/rosout"]] == [e["message"] for e in events]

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
