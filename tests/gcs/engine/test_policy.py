"""The policy table, its decisions, the recovery of every action and the campaign's stop rules,
in milliseconds: a fake flight and a fake clock (`policy_fakes`), no vehicle, no real time."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import numpy as np
import pytest
from policy_fakes import FakeClock, FakeFlight

from gcs.engine.flight.mode_watch import ModeWatch
from gcs.engine.safety import recovery, takeover
from gcs.engine.safety.policy import (
    RULES,
    Abort,
    Action,
    Cause,
    Decision,
    Next,
    after_trial,
    decide,
    may_take_off,
    safety_table,
)
from gcs.engine.state import TrialResult
from mission.config import load_config

REPO = Path(__file__).resolve().parents[3]
SAFETY = load_config().safety

# cause -> (action, retried by the table, commands of its recovery, flown again after it)
EXPECTED = {
    Cause.MOCAP: (Action.LAND, True, ["stop_stream", "land"], False),
    Cause.MOCAP_IMPLAUSIBLE: (Action.LAND, False, ["stop_stream", "land"], False),
    Cause.GEOFENCE: (Action.LAND, False, ["stop_stream", "land"], False),
    Cause.POSITION: (Action.LAND, False, ["stop_stream", "land"], False),
    Cause.ESTIMATE: (Action.LAND, False, ["stop_stream", "land"], False),
    Cause.LINK: (Action.WAIT_LINK, True, ["stop_stream", "release", "refresh_mode"], True),
    Cause.PILOT: (Action.HAND_OVER, False, ["stop_stream", "release"], False),
    Cause.MODE_UNCONFIRMED: (Action.LAND, False, ["stop_stream", "land"], False),
    Cause.DEVIATION: (Action.RETURN, True, ["hold_here", "goto"], True),
    Cause.SETPOINT: (Action.RETURN, False, ["hold_here", "goto"], False),
    Cause.GATE: (Action.RETURN, False, ["hold_here", "goto"], False),
    Cause.COVERAGE: (Action.RETURN, True, ["hold_here", "goto"], True),
    Cause.COMMAND: (Action.LAND, False, ["stop_stream", "land"], False),
    Cause.TERMINATED: (Action.TERMINATED, False, ["stop_stream", "release"], False),
    Cause.INTERRUPTED: (Action.STOP, False, [], False),
    Cause.OPERATOR: (Action.STOP, False, [], False),
}


def run(coro):
    return asyncio.run(coro)


def recovered_after(cause: Cause, flight: FakeFlight, attempts: int = 1, stopping=False):
    """Decide, recover, and whether the trial is flown again (as the campaign does)."""
    decision = decide(Abort(cause, f"{cause} happened"), attempts, flight.cfg.safety, stopping)
    run(recovery.recover(flight, decision))
    return decision, decision.retry and flight.recovered()


def test_every_cause_has_a_rule_and_an_expectation() -> None:
    assert set(RULES) == set(Cause) == set(EXPECTED)
    assert len(Cause) == 16
    assert set(recovery.RECOVERIES) == set(Action)


@pytest.mark.parametrize("cause", list(Cause), ids=str)
def test_decision_recovery_and_retry_of_each_cause(cause: Cause) -> None:
    action, retried, calls, again = EXPECTED[cause]
    flight = FakeFlight(FakeClock())
    decision, flown_again = recovered_after(cause, flight)
    assert decision.action is action
    assert decision.retry is retried
    assert flight.calls == calls
    assert flown_again is again
    # retries run out: the attempt after the last allowed one is never flown again
    last = decide(Abort(cause, "x"), SAFETY.max_retries + 1, SAFETY)
    assert last.retry is False and last.action is action
    assert decide(Abort(cause, "x"), SAFETY.max_retries, SAFETY).retry is retried
    # a stop request: nothing is flown again, whatever the cause
    assert decide(Abort(cause, "x"), 1, SAFETY, stopping=True).retry is False


def test_detail_is_for_people_only() -> None:
    a = Abort(Cause.MOCAP, "deviation 3 m, link lost, vehicle left offboard")
    assert decide(a, 1, SAFETY).action is Action.LAND  # the words do not matter
    assert str(a) == a.detail


@pytest.mark.parametrize(
    ("later", "earlier", "wins"),
    [
        (Cause.PILOT, Cause.DEVIATION, Cause.PILOT),
        (Cause.DEVIATION, Cause.PILOT, Cause.PILOT),
        (Cause.MODE_UNCONFIRMED, Cause.LINK, Cause.MODE_UNCONFIRMED),
        (Cause.MOCAP, Cause.INTERRUPTED, Cause.MOCAP),
        (Cause.GATE, Cause.DEVIATION, Cause.GATE),  # equal precedence: the later one
    ],
)
def test_precedence_of_two_aborts(later, earlier, wins) -> None:
    got = Abort(later, "later").over(Abort(earlier, "earlier"))
    assert got.cause is wins
    if wins is later:  # the detail says what had stopped the trial before
        assert got.detail == "later; the trial had stopped: earlier"
    else:  # the earlier abort stands as it was
        assert got == Abort(earlier, "earlier")
    assert Abort(later, "x").over(None) == Abort(later, "x")


# ---------------------------------------------------------------------- mocap: the Hold variant
def test_mocap_hold_variant_flies_again_when_mocap_returns() -> None:
    clock = FakeClock()
    flight = FakeFlight(clock, **{"safety.mocap_loss": "hold", "safety.mocap_recover_s": 3.0})
    flight.mocap_back_at = clock.t + 1.0
    decision, again = recovered_after(Cause.MOCAP, flight)
    assert decision.action is Action.HOLD_THEN_LAND
    assert flight.calls == ["stop_stream", "hold"] and again
    assert ("mocap", "mocap recovered") in flight.events.emitted
    assert 1.0 <= clock.t - 1000.0 < 1.1


def test_mocap_hold_variant_lands_after_the_recovery_time() -> None:
    clock = FakeClock()
    flight = FakeFlight(clock, **{"safety.mocap_loss": "hold", "safety.mocap_recover_s": 3.0})
    flight.mocap_back_at = None
    _, again = recovered_after(Cause.MOCAP, flight)
    assert flight.calls == ["stop_stream", "hold", "stop_stream", "land"] and not again
    assert 3.0 <= clock.t - 1000.0 < 3.2
    assert "mocap did not recover: landing" in flight.warnings


def test_without_a_global_position_the_hold_variant_lands_at_once() -> None:
    """PX4's Hold needs a global position (mode_requirements.cpp): without an EKF origin the
    GCS never asks for it, it lands."""
    clock = FakeClock()
    flight = FakeFlight(clock, **{"safety.mocap_loss": "hold"})
    flight.has_global_position = False
    flight.mocap_back_at = clock.t + 1.0  # would have come back: Hold is not even tried
    _, again = recovered_after(Cause.MOCAP, flight)
    assert flight.calls == ["stop_stream", "stop_stream", "land"] and not again
    assert any("no global position" in w for w in flight.warnings)
    assert clock.t == 1000.0


def test_a_refused_hold_is_shown_and_the_vehicle_lands() -> None:
    flight = FakeFlight(FakeClock(), **{"safety.mocap_loss": "hold"})
    flight.hold_error = "hold refused: COMMAND_DENIED (autopilot: no position)"
    flight.mocap_back_at = None
    recovered_after(Cause.MOCAP, flight)
    assert "land" in flight.calls
    assert any("COMMAND_DENIED (autopilot: no position)" in w for w in flight.warnings)


# ---------------------------------------------------------------------- the link
def test_link_wait_gives_up_after_the_return_time_and_commands_nothing() -> None:
    clock = FakeClock()
    flight = FakeFlight(clock)
    flight.link_back_at = None
    _, again = recovered_after(Cause.LINK, flight)
    assert "land" not in flight.calls and not again
    wait_s = flight.cfg.safety.link_wait_s
    assert wait_s == 30.0 and wait_s <= clock.t - 1000.0 < wait_s + 0.2
    assert flight.phase == "link-lost"


def test_link_back_but_not_in_the_air_ends_landed() -> None:
    clock = FakeClock()
    flight = FakeFlight(clock)
    flight.link_back_at = clock.t + 4.0
    flight.vehicle.status.in_air = False  # PX4's failsafe landed it meanwhile
    _, again = recovered_after(Cause.LINK, flight)
    assert flight.calls[-1] == "land" and not again
    assert clock.t - 1000.0 >= 4.0 + recovery.LINK_SETTLE_S


def test_link_back_with_px4_landing_is_not_flown_again() -> None:
    """PX4's failsafe chose Land while the link was down (no Hold without a global position):
    the GCS lands too, it does not take the vehicle back into offboard."""
    clock = FakeClock()
    flight = FakeFlight(clock)
    flight.link_back_at = clock.t + 1.0
    flight.vehicle.status.flight_mode = "LAND"
    decision, again = recovered_after(Cause.LINK, flight)
    assert decision.retry and not again
    assert flight.calls[-1] == "land"


def test_link_back_after_the_last_retry_lands() -> None:
    flight = FakeFlight(FakeClock())
    _, again = recovered_after(Cause.LINK, flight, attempts=SAFETY.max_retries + 1)
    assert flight.calls[-1] == "land" and not again


# ---------------------------------------------------------------------- return, land, hand-over
def test_return_that_fails_lands_unless_the_link_or_a_pilot_stopped_it() -> None:
    flight = FakeFlight(FakeClock())
    flight.goto_abort = Abort(Cause.MOCAP, "mocap lost")
    recovered_after(Cause.DEVIATION, flight)
    assert flight.calls == ["hold_here", "goto", "land"]
    for cause in (Cause.LINK, Cause.PILOT):
        flight = FakeFlight(FakeClock())
        flight.goto_abort = Abort(cause, "x")
        recovered_after(Cause.DEVIATION, flight)
        assert flight.calls == ["hold_here", "goto"]


def test_return_without_a_stream_commands_nothing() -> None:
    flight = FakeFlight(FakeClock())
    flight.streaming = False
    recovered_after(Cause.GATE, flight)
    assert flight.calls == []


def test_a_failed_landing_is_reported() -> None:
    flight = FakeFlight(FakeClock())
    flight.land_error = "land refused: COMMAND_DENIED"
    recovered_after(Cause.GEOFENCE, flight)
    assert any("landing failed: land refused" in w for w in flight.warnings)


def test_mode_doubt_is_cleared_once_landed_and_the_pilot_gets_the_vehicle() -> None:
    flight = FakeFlight(FakeClock())
    flight.mode_doubt = Abort(Cause.MODE_UNCONFIRMED, "x")
    recovered_after(Cause.MODE_UNCONFIRMED, flight)
    assert flight.mode_doubt is None
    flight = FakeFlight(FakeClock())
    recovered_after(Cause.PILOT, flight)
    assert flight.pilot_control and flight.phase == "pilot" and "land" not in flight.calls


# ---------------------------------------------------------------------- the stop rules
def result(ok: bool) -> TrialResult:
    return TrialResult(j=0, status="ok" if ok else "aborted: x")


def decision(action: Action, retry: bool) -> Decision:
    return Decision(Abort(Cause.OPERATOR, "x"), action, retry)


@pytest.mark.parametrize(
    ("ok", "dec", "phase", "in_air", "expect"),
    [
        (True, None, "hover", True, Next.TRIAL),
        (False, decision(Action.RETURN, True), "hold", True, Next.RETRY),
        (False, decision(Action.RETURN, False), "hover", True, Next.TRIAL),
        (False, decision(Action.RETURN, False), "hover", False, Next.STOP),
        (False, decision(Action.LAND, False), "hover", True, Next.STOP),
        (False, decision(Action.WAIT_LINK, False), "hover", True, Next.STOP),
        (False, decision(Action.HAND_OVER, False), "pilot", True, Next.STOP),
        (False, decision(Action.STOP, False), "hold", True, Next.STOP),
        (False, decision(Action.STOP, False), "landed", False, Next.STOP),
    ],
)
def test_after_trial(ok, dec, phase, in_air, expect) -> None:
    assert after_trial(result(ok), dec, phase, in_air) is expect


def test_may_take_off() -> None:
    assert may_take_off("hover", False, False)
    assert not may_take_off("hover", True, False)  # a pilot has it
    assert not may_take_off("killed", False, True)
    assert not may_take_off("link-lost", False, True)
    assert not may_take_off("landed", False, False)  # a failsafe landed it
    assert may_take_off("landed", False, True)  # every trial is a full mission


# ---------------------------------------------------------------------- the README agrees
def test_the_readme_safety_table_is_the_policy_table() -> None:
    readme = (REPO / "README.md").read_text()
    m = re.search(r"<!-- safety-table -->\n(.*?)\n<!-- /safety-table -->", readme, re.S)
    assert m, "README.md has no <!-- safety-table --> section"
    assert m.group(1).strip() == safety_table()
    for rule in RULES.values():
        assert rule.when in m.group(1)


# ---------------------------------------------------------------------- the mode watch
OFFBOARD, POSCTL = 6 << 16, 3 << 16


class FakeLock:
    def __init__(self):
        self.beats: list[tuple[float, int]] = []

    def recent_beats(self):
        return list(self.beats)


class WatchedFlight(FakeFlight):
    """A flight whose heartbeats and PX4 target the test scripts."""

    def __init__(self, clock):
        super().__init__(clock)
        self.vehicle.sender_lock = FakeLock()
        self.pump = type("P", (), {"sent": []})()
        self.aborts: list[Abort] = []
        self.left: list[str] = []

    def abort(self, abort: Abort) -> None:
        self.aborts.append(abort)

    def left_offboard(self, mode: str) -> None:
        self.left.append(mode)
        self.pilot_control = True


def watch(clock: FakeClock, flight: WatchedFlight, target_follows: bool, mode_after: int):
    """Heartbeats report POSCTL every 0.5 s from now; PX4's target is (or is not) the last
    setpoint sent; after 1.5 s the heartbeats say `mode_after`."""
    t0 = clock.t
    lock = flight.vehicle.sender_lock
    lock.beats = [(t0 - 1.0, OFFBOARD), (t0, POSCTL)]  # the heartbeat that reported POSCTL
    st = flight.vehicle.status
    st.flight_mode = "POSCTL"
    st.target = np.zeros(3) if target_follows else np.array([0.5, 0.0, -1.0])

    def world(now: float) -> None:
        if not lock.beats or now - lock.beats[-1][0] >= 0.5:
            lock.beats.append((now, POSCTL if now - t0 < 1.5 else mode_after))
        flight.pump.sent = [(now, np.zeros(3))]
        st.t_target = now

    clock.hooks.append(world)
    landed: list[Abort] = []

    async def land_now(abort: Abort) -> None:
        landed.append(abort)

    w = ModeWatch(flight, land_now)

    async def go():
        w.on_mode("POSCTL")
        await w._task

    run(go())
    return w, landed


def test_a_confirmed_takeover_hands_over() -> None:
    clock = FakeClock()
    flight = WatchedFlight(clock)
    _, landed = watch(clock, flight, target_follows=False, mode_after=POSCTL)
    assert flight.left == ["POSCTL"]  # believed: the pilot has it
    assert flight.pilot_control and not landed
    assert clock.t - 1000.0 < takeover.DOUBT_LAND_S


def test_heartbeats_the_target_contradicts_land_after_the_doubt_time() -> None:
    clock = FakeClock()
    flight = WatchedFlight(clock)
    _, landed = watch(clock, flight, target_follows=True, mode_after=POSCTL)
    assert not flight.left and len(landed) == 1
    assert landed[0].cause is Cause.MODE_UNCONFIRMED and flight.mode_doubt == landed[0]
    assert flight.aborts == landed
    assert takeover.DOUBT_LAND_S <= clock.t - 1000.0 < takeover.DOUBT_LAND_S + 0.2


def test_an_odd_heartbeat_is_not_a_mode_change() -> None:
    clock = FakeClock()
    flight = WatchedFlight(clock)
    _, landed = watch(clock, flight, target_follows=True, mode_after=OFFBOARD)
    assert not flight.left and not landed and flight.mode_doubt is None
    assert any("not confirmed" in w for w in flight.warnings)


def test_settle_turns_an_abort_during_a_takeover_into_the_hand_over() -> None:
    flight = WatchedFlight(FakeClock())
    w = ModeWatch(flight, lambda abort: None)
    flight.pilot_control = True
    flight.vehicle.status.flight_mode = "POSCTL"
    got = run(w.settle(Abort(Cause.DEVIATION, "deviation 0.6 m")))
    assert got.cause is Cause.PILOT and "deviation 0.6 m" in got.detail


# ---------------------------------------------------------------------- the coverage retry
def test_a_trial_mocap_did_not_cover_is_a_coverage_abort_that_is_flown_again() -> None:
    from types import SimpleNamespace

    from gcs.engine.learn import Learned, learn_from
    from gcs.engine.trial import TrialInput, TrialRun
    from mission.plan import build_plan

    plan = build_plan(load_config())
    grid = plan.grid
    t_end = float(grid.t_y[-1])
    t = np.arange(0.0, t_end + 0.1, 0.01)  # 100 Hz over the whole trial and past it: covered
    pos = np.tile(np.asarray(grid.start, dtype=float), (len(t), 1))

    def flown(t_rec):
        run = TrialRun(TrialInput(0, plan.U0, plan.series0), plan.U0, plan.series0)
        run.trace = SimpleNamespace(t=t_rec, pos=pos[: len(t_rec)])
        run.prog = SimpleNamespace(t0=0.0, sent_t=list(t_rec))
        return run

    learner = plan.new_learner()
    got = run(learn_from(flown(t), plan, learner, [], plan.series0))
    assert isinstance(got, Learned) and got.result.ok and got.U_next.shape == plan.U0.shape
    half = t[t < t_end / 2]  # mocap stopped half way
    abort = run(learn_from(flown(half), plan, plan.new_learner(), [], plan.series0))
    assert abort.cause is Cause.COVERAGE and "did not cover" in abort.detail
    d = decide(abort, 1, SAFETY)
    assert d.action is Action.RETURN and d.retry
