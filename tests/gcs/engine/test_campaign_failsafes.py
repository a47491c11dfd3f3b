"""Failsafes of a campaign against a real `mockpx4` process (real UDP MAVLink through MAVSDK 4,
real Zenoh mocap): the MAVLink link lost mid-trial, and a pilot taking the vehicle out of
offboard mid-trial (confirmed by its heartbeats and by PX4's position target, no longer the
GCS's setpoint). Slow (about 30-40 s each)."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from fly_helpers import flying, mock_mavlink_port, phases, read_summary, send_set_mode

pytestmark = pytest.mark.integration

MAIN_POSCTL = 3  # PX4 main mode "Position" (px4_custom_mode.h)


def _after(campaign, kind: str, t0: float):
    return [e for e in campaign.events.history if e.kind == kind and e.t >= t0]


@pytest.mark.timeout(240)
async def test_telemetry_outage_in_trial_1_is_flown_again_and_every_trial_learned(
    tmp_path, zenoh_put
):
    """A 1.5 s telemetry outage during trial 1: the GCS stops commanding, PX4's offboard-loss
    failsafe holds (COM_OBL_RC_ACT = Hold, the EKF origin set by the GCS), the link returns,
    trial 1 is flown again, and the campaign of 2 ends with 2 learned trials."""
    outage_s = 1.5
    async with flying(tmp_path, 2, **{"gate.dwell": 0.5}) as c:
        ep = c.sim.endpoints
        loop = asyncio.get_running_loop()
        cut: list[float] = []

        def cut_link() -> None:
            cut.append(time.monotonic())
            zenoh_put(
                ep.zenoh_endpoint, ep.control_key, {"fault": "mavlink_outage", "duration": outage_s}
            )

        def on_event(ev) -> None:
            if ev.kind == "trial_start" and ev.j == 1 and not cut:
                loop.call_later(2.0, cut_link)

        c.events.add_listener(on_event)
        results = await c.run()
        learned = c.all_learned
    status = c.vehicle.status  # after the campaign's shutdown: landed and disarmed
    ph = phases(c)
    modes = [(e.t, e.data.get("mode")) for e in c.events.history if e.kind == "vehicle"]
    assert cut, "trial 1 never started"
    t_cut = cut[0]
    rows = [(r.j, r.status) for r in results]
    assert [j for j, _ in rows] == [0, 1, 1], rows
    assert rows[1][1].startswith("aborted: link lost") and rows[1][1].endswith("(flown again)")
    assert [s for _, s in rows[:1] + rows[2:]] == ["ok", "ok"], rows
    assert learned, "all_learned (gcs fly's exit 0) should hold"
    aborts = _after(c, "abort", t_cut)
    assert aborts and aborts[0].t - t_cut < 3.0, "the trial was not aborted promptly"
    assert "link-lost" in ph[ph.index("trial") :], ph
    # PX4's failsafe acted on its own during the outage (offboard loss -> Hold), seen once
    # telemetry returned; the GCS took offboard back only after the link was restored
    restored = [e for e in _after(c, "link", t_cut) if "restored" in e.message]
    assert restored, "no 'link restored' event"
    left = [m for t, m in modes if t > t_cut and m is not None and m != "OFFBOARD"]
    assert left and left[0] == "HOLD", modes
    again = [e for e in _after(c, "vehicle", t_cut) if e.message.startswith("offboard control")]
    assert again and again[0].t > restored[0].t
    assert ph[-2:] == ["landed", "done"], ph
    assert not status.armed
    # on disk: 2 learned trials, and every attempt in the final table
    summary = read_summary(c.session.path)
    assert [t["status"] for t in summary["trials"]] == ["ok", "ok"]
    final = [(t["j"], t["status"].split(":")[0]) for t in summary["final"]["trials"]]
    assert final == [(0, "ok"), (1, "aborted"), (1, "ok")], final
    assert [p.name for p in c.session.interrupted()] == ["interrupted_001"]


@pytest.mark.timeout(150)
async def test_pilot_takeover_aborts_and_the_gcs_does_not_fight(tmp_path):
    # a safety pilot's RC link: PX4 allows Position mode only with manual control
    async with flying(tmp_path, 2, **{"sim.rc": True}) as c:
        port = mock_mavlink_port(tmp_path / "mockpx4.log")
        loop = asyncio.get_running_loop()
        taken: list[float] = []

        def take_over() -> None:
            taken.append(time.monotonic())
            send_set_mode(port, MAIN_POSCTL)

        def on_event(ev) -> None:
            if ev.kind == "trial_start" and not taken:
                loop.call_later(2.0, take_over)

        c.events.add_listener(on_event)
        results = await c.run()
        # PX4's position target (POSITION_TARGET_LOCAL_NED) is the pilot's, not the stream's
        st = c.vehicle.status
        target_age = time.monotonic() - st.t_target
        sent = np.array([p for _, p in c.flight.pump.sent]).reshape(-1, 3)
        off_stream = float(np.min(np.linalg.norm(sent - np.array(st.target), axis=1)))
        # the pilot flies on: for a while the GCS neither streams nor changes the mode, but
        # keeps forwarding mocap (the pilot's position mode needs it indoors)
        watch = []
        forwarded = c.vehicle.forwarded
        for _ in range(30):
            st = c.vehicle.status
            watch.append((st.flight_mode, st.armed, st.in_air, not c.flight.streaming, c.phase))
            await asyncio.sleep(0.1)
        forwarded = c.vehicle.forwarded - forwarded
        state = c.state
    assert taken, "the trial never started"
    t0 = taken[0]
    assert len(results) == 1, [r.status for r in results]
    assert results[0].status.startswith("aborted: vehicle left offboard (mode POSCTL)")
    aborts = _after(c, "abort", t0)
    assert aborts and aborts[0].t - t0 < 3.0, "the trial was not aborted promptly"
    assert state.pilot_control and c.phase == "pilot"
    assert target_age < 0.5 and off_stream > 1e-3, (target_age, off_stream)
    assert all(w == ("POSCTL", True, True, True, "pilot") for w in watch), watch
    assert forwarded > 30 * 0.1 * c.cfg.safety.min_mocap_rate * 0.5, forwarded
    # never fought back: no offboard switch, no hold, no landing after the takeover
    entries = [e for e in _after(c, "vehicle", t0) if e.message.startswith("offboard control")]
    assert not entries, entries
    assert not [p for p in phases(c)[phases(c).index("pilot") :] if p in ("land", "hold")]
    # the run stopped: the operator decides what happens next
    failsafe = [e for e in _after(c, "failsafe", t0) if "left offboard" in e.message]
    assert failsafe and failsafe[0].level == "warning"
