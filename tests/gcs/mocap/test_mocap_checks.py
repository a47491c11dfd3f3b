"""Mocap plausibility (gcs.mocap.checks) on MocapClient's ingest path, which every mocap source
takes: refused samples are counted and never become `latest`, are never recorded and never
reach a listener (so never the vehicle)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.engine.safety.monitor import mocap_abort
from gcs.engine.safety.policy import Action, Cause, decide
from gcs.mocap.checks import Limits, Plausibility, outside_fence, stream_alarm
from gcs.mocap.client import MocapClient
from gcs.mocap.formats import encode_compact
from mission.config import load_config

KEY = "mocap/vehicle/pose"
Q = (1.0, 0.0, 0.0, 0.0)
RATE = 100.0


def client(**limits) -> MocapClient:
    return MocapClient(["tcp/127.0.0.1:1"], KEY, "compact", "ned", limits=Limits(**limits))


def feed(mc: MocapClient, t: float, pos, t_source: float | None = None, **kw):
    """Ingest one compact NED pose received at GCS time t [s], stamped t_source [s]."""
    ts = t if t_source is None else t_source
    return mc.ingest(KEY, encode_compact(round(ts * 1e9), pos, Q), None, t, **kw)


def stream(mc: MocapClient, n: int, t0: float = 100.0, epoch: float = 1.7e9):
    """n plausible samples at RATE: hovering at (0, 0, -1) m, stamped in a Unix epoch."""
    for k in range(n):
        t = t0 + k / RATE
        assert feed(mc, t, (0.0, 0.001 * k, -1.0), epoch + t) is not None
    return t0 + n / RATE, epoch


def test_huge_and_out_of_bounds_poses_are_refused_and_counted() -> None:
    mc = client()
    t, epoch = stream(mc, 10)
    rec = mc.record()
    for k, pos in enumerate([(1e300, 0.0, -1.0), (0.0, -1e300, -1.0), (0.0, 0.0, 2e3)]):
        assert feed(mc, t + k / RATE, pos, epoch + t + k / RATE) is None
    assert mc.stats.bad == 3 and "outside" in mc.last_error
    assert len(rec) == 0 and np.allclose(mc.latest.pos, (0.0, 0.009, -1.0))
    assert mc.alarm is None  # bad poses are refused; only a burst of jumps/stamps alarms


def test_replays_and_old_or_future_stamps_are_refused_and_counted() -> None:
    mc = client()
    t, epoch = stream(mc, 20)
    last, last_ts = mc.latest, epoch + t - 1 / RATE
    assert feed(mc, t, last.pos, last_ts) is None  # the same stamp again
    assert feed(mc, t + 0.01, (0.0, 0.0, -1.0), last_ts - 1.0) is None  # 1 s old
    assert feed(mc, t + 0.02, (0.0, 0.0, -1.0), 1.0) is None  # 1970
    assert mc.stats.duplicate == 3
    assert feed(mc, t + 0.03, (0.0, 0.0, -1.0), 2.15e9) is None  # 2038: ahead of the stream
    # a fresh-looking stamp that arrives 1 s late (a stalled or replaying source)
    assert feed(mc, t + 1.05, (0.0, 0.02, -1.0), last_ts + 0.05) is None
    assert mc.stats.late == 2 and "stamp_window_s" in mc.last_error
    assert mc.latest is last
    # the stream goes on: the next plausible sample is accepted
    assert feed(mc, t + 1.06, (0.0, 0.02, -1.0), last_ts + 1.06) is not None


def test_source_clock_drift_is_not_late() -> None:
    mc = client()
    for k in range(3000):  # 30 s at 100 Hz, the source clock 1 % slow: 0.3 s in all
        t = k / RATE
        assert feed(mc, t, (0.0, 0.0, -1.0), 50.0 + 0.99 * t) is not None, k


def test_jumps_are_rejected_scaled_by_dt_and_a_burst_alarms() -> None:
    mc = client(max_jump=0.15, jump_dt=1 / 30)
    t, epoch = stream(mc, 5)
    assert feed(mc, t, (0.3, 0.0, -1.0), epoch + t) is None  # 0.3 m in 10 ms
    assert mc.stats.rejected == 1 and "jump" in mc.last_error
    # the same 0.3 m after a 0.2 s gap is a plausible 1.5 m/s (bound 0.15 * 0.2 * 30 = 0.9 m)
    assert feed(mc, t + 0.2, (0.3, 0.0, -1.0), epoch + t + 0.2) is not None
    assert mc.alarm is None
    for k in range(1, 6):
        feed(mc, t + 0.2 + k / RATE, (2.3, 0.0, -1.0), epoch + t + 0.2 + k / RATE)  # 2 m
    assert mc.stats.rejected == 6
    assert mc.alarm is not None and "5 implausible samples" in mc.alarm
    assert np.allclose(mc.latest.pos, (0.3, 0.0, -1.0))  # the 2 m jump was never used


def test_a_spoofer_republishing_every_pose_03_m_off_is_detected_and_never_used() -> None:
    """The red team's case: after every real pose a second source sends it again 0.3 m off,
    with the same stamp (and, in a second run, with a stamp of its own)."""
    for own_stamp in (False, True):
        mc = client()
        seen = []
        mc.add_listener(seen.append)  # (listeners run on the loop; here: the recorder)
        rec = mc.record()
        epoch = 1.7e9
        for k in range(20):
            t = 100.0 + k / RATE
            real = (0.0, 0.001 * k, -1.0)
            assert feed(mc, t, real, epoch + t) is not None
            ts = epoch + t + (0.001 if own_stamp else 0.0)
            assert feed(mc, t + 0.001, (0.3, 0.001 * k, -1.0), ts) is None
        trace = rec.stop()
        assert len(trace) == 20 and np.allclose(trace.pos[:, 0], 0.0)  # only real poses
        assert mc.alarm is not None
        assert mc.stats.duplicate + mc.stats.rejected == 20


def test_a_second_publisher_alarms_and_a_pinned_one_is_kept() -> None:
    mc = client()
    t, epoch = stream(mc, 3)
    assert feed(mc, t, (0.0, 0.0, -1.0), epoch + t, publisher="aa/1") is not None
    feed(mc, t + 0.01, (0.0, 0.0, -1.0), epoch + t + 0.01, publisher="bb/7")
    assert mc.alarm is not None and "more than one publisher" in mc.alarm
    pinned = client(publisher="aa/1")
    for k in range(5):
        tk = 100.0 + k / RATE
        assert feed(pinned, tk, (0.0, 0.0, -1.0), tk, publisher="aa/1") is not None
        assert feed(pinned, tk + 0.001, (0.3, 0.0, -1.0), tk + 0.001, publisher="bb/7") is None
        assert feed(pinned, tk + 0.002, (0.3, 0.0, -1.0), tk + 0.002) is None  # unidentified
    assert pinned.stats.rejected == 10 and pinned.alarm is None


def test_rmw_zenoh_gid_identifies_publishers_and_repeated_sequence_numbers() -> None:
    p = Plausibility()
    assert p.judge(1.0, (0, 0, -1), Q, 1.0, "g1", seq=5).ok
    assert p.judge(1.01, (0, 0, -1), Q, 1.01, "g1", seq=5).kind == "duplicate"
    assert p.judge(1.02, (0, 0, -1), Q, 1.02, "g1", seq=6).ok
    p.judge(1.03, (0, 0, -1), Q, 1.03, "g2", seq=1)
    assert "g1, g2" in p.alarm


def test_limits_are_validated() -> None:
    with pytest.raises(ValueError, match="max_jump"):
        Limits(max_jump=0.0)
    with pytest.raises(ValueError, match="bounds"):
        Limits(bounds_min=(0, 0, 0), bounds_max=(1, 1, 0))
    lim = Limits.from_config(load_config())
    assert lim.bounds_min == (-7.0, -4.0, -5.0) and lim.bounds_max == (7.0, 4.0, 1.0)


def test_monitor_rules_alarm_and_measured_position_outside_the_geofence_mean_land() -> None:
    cfg = load_config()
    mc = client()
    t, epoch = stream(mc, 3)
    assert stream_alarm(mc) is None and outside_fence(mc, cfg) is None
    assert mocap_abort(mc, cfg, in_air=True) is None
    for k in range(1, 45):  # the vehicle really drifts out at 1.5 m/s, to n = 6.6 m > 6 m
        assert feed(mc, t + k * 0.1, (0.15 * k, 0.0, -1.0), epoch + t + k * 0.1) is not None
    why = outside_fence(mc, cfg)
    assert why.startswith("outside the geofence") and "n = " in why and "geofence.max" in why
    assert mocap_abort(mc, cfg, in_air=False) is None  # on the ground nothing is commanded
    abort = mocap_abort(mc, cfg, in_air=True)
    assert abort.cause is Cause.GEOFENCE and abort.detail == why
    assert decide(abort, 1, cfg.safety).action is Action.LAND
    mc.plausibility.alarm = "2 publishers"
    why = stream_alarm(mc)
    abort = mocap_abort(mc, cfg, in_air=True)
    assert abort.cause is Cause.MOCAP_IMPLAUSIBLE and abort.detail == why
    assert decide(abort, 1, cfg.safety).action is Action.LAND


def test_refused_counters_reach_the_console_state_and_the_trial_record(tmp_path) -> None:
    from gcs.engine.campaign import Campaign
    from gcs.engine.records import write_trial
    from gcs.engine.state import TrialResult
    from gcs.session import Session
    from gcs.tui.widgets import MocapPanel
    from mission.config import config_to_toml
    from mission.plan import build_plan

    cfg = load_config()
    camp = Campaign(build_plan(cfg))
    camp.mocap = mc = client()
    t, epoch = stream(mc, 3)
    feed(mc, t, (0.0, 0.0, 1e300), epoch + t)
    feed(mc, t + 0.01, (0.0, 0.5, -1.0), epoch + t + 0.01)
    st = camp.state.mocap
    assert st.refused == {"bad": 1, "rejected": 1, "duplicate": 0, "late": 0}
    assert st.alarm is None

    class View:
        state = camp.state

    text = MocapPanel.describe(None, View).plain
    assert "refused" in text and "bad 1 rejected 1" in text
    s = Session.create(tmp_path, config_to_toml(cfg), name="s")
    g = camp.grid
    arrays = {"t_u": g.t_u, "t_y": g.t_y, "U": camp.U, "y_desired": g.y_desired}
    write_trial(s, TrialResult(j=0, status="ok"), arrays, None, None, [], None, [], grid=g,
                mocap_stats=mc.stats.as_dict())  # fmt: skip
    meta = Session.open(s.path).trial_info(0)["meta"]
    assert meta["mocap_counters"]["bad"] == 1 and meta["mocap_counters"]["decoded"] == 3


def test_a_latched_alarm_refuses_arming() -> None:
    from gcs.engine.campaign import Campaign
    from gcs.link.vehicle import Vehicle
    from mission.plan import build_plan

    camp = Campaign(build_plan(load_config()))
    camp.vehicle = Vehicle("udpin://127.0.0.1:14540")  # not connected: its own problem too
    camp.mocap = mc = client()
    stream(mc, 3)
    assert not any("mocap implausible" in p for p in camp._preflight_problems())
    feed(mc, 101.0, (0.0, 0.0, -1.0), 1.7e9 + 101.0, publisher="a/1")
    feed(mc, 101.01, (0.0, 0.0, -1.0), 1.7e9 + 101.01, publisher="b/2")
    assert any(p.startswith("mocap implausible: more than one publisher")
               for p in camp._preflight_problems())  # fmt: skip
