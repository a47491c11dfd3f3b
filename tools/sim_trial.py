"""Learning trials flown in-process on the simulated vehicle, faster than real time.

The same pieces as a `gcs fly` trial, without MAVLink: the mission's trajectory, ILC grid,
setpoint interpolation and checks, initial-state gate and resampling, and the configured learner,
on the physics + PX4-like controller core of `tools.sim` (the plant inside `mockpx4`). Setpoints
are applied at the configured stream rate; "mocap" is sampled at the configured mocap rate with
the simulator's noise model. Nothing here reads clocks or files: time is simulated time.

`SimRig` holds one vehicle (taken off once, hovering between trials as `gcs fly` does by default)
and flies one trial with `fly`; `run_campaign` is the learning loop over trials (a flight's
learning step after each trial, `mission.learning.learning_step`; optional initial-state
correction and initial offsets), reporting each trial to a callback so the caller can store it.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from learner import metrics
from mission.config import Config
from mission.gate import InitialStateGate
from mission.grid import IlcGrid, resample
from mission.learning import learning_step, start_state
from mission.setpoints import (
    Geofence,
    SetpointError,
    SetpointSeries,
    check_series,
    follow_yaw,
    smooth_steps,
    stream_series,
    with_yaw,
)
from tools.sim import SimConfig, Simulator

TAKEOFF_TIMEOUT_S = 30.0
"""Longest simulated time to reach the hover point after take-off [s]."""
IDENT_PERIOD = 0.02
"""Sample period of the identification records [s] (a whole number of controller ticks)."""
TAIL_S = 0.5
"""Hold at the end point this long after the last setpoint, so y(N) is recorded [s]."""


def sim_config(cfg: Config) -> SimConfig:
    """The simulator configuration of a mission config's `[sim]` table."""
    s = cfg.sim
    return SimConfig.from_dict(
        {
            "vehicle": {"preset": s.vehicle},
            "wind": {"steady": list(s.wind_ned), "dryden_sigma": [s.turbulence] * 3},
            "mocap": {
                "pos_std": s.mocap_noise_m,
                "att_std_deg": s.mocap_noise_deg,
                "delay": s.mocap_delay_s,
            },
        }
    )


@dataclass(frozen=True, eq=False)
class FlownTrial:
    """One trial as recorded. Times on the trial clock: 0 when u(0) is sent [s].

    Attributes:
        Y: (N, ny) measured path on the ILC output grid (one-step shift) [m].
        t_mocap, pos_mocap, q_mocap: (M,), (M, 3) NED [m], (M, 4) w x y z mocap samples.
        t_sp, pos_sp: (K,), (K, 3) setpoints applied [s, m]; vel_sp (K, 3) or None [m/s].
        start_pos, start_vel: (3,) measured position [m] / true velocity [m/s] at t = 0.
        gate_s: simulated time spent at the gate before the trial [s].
        status: "ok" or "aborted: <why>".
        setpoint: (3,) NED [m] the setpoint held at the gate.
        gate_t, gate_pos, gate_vel: (G,), (G, 3), (G, 3) the gate's samples of the dwell that
            passed it (trial clock, so t <= 0): mocap position [m], velocity [m/s].
        U: (N, ny) the input flown [m].
    """

    Y: np.ndarray | None
    t_mocap: np.ndarray
    pos_mocap: np.ndarray
    q_mocap: np.ndarray
    t_sp: np.ndarray
    pos_sp: np.ndarray
    vel_sp: np.ndarray | None
    start_pos: np.ndarray
    start_vel: np.ndarray
    gate_s: float
    status: str = "ok"
    setpoint: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gate_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gate_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    gate_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    U: np.ndarray | None = None


class SimRig:
    """One simulated vehicle flying learning trials on one ILC grid.

    Args:
        cfg: the mission configuration (trajectory, gate, geofence, sim tables are used).
        grid: the ILC grid of the trajectory.
        seed: seed of the simulator and of the mocap noise (default `cfg.sim.seed`).
    """

    def __init__(self, cfg: Config, grid: IlcGrid, seed: int | None = None) -> None:
        self.cfg = cfg
        self.grid = grid
        seed = cfg.sim.seed if seed is None else int(seed)
        self.sim = Simulator(sim_config(cfg), seed=seed)
        self.rng = np.random.default_rng([seed, 7])
        self.mocap_period = 1.0 / cfg.sim.mocap_rate
        self.geofence = Geofence.from_config(cfg.geofence)
        self._t_next_mocap = 0.0
        self.yaw: np.ndarray | None = None  # heading series [rad] with trajectory.yaw "follow"
        tcfg = cfg.trajectory
        if tcfg.yaw == "follow":
            from mission.plan import build_trajectory

            csv = Path(tcfg.file).read_text(encoding="utf-8") if tcfg.shape == "csv" else None
            traj = build_trajectory(tcfg, csv)
            self.yaw = follow_yaw(traj, grid, tcfg.stream_rate, tcfg.max_yaw_rate)
        self._takeoff()

    # ------------------------------------------------------------------ flight phases
    def _takeoff(self) -> None:
        hover = np.asarray(self.grid.start, dtype=float)
        self.sim.reset(pos_ned=(hover[0], hover[1], 0.0), yaw=0.0)
        self.sim.arm()
        self.sim.set_target(pos=hover, vel=np.zeros(3))
        t_end = self.sim.state.t + TAKEOFF_TIMEOUT_S
        while self.sim.state.t < t_end:
            self.sim.step(0.1)
            st = self.sim.state
            if np.linalg.norm(st.pos - hover) < 0.05 and np.linalg.norm(st.vel) < 0.05:
                return
        raise RuntimeError("the simulated vehicle did not reach the hover point after take-off")

    def _mocap(self) -> tuple[float, np.ndarray, np.ndarray]:
        m = self.sim.mocap_pose(self.rng)
        return float(m.t), np.asarray(m.pos, dtype=float), np.asarray(m.q, dtype=float)

    def gate(
        self, target: np.ndarray, gust: Sequence[float] | None = None, gust_s: float = 0.0
    ) -> float:
        """Hold `target` (NED) until the initial-state gate passes there; the time it took [s].
        `gust` (3,) NED [m/s]: extra wind during the last `gust_s` s of the dwell (it ends when
        the gate passes). The dwell's samples (t, mocap position, velocity) that passed the
        gate are kept in `gate_window`."""
        g = self.cfg.gate
        gate = InitialStateGate.from_config(g)
        t0 = self.sim.state.t
        gate.reset(t0, target)
        yaw = None if self.yaw is None else float(self.yaw[0])  # turn at rest before the trial
        self.sim.set_target(pos=target, vel=np.zeros(3), yaw=yaw)
        calm = np.array(self.sim.wind.extra, dtype=float)
        window: list[tuple[float, np.ndarray, np.ndarray]] = []
        while True:
            self.sim.step(self.mocap_period)
            t, pos, _ = self._mocap()
            vel = np.array(self.sim.state.vel, dtype=float)
            status = gate.update(self.sim.state.t, pos, vel)
            window = [*window, (t, pos, vel)] if status.inside else []
            if gust is not None:
                blowing = status.inside and 0.0 < status.dwell_left <= gust_s
                self.sim.set_wind_gust(calm + np.asarray(gust, float) if blowing else calm)
            if status.state == "PASS":
                self.sim.set_wind_gust(calm)
                self.gate_window = tuple(np.array(v) for v in zip(*window, strict=True))
                return self.sim.state.t - t0
            if status.state == "TIMEOUT":
                self.sim.set_wind_gust(calm)
                raise RuntimeError(
                    f"gate: no pass within {g.timeout} s (distance {status.distance:.3f} m)"
                )

    def series(self, U: np.ndarray) -> SetpointSeries:
        """The setpoint series of input `U` (N, ny) [m] at `trajectory.stream_rate`, checked
        sample by sample as the GCS checks it before streaming (raises SetpointError)."""
        grid, tcfg = self.grid, self.cfg.trajectory
        series = stream_series(
            grid,
            U,
            tcfg.stream_rate,
            feedforward=tcfg.feedforward,
            interpolation=tcfg.interpolation,
        )
        if self.yaw is not None:
            series = with_yaw(series, self.yaw)
        check_series(
            series,
            self.geofence,
            self.cfg.geofence.margin,
            self.cfg.geofence.max_step,
            max_speed=self.cfg.safety.max_speed,
            start=grid.start,
            max_accel=self.cfg.safety.max_accel,
        )
        return series

    def fly(
        self,
        U: np.ndarray,
        offset: Sequence[float] | None = None,
        wind: Sequence[float] | None = None,
        gust: Sequence[float] | None = None,
        gust_s: float = 0.0,
        at_start: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None = None,
    ) -> FlownTrial:
        """Fly input `U` (N, ny) [m] once: gate at the start point (+ `offset`, NED m), stream
        the setpoints, record mocap, resample onto the grid. `wind` (3,) NED [m/s]: a steady
        extra wind from the start of the gate wait to the end of the trial (a bias the
        position controller's integrator only slowly removes); `gust`, `gust_s`: see `gate`.
        `at_start(setpoint, t, pos)`, called once the gate passed with the dwell's mocap
        samples (trial clock, t <= 0), may return another input to fly (None: `U`), e.g. one
        for the start the dwell shows; if its setpoints are refused, `U` is flown. A setpoint
        series of `U` that fails the mission's checks is not flown (status "aborted: ...", Y
        None)."""
        grid = self.grid
        try:
            series = self.series(U)
        except SetpointError as exc:
            return _aborted(f"aborted: setpoints refused: {exc}")
        target = np.asarray(grid.start, dtype=float)
        if offset is not None:
            target = target + np.asarray(offset, dtype=float)
        if wind is not None:
            self.sim.set_wind_gust(np.asarray(wind, dtype=float))
        gate_s = self.gate(target, gust, gust_s)
        t0 = self.sim.state.t
        g_t, g_pos, g_vel = self.gate_window
        if at_start is not None:
            U_start = at_start(target, g_t - t0, g_pos)
            if U_start is not None:
                with contextlib.suppress(SetpointError):  # refused: fly U, as the GCS does
                    series, U = self.series(U_start), U_start
        start_pos = self._mocap()[1]
        start_vel = np.array(self.sim.state.vel, dtype=float)
        t_sp = np.asarray(series.t, dtype=float)
        pos_sp = np.asarray(series.pos, dtype=float)
        vel_sp = None if series.vel is None else np.asarray(series.vel, dtype=float)
        acc_sp = None if series.acc is None else np.asarray(series.acc, dtype=float)
        yaw_sp = None if series.yaw is None else np.asarray(series.yaw, dtype=float)
        t_end = float(t_sp[-1]) + grid.dt + TAIL_S
        # event times on the trial clock: setpoint changes and mocap samples
        n_mocap = int(np.floor(t_end / self.mocap_period)) + 1
        t_mocap_grid = np.arange(n_mocap) * self.mocap_period
        events = np.union1d(t_sp[t_sp <= t_end], t_mocap_grid)
        sp_index = np.searchsorted(t_sp, events, side="right") - 1
        mocap_at = np.isin(events, t_mocap_grid)
        ts, ps, qs = [], [], []
        last_sp = -1
        for e, i_sp, is_mocap in zip(events, sp_index, mocap_at, strict=True):
            now = self.sim.state.t - t0
            if e > now + 1e-9:
                self.sim.step(float(e - now))
            if i_sp != last_sp and i_sp >= 0:
                vel = None if vel_sp is None else vel_sp[i_sp]
                acc = None if acc_sp is None else acc_sp[i_sp]
                yaw = None if yaw_sp is None else float(yaw_sp[i_sp])
                self.sim.set_target(pos=pos_sp[i_sp], vel=vel, acc=acc, yaw=yaw)
                last_sp = int(i_sp)
            if is_mocap:
                t, p, q = self._mocap()
                ts.append(t - t0)
                ps.append(p)
                qs.append(q)
        t_m, p_m, q_m = np.array(ts), np.array(ps), np.array(qs)
        Y = resample(t_m, p_m, grid, max_gap=max(0.1, 3 * self.mocap_period))
        hold = np.asarray(grid.y_desired_full[-1], dtype=float)
        self.sim.set_target(pos=hold, vel=np.zeros(3), yaw=None if yaw_sp is None else yaw_sp[-1])
        self.sim.set_wind_gust(np.zeros(3))
        return FlownTrial(
            Y, t_m, p_m, q_m, t_sp, pos_sp, vel_sp, start_pos, start_vel, float(gate_s),
            setpoint=target, gate_t=g_t - t0, gate_pos=g_pos, gate_vel=g_vel, U=U,
        )  # fmt: skip


def _aborted(status: str) -> FlownTrial:
    z1, z3 = np.zeros(0), np.zeros((0, 3))
    return FlownTrial(
        None, z1, z3, np.zeros((0, 4)), z1, z3, None, np.zeros(3), np.zeros(3), 0.0, status
    )


# ---------------------------------------------------------------------- the learning loop
@dataclass(frozen=True)
class CampaignOptions:
    """What a simulated learning campaign does beyond the mission config.

    Attributes:
        iterations: trials to fly after j = 0 (the campaign flies iterations + 1 trials).
        initial_offset: largest random initial offset from the start point [m] (0: none). Each
            trial's offset is uniform in direction, radius uniform in [0, initial_offset], on
            the learning axes only.
        floor_trials: after learning, fly the final input this many more times without
            updating (2: the non-repetitive floor of "flying the same input twice").
        U0: initial input (N, ny) [m] instead of the learner's `initial_input()` (e.g. a
            correction carried over from another speed).
        seed: seed of the simulator, mocap noise and offsets (default `cfg.sim.seed`).
        bias_wind: speed [m/s] of a steady extra wind, horizontal in a random direction each
            learning trial, from the start of the gate wait to the end of the trial (0: none):
            start offsets from a bias, with the setpoint at the start point.
        bias_fixed: the bias wind blows from one direction (drawn once) in every trial, the
            floor trials too: a constant bias, hence a repeating start offset.
        gust: speed [m/s] of a horizontal gust in a random direction each learning trial
            during the last `gust_s` [s] of the gate's dwell (0: none): start offsets and
            velocities from a gust, with the setpoint at the start point.
    """

    iterations: int = 25
    initial_offset: float = 0.0
    floor_trials: int = 2
    U0: np.ndarray | None = field(default=None, repr=False)
    seed: int | None = None
    bias_wind: float = 0.0
    bias_fixed: bool = False
    gust: float = 0.0
    gust_s: float = 0.5


@dataclass
class TrialOutcome:
    """One trial of a campaign: j, the input flown U (N, ny) [m], the flight, e_pos [m] (whole
    trajectory and figure-eight window), the learning step's time [ms] (update and check), the
    initial offset (3,) NED [m], the start state x0 (nx,) the update used (None: from rest), the
    learner state after the step, the next input U_next (N, ny) [m] (None: not learned from),
    and `note`: why the step kept U_j ("" when it learned; `mission.learning.LearningStep`)."""

    j: int
    U: np.ndarray
    flight: FlownTrial
    e_pos: float
    e_pos_window: float
    update_ms: float
    offset: np.ndarray
    x0: np.ndarray | None
    learner_state: dict[str, np.ndarray]
    U_next: np.ndarray | None
    floor: bool = False
    note: str = ""


def run_campaign(
    cfg: Config,
    grid: IlcGrid,
    model: Any,
    learner: Any,
    options: CampaignOptions,
    on_trial: Callable[[TrialOutcome], None] | None = None,
) -> list[TrialOutcome]:
    """Fly ``options.iterations + 1`` learning trials (then ``floor_trials`` repeats of the final
    input) and return every trial. `learner` is the configured algorithm (as `gcs fly` builds
    it); an aborted trial is not learned from and the same input is flown again. Each learning
    step is a flight's (`mission.learning.learning_step`, checked by `SimRig.series`): an update
    that fails or whose input's setpoints are refused keeps U_j with the learner's state rolled
    back, and says why in `TrialOutcome.note`."""
    seed = cfg.sim.seed if options.seed is None else int(options.seed)
    rig = SimRig(cfg, grid, seed=seed)
    rng = np.random.default_rng([seed, 11])
    rng_wind = np.random.default_rng([seed, 13])
    bias_angle = np.random.default_rng([seed, 17]).uniform(0.0, 2 * np.pi)  # a fixed bias
    U = learner.initial_input() if options.U0 is None else grid.check_signal("U0", options.U0)
    out: list[TrialOutcome] = []
    n_learn = options.iterations + 1
    correct = cfg.learner.initial_state_correction and hasattr(learner, "input_for_start")
    for j in range(n_learn + options.floor_trials):
        learning = j < n_learn
        U_flown = U
        offset = np.zeros(3)
        if options.initial_offset > 0 and learning:
            d = rng.standard_normal(len(grid.axes))
            d /= np.linalg.norm(d)
            offset[list(grid.axes)] = d * options.initial_offset * rng.uniform()
        wind = gust = None
        if learning and (options.bias_wind > 0 or options.gust > 0):
            a, b = rng_wind.uniform(0.0, 2 * np.pi, 2)
            a = bias_angle if options.bias_fixed else a
            wind = options.bias_wind * np.array([np.cos(a), np.sin(a), 0.0])
            gust = options.gust * np.array([np.cos(b), np.sin(b), 0.0])
        elif options.bias_fixed and options.bias_wind > 0:  # a constant bias stays
            wind = options.bias_wind * np.array([np.cos(bias_angle), np.sin(bias_angle), 0.0])
        starts: list[np.ndarray] = []

        def at_start(setpoint, t, pos, starts=starts):
            # from the dwell's mocap alone, as a campaign (`gcs.engine.trial`) takes it
            starts.append(start_state(model, grid, setpoint, t, pos, t_start=0.0))
            return learner.input_for_start(starts[0]) if correct else None

        flight = rig.fly(U, offset, wind, gust, options.gust_s, at_start)
        if flight.Y is None:
            e = ew = float("nan")
        else:
            e = metrics.position_error(flight.Y, grid.y_desired)
            ew = metrics.position_error(flight.Y, grid.y_desired, window=grid.window_mask)
        x0 = None
        U_next: np.ndarray | None = None
        ms = 0.0
        note = ""
        if flight.U is not None:
            U_flown = flight.U
        if learning and flight.Y is not None:
            x0 = starts[0] if correct else None
            t0 = time.perf_counter()
            step = learning_step(learner, U_flown, flight.Y, x0=x0, check=rig.series, j=j)
            ms = 1e3 * (time.perf_counter() - t0)
            U_next, note = step.U_next, step.note
        outcome = TrialOutcome(
            j, U_flown, flight, e, ew, ms, offset, x0, learner.state_dict(), U_next,
            floor=not learning, note=note,
        )  # fmt: skip
        out.append(outcome)
        if on_trial is not None:
            on_trial(outcome)
        if U_next is not None:
            U = U_next
    return out


# ---------------------------------------------------------------------- identification
def identify_model(
    cfg: Config,
    seed: int | None = None,
    amplitude: float = 0.5,
    duration: float = 5.0,
    structure: str | None = None,
    ramp: float = 1.0,
) -> Any:
    """Identify the closed loop setpoint -> position per NED axis on the simulator, in the
    feed-forward mode of `cfg.trajectory.feedforward`, as `gcs identify --sim` does on the mock.

    Position only ("none"): from hover, a position step of `amplitude` [m] on each axis in turn
    (then back), mocap recorded every `IDENT_PERIOD` s for `duration` [s] per step, structure
    "second". With feed-forward: the same steps as quintic ramps of `ramp` s sent with their
    exact derivatives (`mission.setpoints.smooth_steps`), structure "third" (the feed-forward
    adds a zero). Fitted with `learner.identification.fit_axis` (both steps of an axis as two
    segments). Returns a `mission.model_file.ModelFile` (source "sim identification", meta
    feedforward = the mode)."""
    from learner.identification import fit_axis
    from mission.model_file import AXIS_NAMES, ModelFile
    from mission.plan import build_grid

    mode = cfg.trajectory.feedforward
    if structure is None:
        structure = "second" if mode == "none" else "third"
    _, grid = build_grid(cfg)
    rig = SimRig(cfg, grid, seed=seed)
    hover = np.asarray(grid.start, dtype=float)
    rate = 1.0 / IDENT_PERIOD
    fits = {}
    for axis, name in enumerate(AXIS_NAMES):
        segs_t, segs_u, segs_y = [], [], []
        for sign in (1.0, -1.0):
            base = hover.copy()
            rig.gate(base)
            if mode == "none":
                n = round(duration * rate)
                u = np.concatenate([[0.0], np.full(n, sign * amplitude)])
                pos = np.tile(base, (n + 1, 1))
                pos[:, axis] += u
                vel = acc = None
            else:
                sp = smooth_steps(base, axis, [sign * amplitude], ramp, duration, rate, mode,
                                  pre=IDENT_PERIOD)  # fmt: skip
                pos, vel, acc = sp.pos, sp.vel, sp.acc
                u = pos[:, axis] - base[axis]
            t0 = rig.sim.state.t
            ts, ys = [0.0], [rig._mocap()[1][axis] - base[axis]]
            for k in range(1, u.size):
                rig.sim.set_target(
                    pos=pos[k - 1] if mode != "none" else pos[k],
                    vel=np.zeros(3) if vel is None else vel[k - 1],
                    acc=None if acc is None else acc[k - 1],
                )
                rig.sim.step(IDENT_PERIOD)
                t, p, _ = rig._mocap()
                ts.append(round((t - t0) / IDENT_PERIOD) * IDENT_PERIOD)
                ys.append(p[axis] - base[axis])
            rig.sim.set_target(pos=base + 0.0, vel=np.zeros(3))
            segs_t.append(np.array(ts))
            segs_u.append(u)
            segs_y.append(np.array(ys))
        n = min(len(s) for s in segs_t)
        fits[name] = fit_axis(
            [s[:n] for s in segs_t],
            [s[:n] for s in segs_u],
            [s[:n] for s in segs_y],
            structure=structure,
        )
    meta = {"source": "sim identification (tools.sim_trial)", "feedforward": mode}
    return ModelFile.from_fits(fits, meta=meta)


def vehicle_params(cfg: Config) -> dict[str, float]:
    """The PX4 parameters of the simulated vehicle of `cfg` (name -> value), as the mock would
    answer them over MAVLink (e.g. the MPC_* limits of `mission.limits`)."""
    return dict(Simulator(sim_config(cfg), seed=0).params)
