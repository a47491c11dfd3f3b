"""The campaign engine against a real `mockpx4` process: real UDP MAVLink through MAVSDK 4 and
real Zenoh mocap on loopback, each test on its own free ports. Slow (about 20-50 s each)."""

from __future__ import annotations

import asyncio
import re
import time

import numpy as np
import pytest
from fly_helpers import flying, phases, read_summary, short_overrides

pytestmark = pytest.mark.integration


@pytest.mark.timeout(150)
async def test_two_trials_reduce_the_error(tmp_path):
    async with flying(tmp_path, 2) as c:
        results = await c.run()
        # the gate's passes (the hover measurement before trial 0 is a "gate" event too)
        passes = [e.t for e in c.events.history if e.kind == "gate" and "wait_s" in e.data]
    assert [r.status for r in results] == ["ok", "ok"], [r.status for r in results]
    r0, r1 = results
    assert r0.e_pos > 0.03, "the raw stream should lag the figure-eight by several cm"
    assert r1.ratio is not None and r1.ratio <= 0.5, f"ratio at j=1: {r1.ratio}"
    summary = read_summary(c.session.path)
    assert [t["j"] for t in summary["trials"]] == [0, 1]
    assert summary["trials"][0]["ratio"] == pytest.approx(1.0)
    assert summary["trials"][1]["ratio"] == pytest.approx(r1.ratio)
    assert summary["trials"][1]["change"] == pytest.approx(r1.e_pos / r0.e_pos - 1.0)
    assert all(t["status"] == "ok" and t["update_ms"] > 0 for t in summary["trials"])
    # the campaign ended on the ground, disarmed
    assert phases(c)[-2:] == ["landed", "done"]
    assert any(e.message == "disarmed" for e in c.events.history)
    assert c.cfg.learner.initial_state_correction
    _check_gate_window_starts(c, passes)


@pytest.mark.timeout(150)
async def test_gate_holds_the_trial_until_an_offset_settles(tmp_path, zenoh_put):
    async with flying(tmp_path, 1) as c:
        await c.takeoff()
        ep = c.sim.endpoints
        pushed: list[float] = []
        gate_views = []

        def on_event(ev) -> None:
            if ev.kind == "phase" and ev.data.get("phase") == "gate" and not pushed:
                # push the vehicle off the start point as the gate opens
                zenoh_put(
                    ep.zenoh_endpoint,
                    ep.control_key,
                    {"fault": "wind_gust", "duration": 1.5, "n": 5.0, "e": 3.0},
                )
                pushed.append(time.monotonic())

        c.events.add_listener(on_event)

        async def watch() -> None:
            while True:
                if c.state.gate is not None and c.phase == "gate":
                    gate_views.append(c.state.gate)
                await asyncio.sleep(0.02)

        watcher = asyncio.create_task(watch())
        result = await c.run_trial()
        watcher.cancel()
    assert pushed, "the gate phase never started"
    assert result.status == "ok"
    worst = max(v.distance for v in gate_views)
    assert worst > c.cfg.gate.radius, f"the gust did not move the vehicle ({worst:.3f} m)"
    # the gate only passed after the offset settled: after the gust plus the dwell
    assert result.gate_wait_s >= 1.5 + c.cfg.gate.dwell - 0.1
    passed = [e for e in c.events.history if e.kind == "gate" and "wait_s" in e.data]
    started = [e for e in c.events.history if e.kind == "trial_start"]
    assert passed and started and started[0].t >= passed[0].t
    last_wait = [v for v in gate_views if v.state == "WAIT"][-1]
    assert last_wait.distance <= 2 * c.cfg.gate.radius


@pytest.mark.timeout(180)
async def test_mocap_stopped_mid_trial_lands_at_once_inside_the_fence_keeping_trials(
    tmp_path, zenoh_put
):
    """Mocap stops during trial 1: the GCS lands at once (safety.mocap_loss = "land", no Hold
    that PX4 might refuse), the vehicle is on the ground within a few seconds, inside the
    geofence, and trial 0 is kept. (PX4's landed state comes later: without vision its land
    detector waits for the position to be lost, then 8 s.)"""
    async with flying(tmp_path, 2, **{"gate.dwell": 0.5}) as c:
        ep = c.sim.endpoints
        loop = asyncio.get_running_loop()
        cut: list[float] = []
        track: list[tuple[float, tuple, str]] = []

        def on_event(ev) -> None:
            if ev.kind == "trial_start" and ev.j == 1 and not cut:

                def stop_mocap() -> None:
                    cut.append(time.monotonic())
                    zenoh_put(ep.zenoh_endpoint, ep.control_key,
                              {"fault": "mocap_dropout", "duration": 20.0})  # fmt: skip

                loop.call_later(2.0, stop_mocap)

        async def watch() -> None:
            while True:
                st = c.vehicle.status
                track.append((time.monotonic(), st.position, st.landed_state))
                await asyncio.sleep(0.05)

        c.events.add_listener(on_event)
        watcher = asyncio.create_task(watch())
        results = await c.run()
        watcher.cancel()
        ph = phases(c)
    assert cut, "trial 1 never started"
    t_cut = cut[0]
    assert len(results) == 2 and results[0].status == "ok", [r.status for r in results]
    assert results[1].status.startswith("aborted: mocap lost"), results[1].status
    after = ph[ph.index("trial") :]
    assert "land" in after and "landed" in after and "hold" not in after[after.index("land") :]
    # PX4 descends at once (its LANDING state within 2 s of the cut)...
    descending = [t for t, _, ls in track if t > t_cut and ls == "LANDING"]
    assert descending and descending[0] - t_cut < 2.0, "the landing did not start at once"
    # ...touches the ground within a few seconds (the simulated vehicle's own land detector:
    # PX4's estimate, dead-reckoning without vision, cannot show it)...
    log = (tmp_path / "mockpx4.log").read_text()
    t_fault = float(re.search(r"fault start: mocap_dropout\(\) at t=([\d.]+)", log).group(1))
    contacts = [float(x) for x in re.findall(r"t=([\d.]+) land detector: ground contact", log)]
    contact = [t for t in contacts if t > t_fault]
    assert contact and contact[0] - t_fault < 4.0, (t_fault, contacts)
    # ...and PX4's landed state follows (slower without a position: 8 s after it is lost)
    down = [t for t, _, ls in track if t > t_cut and ls == "ON_GROUND"]
    assert down and down[0] - t_cut < 25.0, "PX4 never detected the landing"
    lo, hi = np.array(c.cfg.geofence.min), np.array(c.cfg.geofence.max)
    seen = np.array([p for t, p, _ in track if t > t_cut and np.all(np.isfinite(p))])
    # PX4's estimate, on the barometer once vision is gone: its height may read below the
    # floor by the barometer's drift (BARO_CTRL 1 is the height fallback), never far off
    hi = hi + np.array([0.0, 0.0, 0.5])
    assert len(seen) and np.all(seen >= lo) and np.all(seen <= hi), "left the geofence"
    summary = read_summary(c.session.path)
    assert summary["trials"][0]["status"] == "ok" and summary["trials"][0]["e_pos"] > 0
    assert summary["trials"][1]["status"].startswith("aborted: mocap lost")
    aborts = [e for e in c.events.history if e.kind == "abort"]
    assert aborts and aborts[0].level == "warning"


@pytest.mark.timeout(60)
async def test_setpoint_series_is_refused_before_anything_connects(tmp_path):
    from gcs.engine.campaign import Campaign
    from mission.config import load_config
    from mission.plan import build_plan
    from mission.setpoints import SetpointError

    cfg = load_config(None, short_overrides())
    c = Campaign(build_plan(cfg), n_trials=1)
    bad = np.array(c.U, copy=True)
    bad[len(bad) // 2, 0] += 1.0  # a 1 m jump in the middle of the series
    # refused as a step, or (safety.max_accel) as the acceleration that jump would take
    with pytest.raises(SetpointError, match=r"step|acceleration"):
        c.plan.series(bad)


@pytest.mark.timeout(150)
async def test_land_between_trials_flies_each_trial_from_take_off_to_landing(tmp_path):
    from gcs.runner import FlyOptions, open_campaign

    opts = FlyOptions(
        sim=True, trials=2, out=str(tmp_path / "sessions"), overrides=short_overrides(),
        land_between_trials=True, sim_log=str(tmp_path / "mockpx4.log"),
    )  # fmt: skip
    async with open_campaign(opts) as c:
        await c.connect()
        results = await c.run()
    assert [r.status for r in results] == ["ok", "ok"], [r.status for r in results]
    assert results[1].ratio is not None and results[1].ratio <= 0.5, results[1].ratio
    ph = phases(c)
    # take-off, trial, landing, twice; the second trial learned from the first
    assert ph.count("takeoff") == 2 and ph.count("trial") == 2, ph
    first_landing = ph.index("landed")
    assert ph.index("trial") < first_landing < ph.index("takeoff", ph.index("takeoff") + 1), ph
    assert ph[-2:] == ["landed", "done"], ph
    disarms = [e for e in c.events.history if e.message == "disarmed"]
    assert len(disarms) >= 2, "each trial should end on the ground, disarmed"


def _check_gate_window_starts(c, passes) -> None:
    """Each trial recorded its gate window's start state (start.npz), and trial 1 flew the input
    re-solved for its start (learner.initial_state_correction, on in the default preset)."""
    from gcs.session import Session
    from mission.learning import build_learner, start_state

    grid, model, cfg = c.grid, c.plan.model, c.cfg
    s = Session.open(c.session.path)
    trials = [s.load_trial(j) for j in (0, 1)]
    for rec, t_pass in zip(trials, passes, strict=True):
        start = rec.start
        assert start is not None, f"trial {rec.j} has no start.npz"
        t, pos, t0 = start["t"], start["pos"], float(start["t_start"])
        # the dwell's mocap samples before u(0), near the commanded start point
        assert t.size >= 20 and pos.shape == (t.size, 3)
        assert t_pass - cfg.gate.dwell - 0.05 <= t[0] and t[-1] <= t_pass + 0.05 <= t0 + 0.05
        np.testing.assert_allclose(start["setpoint"], grid.start, atol=1e-12)
        # (the gate polls the newest sample at its own rate, so one between polls may be a
        # few mm outside)
        assert np.max(np.linalg.norm(pos - grid.start, axis=1)) <= cfg.gate.radius + 5e-3
        x0 = start_state(model, grid, start["setpoint"], t, pos, t_start=t0)
        np.testing.assert_allclose(start["x0"], x0, atol=1e-12)
        assert bool(start["used"])
        # its output is the measured offset from the start point (within the mocap noise)
        k, y0 = 0, []
        for b in model.blocks:
            y0.append(float((b.C @ x0[k : k + b.nx])[0]))
            k += b.nx
        offset = pos[t >= t[-1] - 0.25].mean(axis=0) - grid.start
        np.testing.assert_allclose(y0, offset[list(grid.axes)], atol=5e-3)
    # trial 1 flew the input for its start, which trial 0's learner state gives back
    ilc = build_learner(cfg, model, grid)
    ilc.load_state_dict(trials[0].learner_state)
    assert int(trials[0].learner_state["start_count"]) == 1
    U_start = ilc.input_for_start(trials[1].start["x0"])
    np.testing.assert_allclose(trials[1].U, U_start, atol=1e-6)
    assert np.max(np.abs(trials[1].U - trials[0].U_next)) > 1e-6  # not the planned input
