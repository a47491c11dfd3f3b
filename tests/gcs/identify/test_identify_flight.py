"""The flight of `gcs identify` on the engine's public flight API, against a fake vehicle and
mocap on a fake clock (fast): the gate, the recording, the aborts and what is kept."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

import gcs.identify.fly as gif
from gcs import identify as gid
from gcs.engine.events import EventBus
from gcs.engine.safety.policy import Abort, Cause
from mission.config import load_config

START = np.array([0.0, 0.0, -1.5])


class FakeClock:
    """Monotonic time [s] that moves only when something sleeps on it."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.t += max(float(seconds), 1e-6)
        await asyncio.sleep(0)


@dataclass
class Sample:
    t: float
    pos: np.ndarray


class Recorder:
    def __init__(self, mocap: FakeMocap):
        self.mocap, self.samples = mocap, []

    def stop(self):
        self.mocap.recorders.remove(self)
        t = np.array([s.t for s in self.samples], float)
        pos = np.array([s.pos for s in self.samples], float).reshape(-1, 3)
        return argparse.Namespace(t=t, pos=pos)


class FakeMocap:
    """Sees the vehicle at `pos`; `see(t, pos)` publishes a sample to every recorder."""

    def __init__(self, clock: FakeClock, pos: np.ndarray):
        self.recorders: list[Recorder] = []
        self.latest = Sample(clock.now(), np.asarray(pos, float))

    def see(self, t: float, pos: np.ndarray) -> None:
        self.latest = Sample(t, np.asarray(pos, float))
        for rec in self.recorders:
            rec.samples.append(self.latest)

    def record(self) -> Recorder:
        rec = Recorder(self)
        self.recorders.append(rec)
        return rec


@dataclass
class FakeFlight:
    """What identify uses of `gcs.engine.flight.Flight`. The vehicle tracks every setpoint
    after `lag` samples, off by `offset(k, j)` (3,) [m] at sample j of experiment k; mocap
    sees it four times per setpoint; `problem_at` = (k, j, abort) raises a watch problem."""

    cfg: object
    clock: FakeClock = field(default_factory=FakeClock)
    events: EventBus = field(default_factory=EventBus)
    start: np.ndarray = field(default_factory=lambda: START.copy())
    lag: int = 3
    offset: object = None
    problem_at: tuple | None = None
    trial_j: int | None = None
    phase: str = "hover"
    programs: list = field(default_factory=list)
    _problem: Abort | None = None

    def __post_init__(self):
        self.vehicle = argparse.Namespace(
            status=argparse.Namespace(velocity=np.zeros(3), flight_mode="OFFBOARD")
        )
        self.mocap = FakeMocap(self.clock, self.start)

    def set_phase(self, phase: str, message: str = "") -> None:
        self.phase = phase

    def problem(self) -> Abort | None:
        return self._problem

    async def run_program(self, prog) -> Abort | None:
        k = len(self.programs)
        self.programs.append(prog)
        period = 1.0 / self.cfg.trajectory.stream_rate
        for j in range(len(prog.pos)):
            now = self.clock.now()
            if j == 0:
                prog.t0 = now
            prog.sent_t.append(now)
            prog.sent_pos.append(np.asarray(prog.pos[j], float))
            if self.problem_at is not None and self.problem_at[:2] == (k, j):
                self._problem = self.problem_at[2]
            for q in range(4):
                pos = prog.pos[max(j - self.lag, 0)]
                if self.offset is not None:
                    pos = pos + self.offset(k, j)
                self.mocap.see(now + q * period / 4, pos)
            if (abort := prog.monitor(j, now)) is not None:
                return abort
            await self.clock.sleep(period)
        return None


@dataclass
class FakeCampaign:
    flight: FakeFlight
    connected: bool = False
    took_off: bool = False

    @property
    def cfg(self):
        return self.flight.cfg

    @property
    def events(self) -> EventBus:
        return self.flight.events

    async def connect(self) -> None:
        self.connected = True

    async def takeoff(self) -> None:
        self.took_off = True

    def request_stop(self) -> None:
        self.flight._problem = Abort(Cause.INTERRUPTED, "interrupted")


def _args(**kw) -> argparse.Namespace:
    base = dict(amplitude=0.5, hold=1.0, repeats=1, doublet=False, ramp=1.0)
    return argparse.Namespace(**{**base, **kw})


def _plan(cfg, axes: str = "ne"):
    return gid.plan_experiments(cfg, START, axes, _args())


async def test_every_experiment_is_recorded_from_its_first_setpoint(capsys) -> None:
    cfg = load_config(None, {"trajectory.feedforward": "none"})
    flight = FakeFlight(cfg)
    plan = _plan(cfg)
    out = await gid.fly_experiments(FakeCampaign(flight), plan)
    assert [e.axis for e in out] == [0, 1]
    for ex, (axis, series), prog in zip(out, plan, flight.programs, strict=True):
        assert ex.t[0] >= 0.0 and np.all(np.diff(ex.t) > 0)
        assert ex.t[-1] <= prog.sent_t[-1] - prog.sent_t[0]
        assert ex.u.shape == ex.y.shape == (ex.t.size, 3)
        assert np.ptp(ex.u[:, axis]) == pytest.approx(0.5)
        np.testing.assert_allclose(ex.u[0], START)
        assert len(prog.sent_t) == len(series.pos)
    assert [e.message for e in flight.events.history if e.kind == "identify"] == [
        "experiment 0: N step",
        "experiment 1: E step",
    ]
    assert flight.trial_j == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("identify: experiment 0 (N): ") and "setpoints" in lines[0]


async def test_a_deviation_from_the_setpoint_aborts_and_keeps_what_was_flown() -> None:
    cfg = load_config(None, {"trajectory.feedforward": "none"})
    limit = 0.5 + cfg.safety.max_deviation  # the step's span plus safety.max_deviation
    off = np.array([0.0, limit + 0.1, 0.0])
    flight = FakeFlight(cfg, offset=lambda k, j: off if k == 1 and j > 80 else np.zeros(3))
    out: list = []
    with pytest.raises(gid.IdentifyError) as err:
        await gid.fly_experiments(FakeCampaign(flight), _plan(cfg), out)
    msg = str(err.value)
    assert msg.startswith("experiment 1 (E) aborted: deviation ")
    assert f"m from the setpoint > {limit:.2f} m" in msg
    assert [e.axis for e in out] == [0]
    assert not flight.mocap.recorders  # the recording stopped with the abort


async def test_the_watch_and_the_gate_stop_an_experiment() -> None:
    cfg = load_config(None, {"trajectory.feedforward": "none"})
    stop = Abort(Cause.INTERRUPTED, "interrupted")
    flight = FakeFlight(cfg, problem_at=(0, 10, stop))
    with pytest.raises(gid.IdentifyError, match=r"^experiment 0 \(N\) aborted: interrupted$"):
        await gid.fly_experiments(FakeCampaign(flight), _plan(cfg))
    # far from the start point: the gate times out before anything is sent
    flight = FakeFlight(cfg)
    flight.mocap.latest = Sample(flight.clock.now(), START + np.array([0.5, 0.0, 0.0]))
    with pytest.raises(gid.IdentifyError, match=r"^experiment 0 \(N\): gate timeout after "):
        await gid.fly_experiments(FakeCampaign(flight), _plan(cfg))
    assert flight.programs == []


def test_identify_flight_keeps_the_experiments_of_an_aborted_flight(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    """`gcs identify` without --from, the campaign faked where `open_campaign` yields it."""
    campaigns: list[FakeCampaign] = []

    @contextlib.asynccontextmanager
    async def fake_open(options, plan):
        assert options.record is False and options.trials == 1 and options.sim
        off = np.array([0.0, 0.0, -3.0])
        flight = FakeFlight(plan.cfg, offset=lambda k, j: off if k == 1 and j > 80 else 0 * off)
        campaigns.append(FakeCampaign(flight))
        yield campaigns[-1]

    monkeypatch.setattr(gif, "open_campaign", fake_open)
    record = tmp_path / "rec"
    argv = ["--sim", "--axes", "nd", "--hold", "1", "--record", str(record)]
    argv += ["--set", 'trajectory.feedforward="none"', "--out", str(tmp_path / "m.toml")]
    parser = argparse.ArgumentParser(prog="gcs")
    gid.add_identify_parser(parser.add_subparsers(dest="command"))
    assert gid.run_identify(parser.parse_args(["identify", *argv])) == 2
    assert campaigns[0].connected and campaigns[0].took_off
    err = capsys.readouterr().err
    assert "gcs identify: error: experiment 1 (D) aborted: deviation" in err
    assert f"1 of 2 experiments kept in {record}" in err
    kept = gid.load_source(record)
    assert [e.axis for e in kept] == [0]
    assert gid.recorded_mode(record) == "none"
    assert not (tmp_path / "m.toml").exists()
