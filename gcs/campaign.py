"""The campaign engine: one learning campaign of trials on one vehicle, for every view.

`Campaign` owns the flight logic once; `gcs fly` and the TUI are views over it. It exposes
async commands (`connect`, `preflight`, `takeoff`, `run_trial`, `run`, `hold`, `land`, `kill`,
`pause`, `shutdown`), an observable snapshot (`state`) and an event stream (`events`).

Timing: a single setpoint pump streams offboard setpoints at `trajectory.stream_rate` on
absolute deadlines of the event loop's monotonic clock (the clock every mocap sample carries),
so nothing drifts; during a trial it sends the checked series of U_j sample by sample, between
trials it holds the hover point. Each tick's sample is prepared right after the previous send
and sent by a direct MAVSDK C call, so the deadline only costs the send
(`tools/bench_stream.py` measures the jitter at the vehicle). Nothing may block the event loop
while flying: a stalled pump or stalled mocap forwarding trips PX4's failsafes. The learner
update runs in a worker thread.

Early abort by deviation: with position-only setpoints a PX4 with default gains lags a fast
figure-eight by up to about a metre, so the deviation that aborts a trial is measured against
the learner's prediction of this trial's output (its model's response to U_j plus the estimated
repetitive disturbance, `predicted_output`), not against the desired path: the abort catches
the vehicle doing something the model did not expect (a gust, a failing motor, a bad estimate),
while the lag the learner is about to remove never aborts a default campaign.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.events import EventBus
from gcs.state import CampaignState, GateView, MocapStatus, TrialResult
from gcs.vehicle import Vehicle, VehicleError

log = logging.getLogger(__name__)

__all__ = ["Campaign", "CampaignError", "PreflightError", "TrialAborted"]


class CampaignError(RuntimeError):
    """A campaign command cannot be carried out; the message says why."""


class PreflightError(CampaignError):
    """Something is off before arming: the message lists every problem found."""


class TrialAborted(Exception):
    """Internal: the running trial stopped early for `reason`."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


# ------------------------------------------------------------------------------------------
# the setpoint pump's programs


@dataclass(eq=False)
class _Program:
    """A series the pump sends sample by sample: pos (M, 3) NED m, vel (M, 3) m/s or None.

    `monitor(k, now)` returns an abort reason or None at every tick; `t0` is the monotonic time
    sample 0 was sent. `sent` collects (t, pos, vel) of what was actually sent."""

    pos: np.ndarray
    vel: np.ndarray | None
    monitor: Callable[[int, float], str | None] | None = None
    t0: float | None = None
    record: bool = False
    sent_t: list[float] = field(default_factory=list)
    sent_pos: list[np.ndarray] = field(default_factory=list)
    sent_vel: list[np.ndarray] = field(default_factory=list)
    done: asyncio.Future | None = None
    late_ticks: int = 0

    def finish(self, reason: str | None) -> None:
        if self.done is not None and not self.done.done():
            self.done.set_result(reason)


# ------------------------------------------------------------------------------------------


class Campaign:
    """One learning campaign.

    Args:
        cfg: a validated `mission.config.Config`.
        session: a `gcs.session.Session` (created or opened by the caller); None records
            nothing (for tools that only fly).
        n_trials: total number of trials of the campaign (a resumed campaign flies the rest).
        land_between_trials: fly each trial as a full take-off-to-landing mission.
        csv_text: the text of `trajectory.file` when `trajectory.shape == "csv"`.
        model_text: the text of `model.file` when set.

    Everything that can be checked is checked in the constructor (trajectory, grid, model,
    learner, the setpoint series of U_0) before anything connects.
    """

    def __init__(
        self,
        cfg,
        *,
        session=None,
        n_trials: int = 3,
        land_between_trials: bool = False,
        csv_text: str | None = None,
        model_text: str | None = None,
    ):
        from mission import plan, setpoints

        if n_trials < 1:
            raise ValueError(f"n_trials: must be >= 1, got {n_trials}")
        self.cfg = cfg
        self.session = session
        self.n_trials = int(n_trials)
        self.land_between_trials = bool(land_between_trials)
        self.events = EventBus()
        self.traj, self.grid = plan.build_grid(cfg, csv_text)
        self.model, self.ilc = _build_learner(cfg, self.grid, model_text)
        self.geofence = setpoints.Geofence.from_config(cfg.geofence)
        self.U = np.asarray(self.ilc.initial_input(), dtype=float)
        self.series = self._checked_series(self.U)  # raises before anything connects
        self.results: list[TrialResult] = []
        self.next_j = 0
        if session is not None:
            self._restore_from_session()
        # runtime
        self.sim = None  # the embedded simulator (gcs.simproc.SimProcess) when flying --sim
        self.on_landed: list = []  # async hooks(campaign) run at shutdown once landed (PX4 logs)
        self.last_gate_log: list[tuple] = []
        self.vehicle: Vehicle | None = None
        self.mocap = None
        self.phase = "idle"
        self.phase_since = time.monotonic()
        self.paused = False
        self.busy: str | None = None
        self.pilot_control = False
        self.last_warning = ""
        self._gate_view: GateView | None = None
        self._lock = asyncio.Lock()
        self._pump_task: asyncio.Task | None = None
        self._program: _Program | None = None
        self._hold_pos: np.ndarray | None = None
        self._last_sent: np.ndarray | None = None
        self._recording = None  # gcs.mocap.MocapRecorder of the running trial
        self._abort_reason: str | None = None
        self._stop_requested = False
        self._offboard_confirmed = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._current_path: np.ndarray = np.zeros((0, 3))
        self._previous_path: np.ndarray = np.zeros((0, 3))
        self.pump_late_ticks = 0
        self.events.add_listener(self._log_event)

    # ------------------------------------------------------------------ construction helpers
    def _checked_series(self, U: np.ndarray):
        """The stream series of U (N, ny), checked sample by sample (SetpointError)."""
        from mission import setpoints

        tc, gf = self.cfg.trajectory, self.cfg.geofence
        series = setpoints.stream_series(
            self.grid, U, tc.stream_rate, feedforward=tc.feedforward,
            interpolation=tc.interpolation,
        )  # fmt: skip
        setpoints.check_series(
            series, self.geofence, gf.margin, gf.max_step, max_speed=self.cfg.safety.max_speed,
            start=self.grid.start,
        )  # fmt: skip
        return series

    def _restore_from_session(self) -> None:
        """Continue a recorded campaign: completed trials, learner state, next input."""
        rows = list(self.session.completed_trials())
        if not rows:
            return
        for row in rows:
            meta = self.session.trial_info(int(row["j"])).get("meta") or {}
            self.results.append(_result_from_row({**meta, **row}))
        self.next_j = self.session.next_j
        state = self.session.learner_state()
        if state:
            self.ilc.load_state_dict(dict(state))
        U_next = self.session.next_input()
        if U_next is not None:
            self.U = np.asarray(U_next, dtype=float)
            self.series = self._checked_series(self.U)

    # ------------------------------------------------------------------ observable state
    @property
    def state(self) -> CampaignState:
        from gcs.vehicle import VehicleStatus

        return CampaignState(
            phase=self.phase,
            phase_since=self.phase_since,
            j=self.next_j,
            n_trials=self.n_trials,
            completed=len(self.results),
            vehicle=self.vehicle.status if self.vehicle is not None else VehicleStatus(),
            mocap=self._mocap_status(),
            gate=self._gate_view,
            results=tuple(self.results),
            paused=self.paused,
            busy=self.busy,
            pilot_control=self.pilot_control,
            session_dir=str(self.session.path) if self.session is not None else None,
            last_warning=self.last_warning,
            commands=self.available_commands(),
        )

    def plot_data(self) -> dict[str, np.ndarray]:
        """Arrays for a live N-E plot: `desired` (N, 3) desired path at t_y, `input` (N, 3) the
        setpoints of the current U_j at t_u, `actual` (K, 3) this trial's mocap path so far,
        `previous` (K', 3) the last trial's path. NED metres."""
        rec = self._recording
        if rec is not None:
            samples = rec.samples()
            self._current_path = np.array([s.pos for s in samples], float).reshape(-1, 3)
        return {
            "desired": np.asarray(self.grid.y_desired_full),
            "input": self.grid.full_setpoints(self.U),
            "actual": self._current_path,
            "previous": self._previous_path,
        }

    def available_commands(self) -> dict[str, str | None]:
        """Each command -> None if it can run now, else the reason it cannot."""
        st = self.vehicle.status if self.vehicle is not None else None
        connected = st is not None and st.connected
        flying = st is not None and st.armed and not st.on_ground
        remaining = self.next_j < self.n_trials
        busy = self.busy
        out: dict[str, str | None] = {}
        out["takeoff"] = (
            "not connected" if not connected else "already flying" if flying
            else f"busy: {busy}" if busy else None
        )  # fmt: skip
        trial_block = (
            "not connected" if not connected else f"busy: {busy}" if busy
            else "all trials flown" if not remaining else None
        )  # fmt: skip
        out["trial"] = trial_block
        out["auto"] = trial_block
        out["pause"] = None if busy else "nothing running"
        out["hold"] = None if flying else "not flying"
        out["land"] = None if flying else "not flying"
        out["kill"] = None if st is not None and st.armed else "not armed"
        out["edit"] = None if not busy else f"busy: {busy}"
        return out

    def _mocap_status(self) -> MocapStatus:
        m = self.mocap
        if m is None:
            return MocapStatus()
        latest = m.latest
        age = m.age_s(time.monotonic()) if latest is not None else math.inf
        pos = tuple(float(x) for x in latest.pos) if latest is not None else None
        return MocapStatus(
            receiving=latest is not None and age <= self.cfg.mocap.max_age_s,
            rate_hz=float(m.rate_hz),
            age_s=float(age),
            pos=pos,
        )

    def _set_phase(self, phase: str, message: str = "") -> None:
        if phase != self.phase:
            self.phase = phase
            self.phase_since = time.monotonic()
            self.events.emit("phase", message or phase, j=self._trial_j(), phase=phase)

    def _trial_j(self) -> int | None:
        return self.next_j if self.phase in ("gate", "trial", "return", "learn") else None

    def _warn(self, kind: str, message: str, **data: Any) -> None:
        self.last_warning = message
        self.events.emit(kind, message, level="warning", j=self._trial_j(), **data)

    def _log_event(self, event) -> None:
        if self.session is not None:
            try:
                self.session.append_event(event.to_dict())
            except Exception:
                log.exception("writing an event to the session failed")

    # ------------------------------------------------------------------ connect / preflight
    async def connect(self) -> None:
        """Start mocap, connect to the vehicle, start forwarding and monitoring."""
        from gcs.mocap_sources import make_client as make_mocap_client

        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self.busy = "connect"
        try:
            self._set_phase("connecting", f"connecting to {self.cfg.vehicle.url}")
            mc = self.cfg.mocap
            self.mocap = make_mocap_client(mc)  # mocap.source: gcs.mocap_sources
            self.mocap.add_listener(self._on_mocap)
            await self.mocap.start()
            self.vehicle = Vehicle(self.cfg.vehicle.url)
            self.vehicle.add_listener(self._on_vehicle)
            await self.vehicle.connect(self.cfg.vehicle.connect_timeout)
            with contextlib.suppress(Exception):
                await self.vehicle.refresh_flight_mode()
            self.events.emit("link", f"autopilot connected on {self.cfg.vehicle.url}")
            self._set_phase("ready")
        except VehicleError as exc:
            self._set_phase("error", str(exc))
            raise CampaignError(str(exc)) from exc
        finally:
            self.busy = None

    def _on_mocap(self, sample) -> None:
        """Mocap listener (on the event loop): forward the pose to the vehicle."""
        if self.cfg.mocap.forward_to_vehicle and self.vehicle is not None:
            if threading.get_ident() == self._loop_thread:
                self.vehicle.forward_pose(sample.t, sample.pos, sample.q)
            elif self._loop is not None:
                self._loop.call_soon_threadsafe(
                    self.vehicle.forward_pose, sample.t, sample.pos, sample.q
                )

    def _on_vehicle(self, kind: str, value: Any) -> None:
        if kind == "connected":
            if value:
                self.events.emit("link", "MAVLink link restored")
            else:
                self._warn("link", "MAVLink link lost")
                self.abort_trial("link lost")
        elif kind == "flight_mode":
            self.events.emit("vehicle", f"flight mode {value}", mode=value)
            if value == "OFFBOARD":
                self._offboard_confirmed = True
            elif self._offboard_confirmed and self._pump_task is not None:
                # Someone else changed the mode (pilot, failsafe): stop streaming, never fight.
                self._offboard_confirmed = False
                self.pilot_control = self.phase not in ("land", "landed", "hold")
                self._warn("failsafe", f"vehicle left offboard (mode {value}): setpoints stopped")
                self.abort_trial(f"vehicle left offboard (mode {value})")
                self._stop_pump_nowait()
        elif kind == "armed":
            self.events.emit("vehicle", "armed" if value else "disarmed", armed=bool(value))
        elif kind == "landed_state":
            self.events.emit("vehicle", f"landed state {value}", landed_state=value)
        elif kind == "status_text":
            self.events.emit("vehicle", f"autopilot: {value}")

    async def preflight(self, wait_s: float = 10.0) -> None:
        """Check link, mocap rate and age, autopilot health and that the autopilot's position
        agrees with mocap; raise PreflightError listing every problem after `wait_s`."""
        self._require_connected()
        deadline = time.monotonic() + wait_s
        while True:
            problems = self._preflight_problems()
            if not problems:
                self.events.emit("preflight", "preflight checks passed")
                return
            if time.monotonic() > deadline:
                msg = "refusing to arm: " + "; ".join(problems)
                self._warn("preflight", msg)
                raise PreflightError(msg)
            await asyncio.sleep(0.2)

    def _preflight_problems(self) -> list[str]:
        problems = []
        st = self.vehicle.status
        sf, mc = self.cfg.safety, self.cfg.mocap
        if not st.connected:
            problems.append("no MAVLink link")
        ms = self._mocap_status()
        if ms.pos is None:
            problems.append(f"no mocap received on {mc.key!r} from {list(mc.endpoints)}")
        else:
            if ms.rate_hz < sf.min_mocap_rate:
                problems.append(
                    f"mocap rate {ms.rate_hz:.0f} Hz below safety.min_mocap_rate "
                    f"{sf.min_mocap_rate:g} Hz"
                )
            if ms.age_s > mc.max_age_s:
                problems.append(f"mocap is {ms.age_s:.2f} s old (mocap.max_age_s {mc.max_age_s})")
        if not st.health.get("is_local_position_ok", False):
            problems.append(
                "autopilot has no local position (is mocap forwarded / EKF2 vision on?)"
            )
        if not st.health.get("is_armable", False):
            problems.append("autopilot reports not armable")
        if ms.pos is not None and all(math.isfinite(x) for x in st.position):
            gap = float(np.linalg.norm(np.subtract(ms.pos, st.position)))
            if gap > 0.25:
                problems.append(
                    f"autopilot position differs from mocap by {gap:.2f} m (check mocap.frame)"
                )
        return problems

    def _require_connected(self) -> None:
        if self.vehicle is None or not self.vehicle.status.connected:
            raise CampaignError("not connected to the vehicle")

    # ------------------------------------------------------------------ the setpoint pump
    def _setpoint_ok(
        self, pos: np.ndarray, vel: np.ndarray | None = None, ticks: int = 1
    ) -> str | None:
        """Why `pos` may not be sent (None: it may). `ticks` stream periods have passed since
        the last setpoint (a pump that fell behind sends the sample due now, so the step bound,
        a speed bound, scales with the time elapsed)."""
        from mission import setpoints

        gf = self.cfg.geofence
        try:
            setpoints.check_setpoint(
                self._last_sent, pos, self.geofence, gf.margin, gf.max_step * max(1, ticks),
                vel=vel,
                max_speed=self.cfg.safety.max_speed,
            )  # fmt: skip
        except setpoints.SetpointError as exc:
            return str(exc)
        return None

    async def _pump(self) -> None:
        """Stream setpoints at the stream rate on absolute deadlines until cancelled.

        Each tick's setpoint (program sample, monitor, checks) is worked out right after the
        previous send, for the next deadline, so that at the deadline only the send itself
        runs; it is worked out again at the deadline only when the pump woke more than half a
        period late or the program changed (or ended) in between. A monitor therefore sees the
        state one period before the sample it vets is sent."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.cfg.trajectory.stream_rate
        nxt = loop.time()
        vehicle = self.vehicle
        direct = getattr(vehicle._offboard, "_plugin", None) is not None
        last_send: float | None = None
        plan = self._plan_tick(nxt, period, last_send)
        while True:
            delay = nxt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            now = loop.time()
            pos, vel, prog = plan
            if (
                now - nxt > 0.5 * period
                or prog is not self._program
                or (prog is not None and prog.done.done())
                or (prog is None and pos is not self._hold_pos)
            ):
                pos, vel, prog = self._plan_tick(now, period, last_send)
            if pos is not None:
                try:
                    if direct:
                        vehicle.send_position_now(pos, vel)
                    else:
                        await vehicle.set_position(pos, vel)
                except VehicleError as exc:
                    self._warn("link", str(exc))
                self._last_sent = np.asarray(pos, dtype=float)
                self._hold_pos = self._last_sent
                last_send = now
                if prog is not None and prog.record and not prog.done.done():
                    prog.sent_t.append(now)
                    prog.sent_pos.append(self._last_sent)
                    prog.sent_vel.append(
                        np.full(3, np.nan) if vel is None else np.asarray(vel, float)
                    )
            nxt += period
            if nxt < loop.time() - period:  # fell behind by more than a tick: resynchronise
                self.pump_late_ticks += 1
                nxt = loop.time() + period
            plan = self._plan_tick(nxt, period, last_send)

    def _plan_tick(self, t: float, period: float, last_send: float | None):
        """(pos (3,) | None, vel (3,) | None, program | None) to send at loop time `t`: the
        running program's sample due then (after its monitor and the setpoint checks), else
        the hold point. Finishes the program when it ends, its monitor aborts or a sample is
        refused."""
        prog = self._program
        pos, vel = self._hold_pos, None
        if prog is not None and not prog.done.done():
            if prog.t0 is None:
                prog.t0 = t
            k = round((t - prog.t0) / period)
            if k > len(prog.sent_t):
                prog.late_ticks += k - len(prog.sent_t)
            if k >= len(prog.pos):
                prog.finish(None)
                pos = prog.pos[-1]
            else:
                reason = prog.monitor(k, t) if prog.monitor is not None else None
                if reason is not None:
                    prog.finish(reason)
                else:
                    pos = prog.pos[k]
                    vel = prog.vel[k] if prog.vel is not None else None
        ticks = 1 if last_send is None else max(1, round((t - last_send) / period))
        why = None if pos is None else self._setpoint_ok(pos, vel, ticks)
        if why is not None:
            if prog is not None:
                prog.finish(f"setpoint refused: {why}")
            pos, vel = self._last_sent, None
        return pos, vel, prog

    async def _start_pump(self, hold: np.ndarray) -> None:
        # The pump must get the interpreter within a millisecond of its deadline, not after
        # the default 5 ms switch interval of a thread (mocap decoding, MAVSDK callbacks)
        # holding it: that alone is the whole p99 jitter budget.
        if sys.getswitchinterval() > PUMP_SWITCH_INTERVAL_S:
            sys.setswitchinterval(PUMP_SWITCH_INTERVAL_S)
        self._hold_pos = np.asarray(hold, dtype=float)
        self._last_sent = None
        if self._pump_task is None or self._pump_task.done():
            self._pump_task = asyncio.create_task(self._pump())

    def _stop_pump_nowait(self) -> None:
        if self._pump_task is not None:
            self._pump_task.cancel()
            self._pump_task = None
        prog = self._program
        if prog is not None:
            prog.finish("setpoint stream stopped")

    async def _stop_pump(self) -> None:
        task = self._pump_task
        self._stop_pump_nowait()
        if task is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def _run_program(self, prog: _Program) -> str | None:
        """Hand `prog` to the pump and wait until it ends; returns its abort reason or None."""
        if self._pump_task is None or self._pump_task.done():
            raise CampaignError("setpoint stream is not running")
        prog.done = asyncio.get_running_loop().create_future()
        self._program = prog
        try:
            return await prog.done
        finally:
            self._program = None

    # ------------------------------------------------------------------ flight helpers
    def _mocap_pos(self) -> np.ndarray | None:
        latest = self.mocap.latest if self.mocap is not None else None
        if latest is None or self.mocap.age_s(time.monotonic()) > self.cfg.mocap.max_age_s:
            return None
        return np.asarray(latest.pos, dtype=float)

    def _current_pos(self) -> np.ndarray:
        pos = self._mocap_pos()
        if pos is None:
            pos = np.asarray(self.vehicle.status.position, dtype=float)
        if not np.all(np.isfinite(pos)):
            raise CampaignError("no position of the vehicle (neither mocap nor telemetry)")
        return pos

    async def _enter_offboard(self) -> None:
        """Stream the current position for a second, then switch to offboard."""
        here = self._current_pos()
        await self._start_pump(here)
        await asyncio.sleep(1.0)
        try:
            await self.vehicle.start_offboard(self._hold_pos)
            await self.vehicle.wait_for(lambda s: s.flight_mode == "OFFBOARD", 5.0, "OFFBOARD")
        except VehicleError as exc:
            await self._stop_pump()
            raise CampaignError(str(exc)) from exc
        self._offboard_confirmed = True
        self.pilot_control = False
        self.events.emit("vehicle", "offboard control active")

    async def _goto(self, target: np.ndarray, speed: float = 0.5, settle_s: float = 10.0) -> None:
        """Ramp the held setpoint to `target` (3,) NED at `speed` m/s, wait until settled."""
        start = self._hold_pos if self._hold_pos is not None else self._current_pos()
        ramp = _ramp(start, target, speed, self.cfg.trajectory.stream_rate)
        reason = await self._run_program(
            _Program(ramp, None, monitor=lambda k, now: self._flight_monitor())
        )
        if reason is not None:
            raise TrialAborted(reason)
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            pos = self._mocap_pos()
            if pos is not None and np.linalg.norm(pos - target) < 0.1:
                return
            reason = self._flight_monitor()
            if reason is not None:
                raise TrialAborted(reason)
            await asyncio.sleep(0.05)

    def _flight_monitor(self) -> str | None:
        """Reasons to stop whatever is being flown now (None: all well)."""
        if self._abort_reason is not None:
            return self._abort_reason
        if self._stop_requested:
            return "interrupted"
        st = self.vehicle.status
        if not st.connected:
            return "link lost"
        if math.isfinite(st.t_position) and time.monotonic() - st.t_position > 1.0:
            return f"link lost (no telemetry for {time.monotonic() - st.t_position:.1f} s)"
        age = self.mocap.age_s(time.monotonic()) if self.mocap.latest is not None else math.inf
        if age > self.cfg.mocap.max_age_s:
            return f"mocap lost (age {age:.2f} s > mocap.max_age_s {self.cfg.mocap.max_age_s} s)"
        return None

    def abort_trial(self, reason: str) -> None:
        """Stop the running trial (if any) for `reason`; the vehicle returns to hover."""
        if self._abort_reason is None:
            self._abort_reason = reason
        prog = self._program
        if prog is not None:
            prog.finish(reason)

    def request_stop(self) -> None:
        """Ctrl-C / SIGTERM: stop the trial; `run` then holds, lands and disarms."""
        if not self._stop_requested:
            self._stop_requested = True
            self._warn("campaign", "stop requested: ending the trial, then landing")
        self.abort_trial("interrupted")

    # ------------------------------------------------------------------ commands
    async def takeoff(self) -> None:
        """Preflight, arm, take off, enter offboard and go to the hover point."""
        self._require_connected()
        async with self._busy("takeoff"):
            await self._takeoff()

    async def _takeoff(self) -> None:
        st = self.vehicle.status
        if not (st.armed and st.in_air):
            await self.preflight()
            self._set_phase("takeoff")
            alt = self.cfg.vehicle.takeoff_altitude
            try:
                await self.vehicle.set_takeoff_altitude(alt)
                await self.vehicle.arm()
                await self.vehicle.takeoff()
                await self.vehicle.wait_for(lambda s: s.in_air, 15.0, "the vehicle to lift off")
                await self._wait_altitude(0.85 * alt, 30.0)
            except VehicleError as exc:
                self._set_phase("error", str(exc))
                raise CampaignError(str(exc)) from exc
        self._abort_reason = None
        await self._enter_offboard()
        try:
            await self._goto(np.asarray(self.grid.start, dtype=float))
        except TrialAborted as exc:
            await self._after_abort(exc.reason)
            raise CampaignError(f"could not reach the hover point: {exc.reason}") from exc
        self._set_phase("hover", "hovering at the start point")

    async def _wait_altitude(self, alt: float, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pos = self._mocap_pos()
            if pos is not None and -pos[2] >= alt:
                return
            if not self.vehicle.status.armed:
                raise VehicleError("the vehicle disarmed during take-off")
            await asyncio.sleep(0.05)
        raise VehicleError(f"take-off did not reach {alt:.2f} m within {timeout_s:.0f} s")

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

    async def _ensure_hover(self) -> None:
        st = self.vehicle.status
        if self._stop_requested:
            raise CampaignError("stop requested")
        if self.pilot_control:
            raise CampaignError("a pilot has control (the vehicle left offboard)")
        if not (st.armed and st.in_air) or self._pump_task is None or not self._offboard_confirmed:
            await self._takeoff()

    async def run_trial(self) -> TrialResult:
        """Fly the next trial: gate, stream U_j while recording, learn, store. Takes off first
        when needed. Returns the trial's result (status "ok" or "aborted: <why>")."""
        self._require_connected()
        if self.next_j >= self.n_trials:
            raise CampaignError(f"all {self.n_trials} trials flown")
        async with self._busy("trial"):
            return await self._run_trial()

    async def _run_trial(self) -> TrialResult:
        self._abort_reason = None
        await self._ensure_hover()
        j = self.next_j
        gate_log: list[tuple] = []
        self.last_gate_log = gate_log
        start = np.asarray(self.grid.start, dtype=float)
        try:
            if self._hold_pos is None or np.linalg.norm(self._hold_pos - start) > 0.01:
                await self._goto(start)
            gate_wait = await self._gate(j, gate_log)
        except TrialAborted as exc:
            return await self._finish_aborted(j, exc.reason, gate_log, None, None)
        self._set_phase("trial", f"trial {j}: streaming U_{j}")
        self.events.emit("trial_start", f"trial {j} of {self.n_trials}", j=j)
        rec = self.mocap.record()
        self._recording = rec
        period = 1.0 / self.cfg.trajectory.stream_rate
        pred = self._predicted_path(self.U)
        dev_max = [0.0]

        def monitor(k: int, now: float) -> str | None:
            reason = self._flight_monitor()
            if reason is not None:
                return reason
            latest = self.mocap.latest
            if latest is not None and prog.t0 is not None:
                i = min(max(round((latest.t - prog.t0) / period), 0), len(pred) - 1)
                dev = float(np.linalg.norm(np.asarray(latest.pos) - pred[i]))
                dev_max[0] = max(dev_max[0], dev)
                if dev > self.cfg.safety.max_deviation:
                    return (
                        f"deviation {dev:.2f} m from the predicted path > "
                        f"safety.max_deviation {self.cfg.safety.max_deviation} m"
                    )
            return None

        prog = _Program(self.series.pos, self.series.vel, monitor=monitor, record=True)
        reason = await self._run_program(prog)
        if reason is None:
            self._set_phase("return", f"trial {j}: back at the hover point")
            t_end = prog.t0 + float(self.grid.t_y[-1]) + 0.15
            while time.monotonic() < t_end:
                reason = self._flight_monitor()
                if reason is not None:
                    break
                await asyncio.sleep(0.02)
        self._recording = None
        trace = rec.stop()
        self.pump_late_ticks += prog.late_ticks
        if reason is not None:
            return await self._finish_aborted(
                j, reason, gate_log, trace, prog, gate_wait, dev_max[0]
            )
        return await self._learn(j, trace, prog, gate_log, gate_wait, dev_max[0])

    async def _gate(self, j: int, gate_log: list[tuple]) -> float:
        """Hold at the start point until the initial-state gate passes; returns the wait [s]."""
        from mission.gate import InitialStateGate

        g = self.cfg.gate
        gate = InitialStateGate(radius=g.radius, speed=g.speed, dwell=g.dwell, timeout=g.timeout)
        t_start = time.monotonic()
        gate.reset(t_start, np.asarray(self.grid.start, dtype=float))
        self._set_phase("gate", f"trial {j}: waiting at the initial-state gate")
        try:
            while True:
                reason = self._flight_monitor()
                if reason is not None:
                    raise TrialAborted(reason)
                now = time.monotonic()
                latest = self.mocap.latest
                vel = np.asarray(self.vehicle.status.velocity, dtype=float)
                if not np.all(np.isfinite(vel)):
                    vel = np.full(3, np.inf)
                st = gate.update(now, np.asarray(latest.pos, dtype=float), vel)
                self._gate_view = GateView(
                    st.state, float(st.distance), float(st.speed), g.radius, g.speed,
                    float(st.dwell_left), float(st.elapsed),
                )  # fmt: skip
                gate_log.append(
                    (now, st.state, float(st.distance), float(st.speed), float(st.dwell_left))
                )
                if st.state == "PASS":
                    self.events.emit(
                        "gate", f"trial {j}: gate passed after {now - t_start:.1f} s", j=j,
                        wait_s=now - t_start,
                    )  # fmt: skip
                    return now - t_start
                if st.state == "TIMEOUT":
                    raise TrialAborted(
                        f"gate timeout after {g.timeout:g} s (distance {st.distance:.3f} m, "
                        f"speed {st.speed:.3f} m/s; gate.radius {g.radius} m, "
                        f"gate.speed {g.speed} m/s)"
                    )
                await asyncio.sleep(0.02)
        finally:
            pass

    def _predicted_path(self, U: np.ndarray) -> np.ndarray:
        """The learner's prediction of this trial's NED path at the stream samples (M, 3)."""
        grid = self.grid
        start_axes = np.asarray(grid.start, dtype=float)[list(grid.axes)]
        pred_y = _predicted_output(self.ilc, self.model, U, start_axes)  # (N, ny) at t_y
        full = np.array(grid.y_desired_full, dtype=float)
        full[:, list(grid.axes)] = pred_y
        t = np.asarray(self.series.t, dtype=float)
        t_y = np.concatenate([[0.0], np.asarray(grid.t_y, dtype=float)])
        full = np.vstack([np.asarray(grid.start, dtype=float)[None, :], full])
        return np.stack([np.interp(t, t_y, full[:, i]) for i in range(3)], axis=1)

    def _x0(self, trace, prog) -> np.ndarray | None:
        """The model state at the start of the trial from the mocap pose at u(0) (for
        `learner.initial_state_correction`), None when the correction is off."""
        if not self.cfg.learner.initial_state_correction or len(trace.t) == 0:
            return None
        from mission.learning import initial_state

        start = [np.interp(prog.t0, trace.t, trace.pos[:, i]) for i in range(3)]
        return initial_state(self.model, self.grid, np.asarray(start))

    async def _learn(self, j, trace, prog, gate_log, gate_wait, dev_max) -> TrialResult:
        from learner import metrics
        from mission.grid import resample

        self._set_phase("learn", f"trial {j}: learning")
        t, pos = trace.t, trace.pos
        try:
            # a gap the trial tolerated (mocap.max_age_s) is bridged by interpolation
            max_gap = max(0.25, 5 * self.grid.dt, self.cfg.mocap.max_age_s)
            Y = resample(t, pos, self.grid, max_gap=max_gap, t0=prog.t0)
        except ValueError as exc:
            return await self._finish_aborted(
                j, f"mocap did not cover the trial: {exc}", gate_log, trace, prog, gate_wait,
                dev_max,
            )  # fmt: skip
        yd = np.asarray(self.grid.y_desired)
        e_pos = float(metrics.position_error(Y, yd))
        e_win = float(metrics.position_error(Y, yd, window=np.asarray(self.grid.window_mask)))
        U_j = self.U
        before = self.ilc.state_dict()
        note = ""
        t_upd = time.perf_counter()
        try:
            U_next = await asyncio.to_thread(self.ilc.update, U_j, Y, x0=self._x0(trace, prog))
            update_ms = (time.perf_counter() - t_upd) * 1e3
            U_next = np.asarray(U_next, dtype=float)
            series_next = self._checked_series(U_next)
        except Exception as exc:  # LearnerError, SetpointError, anything: never fly it
            update_ms = (time.perf_counter() - t_upd) * 1e3
            with contextlib.suppress(Exception):
                self.ilc.load_state_dict(before)
            note = f"learner failed, keeping U_{j} for the next trial: {exc}"
            self._warn("learner", note)
            U_next, series_next = U_j, self.series
        self.events.emit("learner", f"trial {j}: update took {update_ms:.0f} ms", j=j,
                         update_ms=update_ms)  # fmt: skip
        result = self._make_result(j, "ok", e_pos, e_win, update_ms, gate_wait, len(t),
                                   len(prog.sent_t), dev_max, note)  # fmt: skip
        arrays = {
            "t_u": np.asarray(self.grid.t_u),
            "t_y": np.asarray(self.grid.t_y),
            "y_desired": yd,
            "U": U_j,
            "Y": Y,
            "E": yd - Y,
            "U_next": U_next,
        }
        for name, value in _learner_arrays(self.ilc).items():
            arrays[name] = value
        self._store(result, arrays, trace, prog, gate_log, U_next)
        self.U, self.series = U_next, series_next
        self._previous_path = pos
        self._current_path = np.zeros((0, 3))
        self._set_phase("hover", f"trial {j} done")
        return result

    def _make_result(self, j, status, e_pos, e_win, update_ms, gate_wait, n_mocap, n_sp,
                     dev_max, note="") -> TrialResult:  # fmt: skip
        ok = [r for r in self.results if r.ok and r.e_pos is not None]
        ratio = change = ratio_w = change_w = None
        if e_pos is not None and status == "ok":
            if ok:
                first, last = ok[0], ok[-1]
                ratio = e_pos / first.e_pos if first.e_pos else None
                change = (e_pos - last.e_pos) / last.e_pos if last.e_pos else None
                if first.e_pos_window and e_win is not None:
                    ratio_w = e_win / first.e_pos_window
                if last.e_pos_window and e_win is not None:
                    change_w = (e_win - last.e_pos_window) / last.e_pos_window
            else:
                ratio, ratio_w = 1.0, 1.0
        return TrialResult(
            j=j, status=status, e_pos=e_pos, e_pos_window=e_win, ratio=ratio,
            ratio_window=ratio_w, change=change, change_window=change_w,
            update_ms=update_ms, gate_wait_s=gate_wait, n_mocap=n_mocap, n_setpoints=n_sp,
            max_deviation=dev_max, learner_note=note,
        )  # fmt: skip

    async def _finish_aborted(self, j, reason, gate_log, trace, prog, gate_wait=math.nan,
                              dev_max=math.nan) -> TrialResult:  # fmt: skip
        if self._recording is not None:
            self._recording.stop()
            self._recording = None
        interrupted = self._stop_requested and reason == "interrupted"
        self._warn("abort", f"trial {j} aborted: {reason}", reason=reason)
        await self._after_abort(reason)
        n_mocap = len(trace) if trace is not None else 0
        n_sp = len(prog.sent_t) if prog is not None else 0
        result = self._make_result(j, f"aborted: {reason}", None, None, math.nan, gate_wait,
                                   n_mocap, n_sp, dev_max)  # fmt: skip
        arrays = {
            "t_u": np.asarray(self.grid.t_u),
            "t_y": np.asarray(self.grid.t_y),
            "y_desired": np.asarray(self.grid.y_desired),
            "U": self.U,
            "U_next": self.U,
        }
        if interrupted:
            # Not a completed trial: keep what was recorded beside the trials, fly it again on
            # --resume (no completed trial lost or repeated).
            self._store_partial(j, reason, arrays, trace, prog, gate_log)
            if trace is not None:
                self._previous_path = trace.pos
            return result
        self._store(result, arrays, trace, prog, gate_log, self.U)
        if trace is not None:
            self._previous_path = trace.pos
        return result

    async def _after_abort(self, reason: str) -> None:
        """Make the vehicle safe after an abort, according to its cause."""
        self._abort_reason = None
        if reason.startswith("link lost"):
            # Stop streaming (setpoints into a dead link only confuse PX4's offboard-loss
            # failsafe when it returns) and command nothing until telemetry flows again.
            await self._stop_pump()
            self._offboard_confirmed = False
            self._set_phase("link-lost", "link lost: PX4's failsafe acts; waiting for the link")
            try:
                await self.vehicle.wait_for(
                    lambda s: s.connected and _fresh(s.t_position, LINK_FRESH_S),
                    LINK_RETURN_S, "the link to return",
                )  # fmt: skip
            except VehicleError:
                self._warn("link", f"the link did not return within {LINK_RETURN_S:g} s")
                return
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.vehicle.refresh_flight_mode(), 3.0)
            st = self.vehicle.status
            self.events.emit(
                "link", f"MAVLink link restored: telemetry flowing (mode {st.flight_mode})",
                mode=st.flight_mode,
            )  # fmt: skip
            try:  # whatever PX4 chose (Hold, Land), end on the ground (no-op when landed)
                await self._land("link was lost")
            except CampaignError as exc:
                self._warn("failsafe", f"landing after the link loss failed: {exc}")
            return
        if reason.startswith("vehicle left offboard"):
            await self._stop_pump()
            self.pilot_control = True
            self._set_phase("pilot", "the vehicle left offboard: not commanding it")
            return
        if reason.startswith("mocap lost"):
            await self._stop_pump()
            self._offboard_confirmed = False
            with contextlib.suppress(VehicleError):
                await self.vehicle.hold()
            self._set_phase("hold", "mocap lost: holding")
            deadline = time.monotonic() + self.cfg.safety.mocap_recover_s
            while time.monotonic() < deadline:
                if self._mocap_pos() is not None:
                    self.events.emit("mocap", "mocap recovered")
                    return
                await asyncio.sleep(0.05)
            self._warn("failsafe", "mocap did not recover: landing")
            await self._land("mocap lost")
            return
        if reason == "interrupted":
            return
        # deviation, refused setpoint, gate timeout, coverage: hover at the start point again
        if self._pump_task is not None and self._offboard_confirmed:
            here = self._mocap_pos()
            if here is not None:
                self._hold_pos = here if self._setpoint_ok(here) is None else self._hold_pos
            try:
                await self._goto(np.asarray(self.grid.start, dtype=float))
                self._set_phase("hover", "back at the start point")
            except TrialAborted as exc:
                self._warn("abort", f"could not return to the start point: {exc.reason}")
                if not exc.reason.startswith(("link lost", "vehicle left offboard")):
                    await self._land(exc.reason)

    # ------------------------------------------------------------------ storing
    def _store(self, result, arrays, trace, prog, gate_log, U_next) -> None:
        self.results.append(result)
        self.next_j = result.j + 1
        if self.session is not None:
            from gcs.session_io import write_trial

            arrays = dict(arrays, U_next=np.asarray(U_next, dtype=float))
            arrays.setdefault("window_mask", np.asarray(self.grid.window_mask))
            state = dict(self.ilc.state_dict())
            write_trial(self.session, result, arrays, trace, prog, gate_log, state,
                        self.events.history, grid=self.grid)  # fmt: skip
        row = result.summary_row()
        del row["j"]
        self.events.emit(
            "trial_result",
            _result_line(result),
            level="info" if result.ok else "warning",
            j=result.j,
            e_pos_window=result.e_pos_window,
            **row,
        )

    def _store_partial(self, j, reason, arrays, trace, prog, gate_log) -> None:
        if self.session is not None:
            from gcs.session_io import write_partial

            write_partial(self.session, j, reason, arrays, trace, prog, gate_log)
        self.events.emit("abort", f"trial {j} interrupted; its recording is kept as partial",
                         level="warning", j=j)  # fmt: skip

    # ------------------------------------------------------------------ hold / land / kill
    async def hold(self) -> None:
        """Abort any trial; hover in place (PX4 Hold)."""
        self._require_connected()
        self.abort_trial("hold requested")
        async with self._lock:
            await self._stop_pump()
            self._offboard_confirmed = False
            try:
                await self.vehicle.hold()
            except VehicleError as exc:
                raise CampaignError(str(exc)) from exc
            self._set_phase("hold", "holding (PX4 Hold)")

    async def land(self) -> None:
        """Abort any trial, land and disarm."""
        self._require_connected()
        self.abort_trial("land requested")
        async with self._lock:
            await self._land("requested")

    async def _land(self, why: str) -> None:
        await self._stop_pump()
        self._offboard_confirmed = False
        st = self.vehicle.status
        if not st.armed and st.on_ground:
            self._set_phase("landed")
            return
        self._set_phase("land", f"landing ({why})")
        try:
            if not st.on_ground:
                await self.vehicle.land()
                await self.vehicle.wait_for(lambda s: s.on_ground, 60.0, "touch-down")
            with contextlib.suppress(VehicleError):
                await self.vehicle.wait_for(lambda s: not s.armed, 5.0, "auto-disarm")
            if self.vehicle.status.armed:
                await self.vehicle.disarm()
                await self.vehicle.wait_for(lambda s: not s.armed, 5.0, "disarm")
        except VehicleError as exc:
            self._warn("vehicle", f"landing: {exc}")
            raise CampaignError(str(exc)) from exc
        self._set_phase("landed", "landed and disarmed")

    async def kill(self) -> None:
        """Motors off now (the vehicle falls). For emergencies only."""
        self._require_connected()
        self.abort_trial("kill")
        self._stop_pump_nowait()
        self._offboard_confirmed = False
        try:
            await self.vehicle.kill()
        except VehicleError as exc:
            raise CampaignError(str(exc)) from exc
        self._set_phase("killed", "motors killed")
        self.events.emit("failsafe", "kill: motors stopped", level="error")

    def set_learner_params(self, values: dict[str, Any]) -> None:
        """Change `[learner]` keys between trials (e.g. {"w_du": 0.2}): validated like the
        configuration (ConfigError naming the key), the learner rebuilt with its state (D_hat,
        P, j, last input) kept, and the change recorded as an event."""
        from mission.config import config_to_toml, load_config

        if self.busy:
            raise CampaignError(f"busy: {self.busy}")
        overrides = {f"learner.{k}": v for k, v in values.items()}
        cfg = load_config(config_to_toml(self.cfg), overrides)
        _, ilc = _build_learner(cfg, self.grid, None, model=self.model)
        if int(getattr(self.ilc, "iteration", 0)) > 0:
            ilc.load_state_dict(self.ilc.state_dict())
        self.cfg, self.ilc = cfg, ilc
        self.events.emit("learner", f"learner parameters changed: {values}", changes=values)

    def pause(self) -> None:
        """Stop auto-running after the current trial."""
        self.paused = True
        self.events.emit("command", "pause after the current trial")

    # ------------------------------------------------------------------ the whole campaign
    async def run(self) -> list[TrialResult]:
        """Fly the remaining trials (taking off first), then land. Stops early on a stop
        request, a pause, a pilot taking over or an unrecoverable failsafe."""
        self.paused = False
        while self.next_j < self.n_trials and not self._stop_requested and not self.paused:
            if self.pilot_control or self.phase in ("killed", "link-lost"):
                break
            if self.phase == "landed" and not self.land_between_trials:
                break  # a failsafe landed the vehicle: do not take off again on our own
            try:
                result = await self.run_trial()
            except CampaignError as exc:
                if self._stop_requested:
                    break
                self._warn("campaign", f"campaign stopped: {exc}")
                raise
            if not result.ok and (
                self.phase in ("landed", "land", "hold", "pilot", "link-lost", "killed")
                or result.status.startswith(("aborted: mocap lost", "aborted: link lost"))
                or not self.vehicle.status.in_air
            ):
                break  # after a failsafe the operator decides; never take off again on our own
            if self.land_between_trials and self.next_j < self.n_trials:
                async with self._busy("land"):
                    await self._land("between trials")
        return list(self.results)

    async def shutdown(self) -> None:
        """End the campaign safely: stop the trial, land (unless a pilot has control),
        disarm, write the summary and close every connection."""
        self.abort_trial("shutdown")
        try:
            if self.vehicle is not None and self.vehicle.status.connected:
                st = self.vehicle.status
                if st.armed and not self.pilot_control and self.phase != "killed":
                    async with self._lock:
                        await self._land("end of campaign")
                if not self.vehicle.status.armed:
                    for hook in self.on_landed:
                        await hook(self)
        finally:
            await self._stop_pump()
            if self.session is not None:
                with contextlib.suppress(Exception):
                    from gcs.session_io import write_final

                    write_final(self.session, self.results)
            if self.vehicle is not None:
                await self.vehicle.close()
            if self.mocap is not None:
                with contextlib.suppress(Exception):
                    await self.mocap.stop()
            if self.phase not in ("killed", "pilot", "error"):
                self._set_phase("done", "campaign finished")


# ------------------------------------------------------------------------------------------
# helpers


PUMP_SWITCH_INTERVAL_S = 0.001
"""Interpreter thread switch interval while streaming [s] (Python's default is 0.005)."""
LINK_RETURN_S = 30.0
"""Longest wait for the MAVLink link to return after a loss [s]."""
LINK_FRESH_S = 0.5
"""Telemetry younger than this counts as a working link [s]."""


def _fresh(t: float, max_age_s: float) -> bool:
    """`t` (monotonic s, NaN when never) is at most `max_age_s` old."""
    return math.isfinite(t) and time.monotonic() - t <= max_age_s


def _build_learner(cfg, grid, model_text, model=None):
    from mission import learning

    if model is None:
        model = learning.build_model(cfg.model, grid, model_text=model_text)
    ilc = learning.build_learner(cfg.learner, model, grid)
    return model, ilc


def _ramp(start: np.ndarray, target: np.ndarray, speed: float, rate_hz: float) -> np.ndarray:
    """Setpoints (M, 3) NED from `start` to `target` at `speed` m/s, `rate_hz` apart."""
    start, target = np.asarray(start, float), np.asarray(target, float)
    n = max(2, int(np.ceil(np.linalg.norm(target - start) / speed * rate_hz)) + 1)
    return np.linspace(start, target, n)


def _predicted_output(ilc, model, U: np.ndarray, start: np.ndarray) -> np.ndarray:
    """What this trial's output (N, ny) is expected to be.

    Before any data the learner's own prediction is Y_d (its error model assumes the nominal
    input is tracked), which says nothing about the lag; so the model's response to U from rest
    at the start point `start` (ny,) is used: start + F (U - start). Once a trial has been
    learned from, `ilc.predicted_output(U)` (measured output plus the model's response to the
    input change, or Y_d + F (U - U_nom) + D_hat for K-ILC) is used.
    """
    if int(getattr(ilc, "iteration", 0)) == 0 or not hasattr(ilc, "predicted_output"):
        return start + np.asarray(model.predict(U - start), dtype=float)
    return np.asarray(ilc.predicted_output(U), dtype=float)


def _learner_arrays(ilc) -> dict[str, np.ndarray]:
    out = {}
    d = getattr(ilc, "disturbance", None)
    if d is not None:
        out["D_hat"] = np.asarray(d, dtype=float)
    p = getattr(ilc, "covariance", None)
    if p is not None:
        out["P"] = np.asarray(p, dtype=float)
    return out


def _result_from_row(row) -> TrialResult:
    if isinstance(row, TrialResult):
        return row
    get = row.get if isinstance(row, dict) else lambda k, d=None: getattr(row, k, d)
    um = get("update_ms")
    return TrialResult(
        j=int(get("j")),
        status=str(get("status")),
        e_pos=get("e_pos"),
        e_pos_window=get("e_pos_window"),
        ratio=get("ratio"),
        ratio_window=get("ratio_window"),
        change=get("change"),
        change_window=get("change_window"),
        update_ms=math.nan if um is None else float(um),
    )


def _fmt(x, spec: str, scale: float = 1.0, none: str = "-") -> str:
    return (
        none
        if x is None or (isinstance(x, float) and not math.isfinite(x))
        else format(x * scale, spec)
    )


def _result_line(r: TrialResult) -> str:
    return (
        f"j={r.j:<3d} e_pos={_fmt(r.e_pos, '.4f')} m  ratio={_fmt(r.ratio, '.1f', 100)} %  "
        f"change={_fmt(r.change, '+.1f', 100)} %  update={_fmt(r.update_ms, '.0f')} ms  "
        f"{r.status}"
    )


def result_line(r: TrialResult) -> str:
    """One printable line per trial: j, e_pos, ratio, change, update time, status."""
    return _result_line(r)


def final_table(results: list[TrialResult]) -> str:
    """The campaign's learning table like Table 4.5 of the reference: the whole trajectory
    (shape + splines) and the main shape only, ratio and change in percent."""
    lines = [
        f"{'trajectory':<20}{'j':>4}{'e_pos [m]':>12}{'ratio [%]':>12}{'change [%]':>12}  status",
    ]
    for title, e_key, r_key, c_key in (
        ("shape + splines", "e_pos", "ratio", "change"),
        ("shape only", "e_pos_window", "ratio_window", "change_window"),
    ):
        for i, r in enumerate(results):
            lines.append(
                f"{title if i == 0 else '':<20}{r.j:>4}{_fmt(getattr(r, e_key), '.4f'):>12}"
                f"{_fmt(getattr(r, r_key), '.1f', 100):>12}"
                f"{_fmt(getattr(r, c_key), '+.1f', 100):>12}  {r.status}"
            )
    return "\n".join(lines)


def path_of(session) -> Path | None:
    return None if session is None else Path(session.path)
