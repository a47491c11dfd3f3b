"""The campaign engine: one learning campaign of trials on one vehicle, for every view.

`Campaign` is the orchestration: connect, preflight (PX4's readiness check, `gcs.px4.checks`),
take-off, trials and their retries, the reaction to every abort (one policy table,
`gcs.engine.safety.policy`), shutdown. `gcs fly` and the TUI are views over it. It exposes async
commands (`connect`, `preflight`, `takeoff`, `run_trial`, `run`, `hold`, `land`, `kill`,
`pause`, `shutdown`), an observable snapshot (`state`) and an event stream (`events`).

The jobs live in their own modules: the setpoint stream in `gcs.engine.flight.pump`, offboard entry,
goto, take-off and landing in `gcs.engine.flight.primitives`, the trial (gate, fly, record, learn,
store) in `gcs.engine.trial`, the monitors in `gcs.engine.safety.monitor`, what the GCS knows about PX4 in
`gcs.px4`. Nothing may block the event loop while flying: a stalled pump or stalled mocap
forwarding trips PX4's failsafes. The learner update runs in a worker thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs.engine.errors import CampaignError, PreflightError, TrialAborted
from gcs.engine.events import EventBus
from gcs.engine.flight.primitives import FlightMixin
from gcs.engine.flight.pump import Program, SetpointPump
from gcs.engine.records import check_resume
from gcs.engine.safety.monitor import FlightMonitor
from gcs.engine.safety.policy import cause_of, policy_for
from gcs.engine.state import CampaignState, GateView, MocapStatus, TrialResult
from gcs.engine.trial import TrialMixin, _result_from_row, final_table, result_line
from gcs.link.vehicle import Vehicle, VehicleError

log = logging.getLogger(__name__)

__all__ = [
    "Campaign", "CampaignError", "PreflightError", "TrialAborted", "final_table", "result_line",
]  # fmt: skip

_Program = Program  # the name the step experiments of gcs.identify use


class Campaign(FlightMixin, TrialMixin):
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
        self.vehicle_limits = None  # mission.limits.VehicleLimits once read from the autopilot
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
        self.pump: SetpointPump | None = None
        self._late_ticks = 0
        self._monitor = FlightMonitor(cfg)
        self._attempts: dict[int, int] = {}  # j -> attempts flown
        self._recording = None  # gcs.mocap.client.MocapRecorder of the running trial
        self._abort_reason: str | None = None
        self._stop_requested = False
        self._offboard_confirmed = False
        self._takeover_pending = False  # an unconfirmed mode change (gcs.link.lock)
        self._takeover_task: asyncio.Future | None = None
        self._mode_doubt: str | None = None  # heartbeats the telemetry contradicts: land
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._current_path: np.ndarray = np.zeros((0, 3))
        self._previous_path: np.ndarray = np.zeros((0, 3))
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
        if tc.yaw == "follow":  # the heading along the desired path (the same every trial)
            series = setpoints.with_yaw(series, setpoints.follow_yaw(
                self.traj, self.grid, tc.stream_rate, tc.max_yaw_rate))  # fmt: skip
        setpoints.check_series(
            series, self.geofence, gf.margin, gf.max_step, max_speed=self.cfg.safety.max_speed,
            start=self.grid.start, max_accel=self.cfg.safety.max_accel,
        )  # fmt: skip
        return series

    def _restore_from_session(self) -> None:
        """Continue a recorded campaign: completed trials, learner state, next input."""
        rows = list(self.session.completed_trials())
        if not rows:
            return
        check_resume(self.session, self.grid)  # never learn from an inconsistent session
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
        from gcs.link.vehicle import VehicleStatus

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
            refused={k: v for k, v in m.stats.as_dict().items() if k in REFUSED},
            alarm=m.alarm,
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
            except Exception as exc:  # e.g. a full disk: said once (the trial write then stops)
                if not getattr(self, "_event_write_failed", False):
                    self._event_write_failed = True
                    log.error("writing events to the session failed: %s", exc)

    # ------------------------------------------------------------------ connect / preflight
    async def connect(self) -> None:
        """Start mocap, connect to the vehicle, start forwarding and monitoring."""
        from gcs.mocap.checks import Limits
        from gcs.mocap.sources import make_client as make_mocap_client

        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self.busy = "connect"
        try:
            self._set_phase("connecting", f"connecting to {self.cfg.vehicle.url}")
            mc = self.cfg.mocap
            # mocap.source: gcs.mocap.sources; every source judged by gcs.mocap.checks
            self.mocap = make_mocap_client(mc, limits=Limits.from_config(self.cfg))
            self.mocap.add_listener(self._on_mocap)
            await self.mocap.start()
            self.vehicle = Vehicle(
                self.cfg.vehicle.url, forward_rate_hz=mc.forward_rate, timestamp=mc.timestamp
            )
            self.vehicle.add_listener(self._on_vehicle)
            await self.vehicle.connect(self.cfg.vehicle.connect_timeout)
            with contextlib.suppress(Exception):
                await self.vehicle.refresh_flight_mode()
            self.events.emit("link", f"autopilot connected on {self.cfg.vehicle.url}")
            await self._apply_vehicle_limits()
            self._set_phase("ready")
        except VehicleError as exc:
            self._set_phase("error", str(exc))
            raise CampaignError(str(exc)) from exc
        finally:
            self.busy = None

    # Limits as constraints (README "Aggressive flight"): MPC_* read from the autopilot bound
    # the learner's du_dt / d2u_dt2 per axis (mission.limits); learner.limits = "config" skips.
    async def _apply_vehicle_limits(self) -> None:
        """Read PX4's limits (MAVSDK Param) and rebuild the learner with them, keeping its
        state. CampaignError if the desired path exceeds them (nothing has flown yet)."""
        from mission.limits import PARAMS, LimitsError, vehicle_limits

        lcfg = self.cfg.learner
        if lcfg.limits != "vehicle":
            return
        params = {}
        for name in PARAMS:
            try:
                params[name] = float(await self.vehicle.get_param(name, float))
            except VehicleError as exc:
                self._warn("limits", f"{name} not read from the autopilot: {exc}")
        try:
            limits = vehicle_limits(lcfg, params, "the autopilot")
            state = self.ilc.state_dict() if int(getattr(self.ilc, "iteration", 0)) else None
            _, ilc = _build_learner(self.cfg, self.grid, None, model=self.model, limits=limits)
        except LimitsError as exc:
            raise CampaignError(f"vehicle limits: {exc}") from exc
        if state is not None:
            ilc.load_state_dict(dict(state))
        self.ilc, self.vehicle_limits = ilc, limits
        self.events.emit("limits", f"input bounded by the vehicle's limits: {limits.describe()}")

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
                lock = self.vehicle.sender_lock if self.vehicle is not None else None
                if lock is None:
                    self._left_offboard(value)
                elif not self._takeover_pending:  # believed once the heartbeats confirm it
                    self._takeover_pending = True
                    self._takeover_task = asyncio.ensure_future(
                        self._confirm_left_offboard(lock, value)
                    )
        elif kind == "impostor":
            self._warn("link", f"MAVLink: {value}")
        elif kind == "armed":
            self.events.emit("vehicle", "armed" if value else "disarmed", armed=bool(value))
        elif kind == "landed_state":
            self.events.emit("vehicle", f"landed state {value}", landed_state=value)
        elif kind == "status_text":
            self.events.emit("vehicle", f"autopilot: {value}")

    def _left_offboard(self, mode: str) -> None:
        """Someone else changed the mode (pilot, failsafe): stop streaming, never fight."""
        self._offboard_confirmed = False
        self.pilot_control = self.phase not in ("land", "landed", "hold")
        self._warn("failsafe", f"vehicle left offboard (mode {mode}): setpoints stopped")
        self.abort_trial(f"vehicle left offboard (mode {mode})")
        self._stop_pump_nowait()

    async def _confirm_left_offboard(self, lock, mode: str) -> None:
        """A mode change nobody here commanded is a pilot or PX4 failsafe only once the
        autopilot's own heartbeats and its telemetry agree (`gcs.engine.safety.takeover`): the
        heartbeats report another mode, and PX4's target (or the position) no longer follows
        the stream. Until then the setpoints keep streaming (PX4 ignores them outside
        offboard). Heartbeats that the telemetry keeps contradicting for DOUBT_LAND_S end the
        flight: the trial aborts and the vehicle lands (cause "mode-unconfirmed")."""
        from gcs.engine.safety import takeover as tk

        t0 = time.monotonic()
        told = False
        try:
            while self._offboard_confirmed and self._pump_task is not None:
                now = time.monotonic()
                beats = lock.recent_beats()
                st = self.vehicle.status
                if tk.heartbeats_left(beats):
                    since = tk.trailing_run(beats)[0][0]
                    follows = tk.follows_stream(
                        self.pump.sent, st, since, now, self.cfg.safety.max_deviation
                    )
                    if follows is False or (follows is None and not math.isfinite(st.t_target)):
                        self._left_offboard(st.flight_mode)  # a target never heard: heartbeats
                        return
                    if follows and not told:
                        told = True
                        self._warn("link", f"flight mode {st.flight_mode} reported by the "
                                   "autopilot's heartbeats, but its position target is still "
                                   "the GCS's setpoint: not believed")  # fmt: skip
                other = [t for t, m in beats if not tk.is_offboard(m)]
                if (
                    beats
                    and tk.is_offboard(beats[-1][1])
                    and (not other or now - other[-1] >= tk.DOUBT_CLEAR_S)
                ):  # OFFBOARD alone for DOUBT_CLEAR_S: an odd heartbeat, not a mode change
                    self._warn("link", f"flight mode {mode} not confirmed: the autopilot "
                               "reports OFFBOARD")  # fmt: skip
                    return
                if now - t0 >= tk.DOUBT_LAND_S:
                    why = (
                        f"mode unconfirmed: heartbeats report {st.flight_mode} for "
                        f"{now - t0:.0f} s but PX4 flies the GCS's setpoints (forged "
                        "heartbeats?): landing"
                    )
                    self._warn("failsafe", why)
                    self._mode_doubt = why  # every flight monitor stops on it
                    self.abort_trial(why)
                    if not self._lock.locked():  # nothing running (hovering idle): land now
                        async with self._busy("land"):
                            await self._after_abort(why)
                    return
                await asyncio.sleep(0.05)
        finally:
            self._takeover_pending = False

    async def _settle_takeover(self, reason: str) -> str:
        """The abort reason once a pending mode change is decided: a trial stopped meanwhile
        (e.g. by the deviation the pilot's own flying causes) was a pilot takeover if the
        heartbeats confirm one, and is handled as such (hand-over, never a return flight)."""
        task = self._takeover_task if self._takeover_pending else None
        if task is not None:
            with contextlib.suppress(Exception):
                await asyncio.shield(task)
        if self.pilot_control and not reason.startswith("vehicle left offboard"):
            mode = self.vehicle.status.flight_mode
            return f"vehicle left offboard (mode {mode}); the trial had stopped: {reason}"
        late = self._mode_doubt
        if late is not None and late != reason:
            return f"{late}; the trial had stopped: {reason}"
        return reason

    async def preflight(self, wait_s: float = 10.0) -> None:
        """Before arming: link, mocap rate and age, PX4's local position (waiting up to
        `wait_s` for them), then PX4's readiness check (`gcs.px4.checks`: the parameters unless
        `safety.px4_checks` is off, the EKF origin, set when missing, the position and attitude
        gaps) and PX4's own "armable". Raises PreflightError with every problem (the check's
        table when it fails)."""
        from gcs.px4.checks import run_check

        self._require_connected()
        deadline = time.monotonic() + wait_s
        while problems := self._preflight_problems():
            if time.monotonic() > deadline:
                msg = "refusing to arm: " + "; ".join(problems)
                table = ""
                if self.vehicle.status.connected:  # the readiness table says why
                    with contextlib.suppress(Exception):
                        rep = await run_check(
                            self.vehicle, self.mocap, self.cfg,
                            params=self.cfg.safety.px4_checks, measure=False,
                        )  # fmt: skip
                        table = rep.table()
                        if rep.problems:
                            msg += "; " + rep.summary()
                self._warn("preflight", msg, table=table)
                raise PreflightError(msg + (f"\n{table}" if table else ""))
            await asyncio.sleep(0.2)
        rep = await run_check(
            self.vehicle, self.mocap, self.cfg, params=self.cfg.safety.px4_checks, measure=False
        )
        for _ in range(3):  # the gaps settle within a second or two of fused mocap
            if rep.ready or not any(r.item in LIVE_ITEMS for r in rep.problems):
                break
            await asyncio.sleep(1.0)
            live = await run_check(self.vehicle, self.mocap, self.cfg, set_origin=False,
                                   params=False, measure=False)  # fmt: skip
            rep.rows = [r for r in rep.rows if r.item not in LIVE_ITEMS] + [
                r for r in live.rows if r.item in LIVE_ITEMS
            ]
        if not rep.ready:
            self._warn("preflight", f"refusing to arm: {rep.summary()}", table=rep.table())
            raise PreflightError(f"refusing to arm: {rep.summary()}\n{rep.table()}")
        for row in rep.rows:
            if row.status == "advice":
                self._warn("preflight", f"{row.item} = {row.value}: advised {row.required}")
        t0 = time.monotonic()
        try:
            await self.vehicle.wait_for(
                lambda s: s.health.get("is_armable", False), 5.0, "the autopilot to be armable"
            )
        except VehicleError:
            reason = self.vehicle.refusal_reason(t0 - 5.0)
            msg = "refusing to arm: the autopilot reports not armable" + (
                f" (autopilot: {reason})" if reason else ""
            )
            self._warn("preflight", msg)
            raise PreflightError(msg) from None
        self.events.emit("preflight", "preflight checks passed", table=rep.table())

    def _preflight_problems(self) -> list[str]:
        problems = []
        st = self.vehicle.status
        sf, mc = self.cfg.safety, self.cfg.mocap
        if not st.connected:
            problems.append("no MAVLink link")
        ms = self._mocap_status()
        if ms.alarm:  # latched (gcs.mocap.checks): never arm on an untrusted stream
            problems.append(f"mocap implausible: {ms.alarm}")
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
                "autopilot has no local position (is mocap forwarded / EKF2 vision on? "
                "`gcs px4 check` shows the parameters)"
            )
        return problems

    def _require_connected(self) -> None:
        if self.vehicle is None or not self.vehicle.status.connected:
            raise CampaignError("not connected to the vehicle")

    # ------------------------------------------------------------------ the setpoint pump
    def _setpoint_ok(
        self, pos: np.ndarray, vel: np.ndarray | None = None, ticks: int = 1
    ) -> str | None:
        """Why `pos` may not follow the last setpoint sent (None: it may)."""
        last = self.pump.last_sent if self.pump is not None else None
        return self._check(last, pos, vel, ticks)

    def _check(self, last, pos, vel, ticks, acc=None) -> str | None:
        """The pump's setpoint check (see `SetpointPump`)."""
        from mission import setpoints

        gf = self.cfg.geofence
        try:
            setpoints.check_setpoint(
                last, pos, self.geofence, gf.margin, gf.max_step * max(1, ticks), vel=vel,
                max_speed=self.cfg.safety.max_speed, acc=acc, max_accel=self.cfg.safety.max_accel,
            )  # fmt: skip
        except setpoints.SetpointError as exc:
            return str(exc)
        return None

    @property
    def _pump_task(self) -> asyncio.Task | None:
        """The running stream's task (None when not streaming)."""
        p = self.pump
        return p._task if p is not None and p.running else None

    @property
    def _hold_pos(self) -> np.ndarray | None:
        return self.pump.hold_pos if self.pump is not None else None

    @_hold_pos.setter
    def _hold_pos(self, value) -> None:
        if self.pump is not None:
            self.pump.hold_pos = None if value is None else np.asarray(value, dtype=float)

    @property
    def _program(self) -> Program | None:
        return self.pump.program if self.pump is not None else None

    @property
    def pump_late_ticks(self) -> int:
        return (self.pump.late_ticks if self.pump is not None else 0) + self._late_ticks

    @pump_late_ticks.setter
    def pump_late_ticks(self, value: int) -> None:
        self._late_ticks = int(value) - (self.pump.late_ticks if self.pump is not None else 0)

    async def _start_pump(self, hold: np.ndarray) -> None:
        if self.pump is None or self.pump.vehicle is not self.vehicle:
            self.pump = SetpointPump(
                self.vehicle, self.cfg.trajectory.stream_rate, self._check,
                on_error=lambda msg: self._warn("link", msg),
            )  # fmt: skip
        await self.pump.start(hold)

    def _stop_pump_nowait(self) -> None:
        if self._yaw_task is not None:
            self._yaw_task.cancel()
            self._yaw_task = None
        if self.pump is not None:
            self.pump.stop_nowait()

    async def _stop_pump(self) -> None:
        self._stop_pump_nowait()
        if self.pump is not None:
            await self.pump.stop()

    async def _run_program(self, prog: Program) -> str | None:
        """Hand `prog` to the pump and wait until it ends; returns its abort reason or None."""
        if self.pump is None or not self.pump.running:
            raise CampaignError("setpoint stream is not running")
        return await self.pump.run(prog)

    # ------------------------------------------------------------------ flight helpers
    def _flight_monitor(self) -> str | None:
        """Reasons to stop whatever is being flown now (None: all well)."""
        if self._abort_reason is not None:
            return self._abort_reason
        if self._mode_doubt is not None:
            return self._mode_doubt
        if self._stop_requested:
            return "interrupted"
        return self._monitor.problem(self.vehicle, self.mocap)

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

    async def _after_abort(self, reason: str, retry: bool = False) -> None:
        """Make the vehicle safe after an abort, as the policy table says for its cause
        (`gcs.engine.safety.policy`). `retry`: the trial will be flown again if the vehicle
        recovers (a link outage then ends hovering in PX4's failsafe mode, not landed)."""
        self._abort_reason = None
        self._monitor.reset()
        cause = cause_of(reason)
        action = policy_for(reason).action
        if action == "wait-link":
            # Stop streaming (setpoints into a dead link only confuse PX4's offboard-loss
            # failsafe when it returns) and command nothing until telemetry flows again.
            await self._stop_pump()
            self.vehicle.release_setpoints()  # MAVSDK's own re-sending too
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
            # still commanding nothing: a heartbeat or two tells what PX4's failsafe chose
            await asyncio.sleep(LINK_SETTLE_S)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.vehicle.refresh_flight_mode(), 3.0)
            st = self.vehicle.status
            self.events.emit(
                "link", f"MAVLink link restored: telemetry flowing (mode {st.flight_mode})",
                mode=st.flight_mode,
            )  # fmt: skip
            if retry and st.armed and st.in_air and self._mocap_pos() is not None:
                self._set_phase("hold", f"recovered in {st.flight_mode}: flying the trial again")
                return
            try:  # whatever PX4 chose (Hold, Land), end on the ground (no-op when landed)
                await self._land("link was lost")
            except CampaignError as exc:
                self._warn("failsafe", f"landing after the link loss failed: {exc}")
            return
        if action == "hand-over":
            await self._stop_pump()
            self.vehicle.release_setpoints()
            self.pilot_control = True
            self._set_phase("pilot", "the vehicle left offboard: not commanding it")
            return
        if action == "land":
            await self._stop_pump()
            self._offboard_confirmed = False
            hold = cause == "mocap" and self.cfg.safety.mocap_loss == "hold"
            if hold and await self._hold_for_mocap():
                return
            try:
                await self._land(reason)
            except CampaignError as exc:
                self._warn("failsafe", f"landing failed: {exc}")
            if cause == "mode-unconfirmed":
                self._mode_doubt = None  # handled: landed
            return
        if action == "stop":
            return
        # return: deviation, refused setpoint, gate timeout, coverage: hover at the start again
        if self._pump_task is not None and self._offboard_confirmed:
            here = self._mocap_pos()
            if here is not None:
                self._hold_pos = here if self._setpoint_ok(here) is None else self._hold_pos
            try:
                await self._goto(np.asarray(self.grid.start, dtype=float))
                self._set_phase("hover", "back at the start point")
            except TrialAborted as exc:
                self._warn("abort", f"could not return to the start point: {exc.reason}")
                if policy_for(exc.reason).action not in ("wait-link", "hand-over"):
                    with contextlib.suppress(CampaignError):
                        await self._land(exc.reason)

    async def _hold_for_mocap(self) -> bool:
        """`safety.mocap_loss = "hold"`: PX4 Hold (its refusal is shown, never swallowed) and
        wait `safety.mocap_recover_s` for mocap; True if it came back."""
        try:
            await self.vehicle.hold()
        except VehicleError as exc:
            self._warn("failsafe", f"mocap lost and {exc}: landing")
            return False
        self._set_phase("hold", "mocap lost: holding")
        deadline = time.monotonic() + self.cfg.safety.mocap_recover_s
        while time.monotonic() < deadline:
            if self._mocap_pos() is not None:
                self.events.emit("mocap", "mocap recovered")
                return True
            await asyncio.sleep(0.05)
        self._warn("failsafe", "mocap did not recover: landing")
        return False

    def _recovered(self) -> bool:
        """The vehicle can fly the trial again: linked, armed, in the air, mocap fresh, no
        pilot in control."""
        if self.vehicle is None:
            return False
        st = self.vehicle.status
        return (
            st.connected and st.armed and st.in_air and not self.pilot_control
            and self._mocap_pos() is not None and self.phase not in ("landed", "killed", "pilot")
        )  # fmt: skip

    def _write_final(self) -> None:
        if self.session is not None:
            from gcs.engine.records import write_final

            with contextlib.suppress(Exception):
                write_final(self.session, self.results)

    @property
    def all_learned(self) -> bool:
        """Every trial of the campaign flown and learned (attempts flown again excepted)."""
        return self.next_j >= self.n_trials and all(
            r.ok or r.status.endswith("(flown again)") for r in self.results
        )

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
        _, ilc = _build_learner(cfg, self.grid, None, model=self.model, limits=self.vehicle_limits)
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
        """Fly the remaining trials (taking off first), then land. A trial stopped by a
        transient cause is flown again (`safety.max_retries`) once the vehicle has recovered.
        Stops early on a stop request, a pause, a pilot taking over or a failsafe that ended
        the flight (never takes off again on its own after one)."""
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
            if not result.ok and result.status.endswith("(flown again)"):
                continue
            if not result.ok and (
                self.phase in ("landed", "land", "hold", "pilot", "link-lost", "killed")
                or policy_for(result.status.removeprefix("aborted: ")).action
                in ("land", "wait-link", "hand-over")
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
                    from gcs.engine.records import write_final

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


LIVE_ITEMS = ("position gap mocap - PX4", "attitude gap mocap - PX4", "PX4 local position",
              "mocap rate at the GCS")  # fmt: skip
"""Rows of the readiness check that may settle by waiting."""
REFUSED = ("bad", "rejected", "duplicate", "late")
"""Mocap counters of refused samples shown to the operator (gcs.mocap.client.MocapStats)."""
LINK_RETURN_S = 30.0
"""Longest wait for the MAVLink link to return after a loss [s]."""
LINK_SETTLE_S = 1.5
"""After the link returns, the GCS waits this long before it commands again [s] (PX4's
heartbeat comes at 1 Hz: its mode is known by then)."""
LINK_FRESH_S = 0.5
"""Telemetry younger than this counts as a working link [s]."""


def _fresh(t: float, max_age_s: float) -> bool:
    """`t` (monotonic s, NaN when never) is at most `max_age_s` old."""
    return math.isfinite(t) and time.monotonic() - t <= max_age_s


def _build_learner(cfg, grid, model_text, model=None, limits=None):
    """The model of the feed-forward mode flown (`trajectory.feedforward`) and the learner,
    bounded by the vehicle's `limits` (`mission.limits.VehicleLimits`) once they are read."""
    from mission import learning

    if model is None:
        model = learning.build_model(cfg, grid, model_text=model_text)
    ilc = learning.build_learner(cfg, model, grid, limits=limits)
    return model, ilc


def path_of(session) -> Path | None:
    return None if session is None else Path(session.path)
