"""The campaign: one learning campaign of trials on one vehicle, for every view. Orchestration
only: connect, preflight, take-off, the trials and their retries, the commands, shutdown.

Who does what: `mission.plan.Plan` is what is flown (built once, by the caller);
`gcs.engine.flight.Flight` the vehicle, its phase and the one setpoint stream;
`gcs.engine.trial.Trial` one trial, data in, data out; `gcs.engine.learn` the learning step;
`gcs.engine.safety.policy` what to do about an `Abort`, `gcs.engine.safety.recovery` doing it;
`gcs.engine.logbook` the trials on disk.

`gcs fly` and the TUI are views over it: async commands (`connect`, `preflight`, `takeoff`,
`run_trial`, `run`, `hold`, `land`, `kill`, `pause`, `shutdown`), an observable snapshot
(`state`) and an event stream (`events`). Nothing may block the event loop while flying: a
stalled pump or stalled mocap forwarding trips PX4's failsafes.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import replace
from typing import Any

import numpy as np

from gcs.engine import preflight as pf
from gcs.engine import results as rs
from gcs.engine import snapshot
from gcs.engine.clock import MONOTONIC, Clock
from gcs.engine.errors import CampaignError, PreflightError
from gcs.engine.events import EventBus
from gcs.engine.flight.flight import Flight
from gcs.engine.flight.mode_watch import ModeWatch
from gcs.engine.hover import fit_to_hover
from gcs.engine.learn import learn_from, with_learner_params
from gcs.engine.logbook import Logbook
from gcs.engine.safety.policy import Abort, Cause, Decision, Next, after_trial, decide, may_take_off
from gcs.engine.safety.recovery import recover
from gcs.engine.state import CampaignState, GateView, TrialResult
from gcs.engine.trial import Trial, TrialInput, TrialRun
from gcs.link.vehicle import Vehicle, VehicleError
from gcs.px4.version import read_version

__all__ = ["Campaign", "CampaignError", "PreflightError", "final_table", "result_line"]

final_table, result_line = rs.final_table, rs.result_line


class Campaign:
    """One learning campaign.

    Args:
        plan: the checked `mission.plan.Plan` (this campaign owns its learner).
        session: a `gcs.session.Session` (created or opened by the caller); None records
            nothing (for tools that only fly).
        n_trials: total number of trials of the campaign (a resumed campaign flies the rest).
        land_between_trials: fly each trial as a full take-off-to-landing mission.
        clock: the engine's clock (`gcs.engine.clock`).
    """

    def __init__(
        self,
        plan,
        *,
        session=None,
        n_trials: int = 3,
        land_between_trials: bool = False,
        clock: Clock = MONOTONIC,
    ):
        if n_trials < 1:
            raise ValueError(f"n_trials: must be >= 1, got {n_trials}")
        self.plan = plan
        self.n_trials = int(n_trials)
        self.land_between_trials = bool(land_between_trials)
        self.clock = clock
        self.events = EventBus()
        self.ilc = plan.learner
        self.vehicle_limits = None  # mission.limits.VehicleLimits once read from the autopilot
        self.U, self.series = np.asarray(plan.U0, dtype=float), plan.series0
        self.flight = Flight(plan, self.events, clock)
        self.log = Logbook(session, plan.grid, self.events, self.flight.warn)
        U_next = self.log.restore(self.ilc)  # a resumed campaign: SessionError if inconsistent
        if U_next is not None:
            self.U, self.series = U_next, plan.series(U_next)
        self.flight.trial_j = self.next_j
        self.modes = ModeWatch(self.flight, self._recover_idle)
        self.sim = None  # the embedded simulator (gcs.simproc.SimProcess) when flying --sim
        self.gate_fit = None  # mission.hover.GateFit, measured before the first trial
        self.on_landed: list = []  # async hooks(campaign) run at shutdown once landed (PX4 logs)
        self.last_gate_log: list[tuple] = []
        self.vehicle: Vehicle | None = None
        self.mocap = None
        self.paused = False
        self.busy: str | None = None
        self._gate_view: GateView | None = None
        self._lock = asyncio.Lock()
        self._attempts: dict[int, int] = {}  # j -> attempts flown
        self._decisions: dict[int, Decision] = {}  # j -> the decision about its last abort
        self._recording = None  # gcs.mocap.client.MocapRecorder of the running trial
        self._current_path: np.ndarray = np.zeros((0, 3))
        self._previous_path: np.ndarray = np.zeros((0, 3))
        self.events.add_listener(self.log.append_event)

    @property
    def cfg(self):
        return self.plan.cfg

    @property
    def grid(self):
        return self.plan.grid

    @property
    def phase(self) -> str:
        return self.flight.phase

    @property
    def pilot_control(self) -> bool:
        return self.flight.pilot_control

    @property
    def session(self):
        """The `gcs.session.Session` the trials are kept in (None: nothing recorded)."""
        return self.log.session

    @session.setter
    def session(self, session) -> None:
        self.log.session = session

    @property
    def results(self) -> list[TrialResult]:
        return self.log.results

    @property
    def next_j(self) -> int:
        return self.log.next_j

    # ------------------------------------------------------------------ observable state
    @property
    def state(self) -> CampaignState:
        """The snapshot every view renders (`gcs.engine.snapshot.campaign_state`)."""
        return snapshot.campaign_state(self)

    def plot_data(self) -> dict[str, np.ndarray]:
        """Arrays for a live N-E plot (`gcs.engine.snapshot.plot_data`)."""
        return snapshot.plot_data(self)

    def available_commands(self) -> dict[str, str | None]:
        """Each command -> None if it can run now, else the reason it cannot."""
        st = self.vehicle.status if self.vehicle is not None else None
        return snapshot.available_commands(st, self.busy, self.next_j < self.n_trials)

    def _mocap_status(self):
        return snapshot.mocap_status(self.mocap, self.cfg.mocap.max_age_s, self.clock.now())

    # ------------------------------------------------------------------ connect / preflight
    async def connect(self) -> None:
        """Start mocap, connect to the vehicle, start forwarding and monitoring."""
        from gcs.mocap.checks import Limits
        from gcs.mocap.sources import make_client as make_mocap_client

        self.busy = "connect"
        flight = self.flight
        try:
            flight.set_phase("connecting", f"connecting to {self.cfg.vehicle.url}")
            mc = self.cfg.mocap
            # mocap.source: gcs.mocap.sources; every source judged by gcs.mocap.checks
            self.mocap = make_mocap_client(mc, limits=Limits.from_config(self.cfg))
            self.vehicle = Vehicle.from_config(self.cfg.vehicle, mc)  # gcs.link.relay: forward
            flight.attach(self.vehicle, self.mocap, on_mode=self.modes.on_mode)
            await self.mocap.start()
            await self.vehicle.connect(self.cfg.vehicle.connect_timeout)
            with contextlib.suppress(Exception):
                await self.vehicle.refresh_flight_mode()
            version = await read_version(self.vehicle._system) or "version unknown"
            self.events.emit("link", f"autopilot connected on {self.cfg.vehicle.url}: {version}",
                             version=version)  # fmt: skip
            await self._apply_vehicle_limits()
            flight.set_phase("ready")
        except VehicleError as exc:
            flight.set_phase("error", str(exc))
            raise CampaignError(str(exc)) from exc
        finally:
            self.busy = None

    async def _apply_vehicle_limits(self) -> None:
        """Bound the learner by PX4's limits (`gcs.px4.limits`), keeping its state.
        CampaignError if the desired path exceeds them (nothing has flown yet)."""
        from gcs.px4.limits import read_limits
        from mission.limits import LimitsError

        try:
            limits = await read_limits(self.vehicle, self.cfg.learner, self.flight.warn)
            if limits is None:
                return
            ilc = self.plan.new_learner(limits)
        except LimitsError as exc:
            raise CampaignError(f"vehicle limits: {exc}") from exc
        if int(getattr(self.ilc, "iteration", 0)):
            ilc.load_state_dict(dict(self.ilc.state_dict()))
        self.ilc, self.vehicle_limits = ilc, limits
        self.events.emit("limits", f"input bounded by the vehicle's limits: {limits.describe()}")

    async def preflight(self, wait_s: float = 10.0) -> None:
        """Before arming (`gcs.engine.preflight`): PreflightError with every problem."""
        self._require_connected()
        await pf.preflight(self.flight, self._mocap_status, wait_s)

    def _preflight_problems(self) -> list[str]:
        return pf.preflight_problems(self.cfg, self.vehicle, self._mocap_status())

    def _require_connected(self) -> None:
        if self.vehicle is None or not self.vehicle.status.connected:
            raise CampaignError("not connected to the vehicle")

    # ------------------------------------------------------------------ take-off
    async def takeoff(self) -> None:
        """Preflight, arm, take off, enter offboard and go to the hover point."""
        self._require_connected()
        async with self._busy("takeoff"):
            await self._takeoff()

    async def _takeoff(self) -> None:
        flight = self.flight
        st = self.vehicle.status
        abort, armed_in_offboard = None, False
        if not (st.armed and st.in_air):
            await self.preflight()
            abort = await flight.take_off()
            armed_in_offboard = flight.offboard_confirmed and flight.streaming  # no origin
        if abort is None:
            flight.take_abort()
            if not armed_in_offboard:
                abort = await flight.enter_offboard()
        if abort is not None:  # refused or not acted on: down again, then say why
            flight.warn("abort", f"take-off stopped: {abort.detail}", cause=str(abort.cause))
            await self._recover(abort)
            raise CampaignError(abort.detail)
        abort = await flight.goto(flight.start)
        if abort is not None:
            await self._recover(abort)
            raise CampaignError(f"could not reach the hover point: {abort.detail}")
        flight.set_phase("hover", "hovering at the start point")
        if self.gate_fit is None:  # once, before the first trial (gcs.engine.hover)
            self.gate_fit = await fit_to_hover(flight, self.cfg)

    async def _ensure_hover(self) -> None:
        flight, st = self.flight, self.vehicle.status
        if flight.stop_requested:
            raise CampaignError("stop requested")
        if flight.pilot_control:
            raise CampaignError("a pilot has control (the vehicle left offboard)")
        if not (st.armed and st.in_air) or not flight.streaming or not flight.offboard_confirmed:
            await self._takeoff()

    # ------------------------------------------------------------------ trials
    async def run_trial(self) -> TrialResult:
        """Fly the next trial: gate, stream U_j while recording, learn, store. Takes off first
        when needed. Returns the trial's result (status "ok" or "aborted: <why>")."""
        self._require_connected()
        if self.next_j >= self.n_trials:
            raise CampaignError(f"all {self.n_trials} trials flown")
        async with self._busy("trial"):
            self.flight.take_abort()
            await self._ensure_hover()
            j = self.next_j
            self.flight.trial_j = j
            trial = Trial(
                self.plan, self.flight, self.ilc, self.n_trials, on_gate=self._on_gate,
                on_recording=self._on_recording, gate=self.gate_fit,
            )  # fmt: skip
            run = await trial.fly(TrialInput(j, self.U, self.series))
            self.last_gate_log = run.gate_log
            self.U, self.series = run.U, run.series
            if run.abort is not None:
                return await self._finish_aborted(run, run.abort)
            return await self._learn(run)

    def _on_gate(self, view: GateView) -> None:
        self._gate_view = view

    def _on_recording(self, rec) -> None:
        self._recording = rec

    async def _learn(self, run: TrialRun) -> TrialResult:
        """Learn from the trial flown (`gcs.engine.learn`), keep it on disk, plan the next
        input."""
        flight, j = self.flight, run.inp.j
        flight.set_phase("learn", f"trial {j}: learning")
        learned = await learn_from(run, self.plan, self.ilc, self.results, self.series)
        if isinstance(learned, Abort):
            return await self._finish_aborted(run, learned)
        result = learned.result
        if result.learner_note:
            flight.warn("learner", result.learner_note)
        self.events.emit("learner", f"trial {j}: update took {result.update_ms:.0f} ms", j=j,
                         update_ms=result.update_ms)  # fmt: skip
        self._store(result, learned.arrays, run, learned.U_next)
        self.U, self.series = learned.U_next, learned.series_next
        self._previous_path = run.trace.pos
        self._current_path = np.zeros((0, 3))
        flight.set_phase("hover", f"trial {j} done")
        return result

    async def _finish_aborted(self, run: TrialRun, abort: Abort) -> TrialResult:
        """Decide about `abort` (`gcs.engine.safety.policy.decide`), recover as decided, and
        keep the attempt: a re-flown one beside the trials, the others as the trial's row."""
        flight, j = self.flight, run.inp.j
        if self._recording is not None:
            self._recording.stop()
            self._recording = None
        abort = await self.modes.settle(abort)  # a pending mode change decided first
        attempts = self._attempts.get(j, 0) + 1
        self._attempts[j] = attempts
        decision = decide(abort, attempts, self.cfg.safety, stopping=flight.stop_requested)
        flight.warn("abort", f"trial {j} aborted: {abort.detail}", reason=abort.detail,
                    cause=str(abort.cause))  # fmt: skip
        await self._recover(abort, decision)
        retry = decision.retry and flight.recovered()
        self._decisions[j] = decision = replace(decision, retry=retry)
        trace, prog = run.trace, run.prog
        status = f"aborted: {abort.detail}" + (" (flown again)" if retry else "")
        result = rs.make_result(
            self.results, j, status, gate_wait=run.gate_wait, flown_again=retry,
            n_mocap=len(trace) if trace is not None else 0,
            n_setpoints=len(prog.sent_t) if prog is not None else 0, dev_max=run.dev_max,
        )  # fmt: skip
        arrays = rs.attempt_arrays(self.grid, self.U)
        if trace is not None:
            self._previous_path = trace.pos
        if (flight.stop_requested and abort.cause is Cause.INTERRUPTED) or retry:
            # Not a completed trial: keep what was recorded beside the trials and fly j again
            # (now when retried, on --resume when interrupted): no completed trial lost or
            # repeated. A retried attempt is a row of summary.json["final"].
            self.log.store_partial(j, abort.detail, arrays, run)
            if retry:
                self.log.add_attempt(result)
                n = self.cfg.safety.max_retries + 1
                self.events.emit(
                    "retry", f"trial {j} will be flown again (attempt {attempts + 1} of {n})", j=j
                )
            return result
        self._store(result, arrays, run, self.U)
        return result

    async def _recover(self, abort: Abort, decision=None) -> None:
        """Make the vehicle safe after `abort` as decided (no retry unless `decision` says)."""
        self.flight.take_abort()
        if decision is None:
            decision = decide(abort, self.cfg.safety.max_retries + 1, self.cfg.safety)
        await recover(self.flight, decision)

    async def _recover_idle(self, abort: Abort) -> None:
        """An abort while nothing runs (hovering idle): recover now."""
        if not self._lock.locked():
            async with self._busy("land"):
                await self._recover(abort)

    def _store(self, result: TrialResult, arrays, run: TrialRun, U_next) -> None:
        counters = self.mocap.stats.as_dict() if self.mocap is not None else None
        try:
            self.log.store(
                result, arrays, run, U_next, dict(self.ilc.state_dict()), mocap_stats=counters
            )
        finally:
            self.flight.trial_j = self.log.next_j

    @property
    def vehicle_lost(self) -> bool:
        """Connected once, and no telemetry now: the vehicle (or its link) is gone."""
        return (
            self.vehicle is not None
            and self.flight.phase != "idle"
            and not (self.vehicle.status.connected)
        )

    @property
    def all_learned(self) -> bool:
        """Every trial of the campaign flown and learned (attempts flown again excepted)."""
        return self.log.all_learned(self.n_trials)

    # ------------------------------------------------------------------ commands
    @contextlib.asynccontextmanager
    async def _busy(self, what: str):
        if self._lock.locked():
            raise CampaignError(f"busy: {self.busy}")
        async with self._lock:
            self.busy = what
            self.events.emit("command", what)
            try:
                yield
            finally:
                self.busy = None

    def abort_trial(self, detail: str) -> None:
        """The operator stops the running trial (if any); the vehicle returns to hover."""
        self.flight.abort(Abort(Cause.OPERATOR, detail))

    def request_stop(self) -> None:
        """Ctrl-C / SIGTERM: stop the trial; `run` then holds, lands and disarms."""
        flight = self.flight
        if not flight.stop_requested:
            flight.stop_requested = True
            flight.warn("campaign", "stop requested: ending the trial, then landing")
        flight.abort(Abort(Cause.INTERRUPTED, "interrupted"))

    async def hold(self) -> None:
        """Abort any trial; hover in place (PX4 Hold)."""
        self._require_connected()
        self.abort_trial("hold requested")
        async with self._lock:
            await self.flight.hold()
            self.flight.set_phase("hold", "holding (PX4 Hold)")

    async def land(self) -> None:
        """Abort any trial, land and disarm."""
        self._require_connected()
        self.abort_trial("land requested")
        async with self._lock:
            await self.flight.land("requested")

    async def kill(self) -> None:
        """Motors off now (the vehicle falls). For emergencies only."""
        self._require_connected()
        self.abort_trial("kill")
        await self.flight.kill()

    def set_learner_params(self, values: dict[str, Any]) -> None:
        """Change `[learner]` keys between trials (e.g. {"w_du": 0.2}): validated like the
        configuration (ConfigError naming the key), the learner rebuilt with its state (D_hat,
        P, j, last input) kept, and the change recorded as an event."""
        if self.busy:
            raise CampaignError(f"busy: {self.busy}")
        plan, self.ilc = with_learner_params(self.plan, self.ilc, self.vehicle_limits, values)
        self.set_plan(plan)
        self.events.emit("learner", f"learner parameters changed: {values}", changes=values)

    def set_plan(self, plan) -> None:
        """Fly `plan` from now on: the same trajectory, grid and model with another
        configuration (the simulator's endpoints, the operator's learner edits)."""
        self.plan = plan
        self.flight.plan = plan

    def pause(self) -> None:
        """Stop auto-running after the current trial."""
        self.paused = True
        self.events.emit("command", "pause after the current trial")

    # ------------------------------------------------------------------ the whole campaign
    async def run(self) -> list[TrialResult]:
        """Fly the remaining trials (taking off first), then land. A trial stopped by a
        transient cause is flown again (`safety.max_retries`) once the vehicle has recovered.
        Stops early on a stop request, a pause, a pilot taking over or a failsafe that ended
        the flight (never takes off again on its own after one)."""
        self.paused = False
        flight = self.flight
        while self.next_j < self.n_trials and not flight.stop_requested and not self.paused:
            if not may_take_off(flight.phase, flight.pilot_control, self.land_between_trials):
                break
            try:
                result = await self.run_trial()
            except CampaignError as exc:
                if flight.stop_requested:
                    break
                flight.warn("campaign", f"campaign stopped: {exc}")
                raise
            step = after_trial(
                result, self._decisions.get(result.j), flight.phase, self.vehicle.status.in_air
            )
            if step is Next.STOP:
                break  # after a failsafe the operator decides; never take off again on our own
            if step is Next.TRIAL and self.land_between_trials and self.next_j < self.n_trials:
                async with self._busy("land"):
                    await flight.land("between trials")
        return list(self.results)

    async def shutdown(self) -> None:
        """End the campaign safely: stop the trial, land (unless a pilot has control),
        disarm, write the summary and close every connection."""
        flight = self.flight
        flight.abort(Abort(Cause.INTERRUPTED, "shutdown"))
        try:
            if self.vehicle is not None and self.vehicle.status.connected:
                st = self.vehicle.status
                if st.armed and not flight.pilot_control and flight.phase != "killed":
                    async with self._lock:
                        await flight.land("end of campaign")
                if not self.vehicle.status.armed:
                    for hook in self.on_landed:
                        await hook(self)
        finally:
            await flight.stop_stream()
            self.log.write_final()
            if self.vehicle is not None:
                await self.vehicle.close()
            if self.mocap is not None:
                with contextlib.suppress(Exception):
                    await self.mocap.stop()
            if flight.phase not in ("killed", "pilot", "error"):
                flight.set_phase("done", "campaign finished")
