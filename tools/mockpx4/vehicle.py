"""The mock PX4 process: one real-time loop stepping the simulator, answering MAVLink and
publishing mocap over Zenoh.

Threads: the loop (caller's thread) owns every piece of state; the MAVLink receive thread and
Zenoh's callback thread only queue what they receive. The loop sleeps until the earliest of
its absolute deadlines (physics tick, each telemetry stream, the next mocap pose), sends what is
due first, then drains the queues and steps the physics up to the wall clock.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import logging
import math
import os
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import zenoh

from tools.sim import PX4_PARAMS, SimConfig, Simulator, ned_to_enu, q_ned_frd_to_enu_flu
from tools.sim.frames import quat_from_yaw, quat_mul, yaw_of

from .autopilot import Autopilot
from .commander import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Links, parse_setpoint
from .estimator import EV_FRAME_FRD, EV_FRAME_NED
from .faults import Clear, Fault, FaultError, FaultSet, parse_control
from .link import SYSTEM_ID, MavlinkLink, mavlink
from .logs import FlightLogs
from .messages import Messages
from .mocap import control_key, encode_pose_stamped
from .modes import FlightMode
from .params import ParamStore, param_name
from .px4params import AUTOPILOT_PARAMS, SITL_HOVER, ParamTable
from .reboot import RebootMixin
from .shell import CHUNK, MavlinkShell
from .telemetry import (
    AUTOPILOT_VERSION,
    DEFAULT_RATES,
    GPS_GLOBAL_ORIGIN,
    LOCAL_POSITION_NED,
    Scheduler,
)
from .uorb import Topics

log = logging.getLogger("mockpx4")

FORCE_DISARM_MAGIC = 21196

S = mavlink  # MAVLink enums


@dataclass
class Options:
    """What the command line and the TOML config decide."""

    mavlink_out: tuple[str, int] = ("127.0.0.1", 14540)
    zenoh_listen: str = "tcp/127.0.0.1:7447"
    mocap_key: str = "mocap/vehicle/pose"
    mocap_rate: float = 120.0
    seed: int = 0
    sim_config: object = None  # tools.sim.SimConfig
    telemetry: dict[str, float] = field(
        default_factory=lambda: {n: hz for n, (_, hz) in DEFAULT_RATES.items()}
    )
    faults: list[Fault] = field(default_factory=list)
    profile: str = "fresh"  # parameter profile: "fresh" (PX4 defaults) or "lab"
    autopilot_params: dict[str, float] = field(default_factory=dict)  # overrides of the profile
    yaw0: float = 0.0  # initial heading [deg]
    mocap_yaw: float = 0.0  # mocap frame rotated from north [deg]
    body_yaw: float = 0.0  # rigid body's forward axis misdefined by [deg]
    rc: bool = False  # an RC link is present
    px4: str = "1.14"  # the PX4 line followed: "1.14" (release/1.14) or "1.17" (main)


def sitl_sim_config(cfg: SimConfig) -> SimConfig:
    """Profile ``sitl``: SITL's hover noise as turbulence (``px4params.SITL_HOVER``) unless
    the configuration sets some."""
    if any(float(x) != 0.0 for x in cfg.wind.dryden_sigma):
        return cfg
    wind = dataclasses.replace(cfg.wind, dryden_sigma=tuple(SITL_HOVER.wind_sigma))
    return dataclasses.replace(cfg, wind=wind)


def sitl_faults(faults: list[Fault]) -> list[Fault]:
    """Profile ``sitl``: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN denied as PX4 on POSIX does (the
    fault ``deny_reboot``, unless one is given)."""
    if any(f.name == "deny_reboot" for f in faults):
        return list(faults)
    return [Fault("deny_reboot", values={"restart_after": 0.0}), *faults]


def zenoh_config(listen: str) -> zenoh.Config:
    """A peer session listening on ``listen`` with multicast scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class MockVehicle(RebootMixin):
    """The simulated PX4 vehicle (see module docstring). ``run()`` blocks until ``stop``."""

    def __init__(self, opts: Options) -> None:
        self.opts = opts
        cfg = opts.sim_config if opts.sim_config is not None else SimConfig.from_dict({})
        cfg = sitl_sim_config(cfg) if opts.profile == "sitl" else cfg
        self.sim_cfg = cfg
        self.sim = Simulator(cfg, seed=opts.seed)
        self.sim.reset(pos_ned=(0.0, 0.0, 0.0), yaw=math.radians(opts.yaw0))
        self.dt = self.sim.dt
        self.table = ParamTable(opts.profile, opts.autopilot_params)
        specs = {n: s for n, s in PX4_PARAMS.items() if n not in AUTOPILOT_PARAMS}
        specs.update(AUTOPILOT_PARAMS)
        self.params = ParamStore(specs, self._store_get, self._store_set)
        self._mocap_yaw = math.radians(opts.mocap_yaw)
        self._body_yaw = math.radians(opts.body_yaw)
        self.t_gcs_heartbeat = -math.inf  # simulated time of the last GCS HEARTBEAT [s]
        self.t_rc_lost = -math.inf  # since when the RC link is gone [s] (inf: present)
        self._reboot_at: float | None = None  # monotonic time the reboot starts
        self._rebooting = False
        self._rebooting_until = 0.0
        self.reboots = 0
        self._unsaved: dict[str, float] = {}  # written under param_save_fail: the saved value
        self._autosave: dict[str, float] = {}  # written, not yet autosaved: the saved value
        self._save_at: float | None = None  # monotonic time of the scheduled autosave [s]
        self._last_save = -math.inf  # monotonic time of the last autosave [s]
        self._new_autopilot()
        self._gust = np.zeros(3)
        self.faults = FaultSet(sitl_faults(opts.faults) if opts.profile == "sitl" else opts.faults)
        self._faults_on: set[int] = set()
        self.link = MavlinkLink(opts.mavlink_out)
        self.msgs = Messages(self.link.mav, self.ap, self.boot_ms)
        self.logs = FlightLogs(self.link)  # ULog per flight, served over MAVLink (logs.py)
        self.t_boot = time.monotonic()  # time_boot_ms counts from here (reset by a reboot)
        self.control_rx: queue.SimpleQueue = queue.SimpleQueue()
        self.stop = threading.Event()
        self.t0 = time.monotonic()
        self.t_sim_offset = 0.0  # wall time skipped after an overrun [s]
        self.sched = Scheduler()
        self.mocap_sent = 0
        self.mocap_skipped = 0  # frames not sent: the physics had not advanced
        self._mocap_clock = 0.0  # mocap time minus simulated time [s] (grows at a reboot)
        self._mocap_last = -math.inf
        self.mocap_lateness: deque[float] = deque(maxlen=100_000)  # send - deadline [s]
        self.lpn_lateness: deque[float] = deque(maxlen=100_000)
        self.overruns = 0
        self._warned: set[str] = set()
        self._session: zenoh.Session | None = None
        self._pub = None
        self._sub = None

    def _new_autopilot(self) -> None:
        """(Re)start the flight stack on the simulator, as after a boot."""
        lag = SITL_HOVER.lag_s if self.opts.profile == "sitl" else None
        self.ap = Autopilot(self.sim, self.table, self.opts.seed, self.opts.px4, lag)
        self.commander = self.ap.commander
        self.estimator = self.ap.estimator
        self.battery = self.ap.battery
        if hasattr(self, "msgs"):
            self.msgs.ap = self.ap
        self.topics = Topics()  # uORB starts afresh with the flight stack
        self.shell: MavlinkShell | None = None
        self._shown = (self.commander.mode, self.commander.armed)

    def _store_get(self, name: str) -> float:
        return self.table.stored(name) if name in self.table else self.sim.params[name]

    def _store_set(self, name: str, value: float) -> None:
        self._note_unsaved(name)  # the fault param_save_fail (reboot.py)
        if name in self.table:
            if self.table.set(name, value, check_range=False):
                log.info("t=%.3f %s=%g takes effect after a reboot", self.t, name, value)
        else:
            self.sim.set_param(name, value)

    # --- time ----------------------------------------------------------------------------
    def boot_ms(self, now: float | None = None) -> int:
        """time_boot_ms (since the last boot)."""
        now = time.monotonic() if now is None else now
        return int((now - self.t_boot) * 1000) & 0xFFFFFFFF

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return float(self.sim.t)

    def _info_once(self, key: str, text: str, *args) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.info(text, *args)

    def _warn_once(self, key: str, text: str, *args) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(text, *args)

    # --- set up / tear down --------------------------------------------------------------
    def open(self) -> str:
        """Open the UDP link and the Zenoh session; returns the ``ready`` line."""
        zenoh.init_log_from_env_or("error")
        self._session = zenoh.open(zenoh_config(self.opts.zenoh_listen))
        self._pub = self._session.declare_publisher(
            self.opts.mocap_key, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        ckey = control_key(self.opts.mocap_key)
        self._sub = self._session.declare_subscriber(
            ckey, lambda s: self.control_rx.put(s.payload.to_bytes())
        )
        self.link.start()
        now = time.monotonic()
        builders = {
            "HEARTBEAT": self.msgs.heartbeat,
            "SYS_STATUS": self.msgs.sys_status,
            "ATTITUDE": self.msgs.attitude,
            "ATTITUDE_QUATERNION": self.msgs.attitude_quaternion,
            "LOCAL_POSITION_NED": self.msgs.local_position_ned,
            "POSITION_TARGET_LOCAL_NED": self.msgs.position_target_local_ned,
            "BATTERY_STATUS": self.msgs.battery_status,
            "EXTENDED_SYS_STATE": self.msgs.extended_sys_state,
            "HOME_POSITION": self.msgs.home_position,
            "GLOBAL_POSITION_INT": self.msgs.global_position_int,
            "GPS_GLOBAL_ORIGIN": self.msgs.gps_global_origin,
        }
        for name, (msg_id, _) in DEFAULT_RATES.items():
            self.sched.add(name, msg_id, self.opts.telemetry[name], builders[name], now)
        for f in self.faults:
            log.info("fault scheduled: %s", f.describe())
        host, port = self.opts.mavlink_out
        log.info(
            "MAVLink from udp %s:%d to %s:%d; mocap on %r (control %r), %g Hz",
            *self.link.local,
            host,
            port,
            self.opts.mocap_key,
            ckey,
            self.opts.mocap_rate,
        )
        return (
            f"mockpx4 ready mavlink={host}:{port} zenoh={self.opts.zenoh_listen} "
            f"key={self.opts.mocap_key}"
        )

    def lateness_ms(self) -> dict[str, tuple[float, float]]:
        """(p50, p99) of send time minus deadline [ms] for mocap and LOCAL_POSITION_NED."""
        out = {}
        for name, d in (("mocap", self.mocap_lateness), ("LOCAL_POSITION_NED", self.lpn_lateness)):
            if d:
                arr = np.array(d) * 1e3
                out[name] = (float(np.percentile(arr, 50)), float(np.percentile(arr, 99)))
        return out

    def close(self) -> None:
        """Release the socket and the Zenoh session."""
        for name, (p50, p99) in self.lateness_ms().items():
            log.info("%s send lateness: p50 %.3f ms, p99 %.3f ms", name, p50, p99)
        self.link.close()
        self.logs.close()
        for ent in (self._sub, self._pub):
            try:
                if ent is not None:
                    ent.undeclare()
            except Exception:  # already gone with the session
                pass
        if self._session is not None:
            self._session.close()
        log.info(
            "stopped at t=%.2f s: %d MAVLink sent, %d received, %d malformed, %d mocap, "
            "%d overruns, %d mocap frames skipped",
            self.t,
            self.link.sent,
            self.link.received,
            self.link.bad_packets,
            self.mocap_sent,
            self.overruns,
            self.mocap_skipped,
        )

    # --- the loop --------------------------------------------------------------------------
    @staticmethod
    def set_realtime(priority: int = 10) -> bool:
        """SCHED_FIFO for the calling thread and the threads it starts later (call before
        ``open``, so that the receive threads share the priority and cannot hold the GIL
        while preempted); False when not permitted."""
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (AttributeError, OSError) as exc:
            log.info("realtime: SCHED_FIFO not permitted (%s): normal priority", exc)
            return False
        log.info("realtime: SCHED_FIFO priority %d", priority)
        return True

    def run(self) -> None:
        """The real-time loop; returns when ``self.stop`` is set.

        Process-wide settings for a dedicated process: freezes the garbage collector's old
        objects and shortens the GIL switch interval to 0.5 ms.
        """
        dt = self.dt
        # Long-lived objects (numpy, rosbags, pymavlink tables) out of the collector's way, so
        # a full collection cannot stall the loop for milliseconds.
        gc.collect()
        gc.freeze()
        # A thread waiting for the GIL forces a hand-over after this long (default 5 ms).
        sys.setswitchinterval(0.0005)
        mocap_dt = 1.0 / self.opts.mocap_rate if self.opts.mocap_rate > 0 else math.inf
        self.t0 = time.monotonic() - self.t  # simulated time runs with the wall clock from here
        next_phys = time.monotonic()
        next_mocap = next_phys
        self.sched.restart(next_phys)
        while not self.stop.is_set():
            next_send = min(next_mocap, self.sched.next_deadline())
            now = time.monotonic()
            if min(next_phys, next_send) > now:
                time.sleep(min(next_phys, next_send) - now)
                now = time.monotonic()
            if next_mocap <= now:
                self._publish_mocap()
                self.mocap_lateness.append(time.monotonic() - next_mocap)
                next_mocap += mocap_dt
                if next_mocap <= now:
                    next_mocap = now + mocap_dt
            for stream in self.sched.due(now):
                deadline = stream.next - stream.interval
                self.link.send(stream.build())
                if stream.msg_id == LOCAL_POSITION_NED:
                    self.lpn_lateness.append(time.monotonic() - deadline)
            if next_phys <= now:
                behind = self._physics(now, min(next_mocap, self.sched.next_deadline()))
                next_phys = now if behind else next_phys + dt
                if next_phys <= now and not behind:
                    next_phys = now + dt

    def _physics(self, now: float, next_send: float) -> bool:
        """Handle inputs, then step the simulator towards the wall clock and run the commander.

        Steps at least one tick, and more (catching up after a stall) only while they end
        before ``next_send``, so that catching up never delays a telemetry or mocap deadline.
        Returns True while the simulation is still behind the wall clock.
        """
        self._reboot_tick(now)
        t_wall = now - self.t0 - self.t_sim_offset
        self._faults_tick(self.t)
        self._drain_inputs()
        self._shell_tick(now)
        behind = t_wall - self.t
        n = int(behind / self.dt + 1e-9)
        if n > 25:  # more than 0.1 s behind: skip the missed time rather than race
            self.overruns += 1
            self._warn_once("overrun", "physics %.3f s behind the wall clock: skipping", behind)
            self.t_sim_offset += (n - 1) * self.dt
            n = 1
        done = 0
        tick_cost = 0.0
        while done < n:
            t_start = time.monotonic()
            if done and t_start + tick_cost > next_send:
                return True
            self._step_once()
            tick_cost = time.monotonic() - t_start
            done += 1
        return False

    def _links(self) -> Links:
        """RC present (``--rc``, minus the fault rc_loss, after COM_RC_LOSS_T) and GCS
        heartbeats within COM_DL_LOSS_T (rcAndDataLinkCheck.cpp, Commander.cpp)."""
        t = self.t
        p = self.ap.params
        if self.opts.rc and self.faults.active("rc_loss", t) is None:
            self.t_rc_lost = math.inf
        elif self.t_rc_lost == math.inf:
            self.t_rc_lost = t
        rc = t - self.t_rc_lost <= float(p.get("COM_RC_LOSS_T", 0.5))
        gcs = t - self.t_gcs_heartbeat <= float(p.get("COM_DL_LOSS_T", 10))
        return Links(rc=rc, gcs=gcs)

    def _step_once(self) -> None:
        self.ap.links = self._links()
        self.ap.step()
        self.topics.publish("vehicle_local_position")  # EKF2 publishes both each update
        self.topics.publish("vehicle_attitude")
        self._log_tick()
        self._send_notices()
        shown = (self.commander.mode, self.commander.armed)
        if shown != self._shown:  # report mode and arming changes at once, not at the next 1 Hz
            self._shown = shown
            self.link.send(self.msgs.heartbeat())

    def _log_tick(self) -> None:
        """One step of the flight log (tools/mockpx4/logs.py): boot time [us], estimate."""
        if self.commander.armed or self.logs.logging:
            t_us = int((time.monotonic() - self.t_boot) * 1e6)  # boot time, as PX4's logger
            c, est = self.commander, self.ap.est  # PX4 logs its estimate, in the EKF's frame
            self.logs.tick(t_us, c.armed, c.mode.name, est.pos, est.vel, self.ap.attitude_q())

    def _send_notices(self) -> None:
        """The commander's notices (failsafes, arming denials) as STATUSTEXT, as PX4 does."""
        while self.commander.notices:
            severity, text = self.commander.notices.pop(0)
            self.link.send(self.link.mav.statustext_encode(severity, text[:50].encode()))

    @property
    def est_valid(self) -> bool:
        """The local position estimate is valid."""
        return self.ap.est_valid

    # --- faults --------------------------------------------------------------------------
    def _faults_tick(self, t: float) -> None:
        on = set()
        for f in self.faults:
            if f.active(t):
                on.add(id(f))
                if id(f) not in self._faults_on:
                    log.info("t=%.3f fault start: %s", t, f.describe())
            elif id(f) in self._faults_on:
                log.info("t=%.3f fault end: %s", t, f.name)
        self._faults_on = on
        self.link.outage = self._rebooting or self.faults.active("mavlink_outage", t) is not None
        self.commander.deny_offboard = self.faults.active("deny_offboard", t) is not None
        off = self.faults.active("hover_offset", t)
        self.commander.hover_offset = (
            np.array([off.values["n"], off.values["e"], off.values["d"]]) if off else np.zeros(3)
        )
        gust = self.faults.active("wind_gust", t)
        g = np.array([gust.values["n"], gust.values["e"], gust.values["d"]]) if gust else None
        self._set_gust(np.zeros(3) if g is None else g)
        low = self.faults.active("battery_low", t)
        self.battery.override = low.values["level"] if low else None

    def _set_gust(self, g: np.ndarray) -> None:
        if not np.array_equal(g, self._gust):
            self._gust = g
            self.sim.set_wind_gust(g)

    # --- inputs --------------------------------------------------------------------------
    def _drain_inputs(self) -> None:
        while True:
            try:
                payload = self.control_rx.get_nowait()
            except queue.Empty:
                break
            self._handle_control(payload)
        for t_rx, msg in self.link.receive():
            try:
                self._handle(t_rx - self.t0 - self.t_sim_offset, msg)
            except Exception:
                log.exception("error handling %s (ignored)", msg.get_type())

    def _handle_control(self, payload: bytes) -> None:
        try:
            fault = parse_control(payload, self.t)
        except FaultError as exc:
            log.warning("control command rejected: %s", exc)
            return
        if isinstance(fault, Clear):
            self.faults.clear(self.t, fault.name)
            log.info("t=%.3f control: faults cleared: %s", self.t, fault.name or "all")
            self._faults_tick(self.t)
            return
        self.faults.add(fault)
        log.info("t=%.3f control: fault %s", self.t, fault.describe())
        self._faults_tick(self.t)

    def _for_us(self, msg) -> bool:
        return getattr(msg, "target_system", SYSTEM_ID) in (0, SYSTEM_ID)

    def _handle(self, t_rx: float, msg) -> None:
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_us(msg):
                self._command(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._for_us(msg):
                return
            if msg.coordinate_frame != S.MAV_FRAME_LOCAL_NED:
                self._warn_once(
                    f"frame{msg.coordinate_frame}",
                    "setpoint frame %d not supported (only LOCAL_NED)",
                    msg.coordinate_frame,
                )
                return
            if self.faults.active("setpoint_loss", self.t) is not None:
                return
            sp = parse_setpoint(t_rx, msg)
            if sp is None:
                self._warn_once(
                    f"mask{msg.type_mask}", "setpoint type_mask 0x%X sets nothing", msg.type_mask
                )
                return
            self.commander.on_setpoint(sp)
        elif kind == "PARAM_SET":
            if self._for_us(msg):
                self._param_set(msg)
        elif kind == "PARAM_REQUEST_READ":
            if self._for_us(msg):
                self._param_read(msg)
        elif kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg):
                for pv in self.params.all():
                    self._send_param(pv)
        elif kind == "ODOMETRY":
            self._odometry(t_rx, msg)
        elif kind == "VISION_POSITION_ESTIMATE":  # LOCAL_NED, yaw in radians
            self._vision(t_rx, np.array([msg.x, msg.y, msg.z], float), float(msg.yaw), EV_FRAME_NED)
        elif kind == "SERIAL_CONTROL":
            if self._for_us(msg):
                self._serial_control(msg)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.link.send(self.link.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
        elif kind == "PING":
            if msg.target_system == 0:  # a ping request: answer it, addressed to the sender
                self.link.send(
                    self.link.mav.ping_encode(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
        elif kind.startswith("LOG_"):  # the MAVLink log protocol (logs.py)
            self.logs.handle(msg)
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            if self._for_us(msg):
                self._set_origin(msg)
        elif kind == "HEARTBEAT":
            if msg.type == S.MAV_TYPE_GCS or msg.get_srcComponent() == 190:
                self.t_gcs_heartbeat = t_rx
            self._info_once(
                "gcs-hb",
                "first HEARTBEAT from the GCS (sys %d comp %d)",
                msg.get_srcSystem(),
                msg.get_srcComponent(),
            )
        else:
            self._warn_once(f"kind-{kind}", "ignoring %s (not handled by the mock)", kind)

    def _vision(self, t_rx: float, p: np.ndarray, yaw: float | None, frame: str) -> None:
        """A vision sample for EKF2, as published on vehicle_visual_odometry."""
        self.topics.publish("vehicle_visual_odometry")
        if self.estimator.samples == 0:
            log.info("t=%.3f first external vision sample", self.t)
        why = self.ap.add_vision(t_rx, p, yaw, frame)
        if why is not None:
            self._info_once(f"ev-{why}", "t=%.3f vision sample dropped: %s", self.t, why)

    def _odometry(self, t_rx: float, msg) -> None:
        """ODOMETRY as mavlink_receiver.cpp hands it to EKF2: frame LOCAL_NED or LOCAL_FRD,
        estimator VISION or VIO (MOCAP goes to vehicle_mocap_odometry, which EKF2 ignores)."""
        frames = {S.MAV_FRAME_LOCAL_FRD: EV_FRAME_FRD, S.MAV_FRAME_LOCAL_NED: EV_FRAME_NED}
        if msg.frame_id not in frames:
            self._warn_once(
                f"odomframe{msg.frame_id}",
                "ODOMETRY frame_id %d ignored (EKF2 takes LOCAL_FRD/LOCAL_NED)",
                msg.frame_id,
            )
            return
        if msg.estimator_type not in (S.MAV_ESTIMATOR_TYPE_VISION, S.MAV_ESTIMATOR_TYPE_VIO):
            if msg.estimator_type == S.MAV_ESTIMATOR_TYPE_MOCAP:
                self.topics.publish("vehicle_mocap_odometry")
            self._warn_once(
                f"odomest{msg.estimator_type}",
                "ODOMETRY estimator_type %d ignored (EKF2 takes VISION/VIO)",
                msg.estimator_type,
            )
            return
        q = np.array(msg.q, float)
        yaw = yaw_of(q) if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5 else None
        self._vision(t_rx, np.array([msg.x, msg.y, msg.z], float), yaw, frames[msg.frame_id])

    def _serial_control(self, msg) -> None:
        """SERIAL_CONTROL to the MAVLink shell (``shell.py``: mavlink_receiver.cpp
        handle_message_serial_control): device 10 only, replies ignored; the first message
        starts the shell, one without SERIAL_CONTROL_FLAG_RESPOND closes it."""
        if msg.device != S.SERIAL_CONTROL_DEV_SHELL or msg.flags & S.SERIAL_CONTROL_FLAG_REPLY:
            return
        if self.shell is None:
            log.info("t=%.3f starting the MAVLink shell", self.t)
            self.shell = MavlinkShell(self.topics, time.monotonic())
        if msg.count > 0:
            self.shell.write(bytes(msg.data[: min(msg.count, len(msg.data))]))
        if not msg.flags & S.SERIAL_CONTROL_FLAG_RESPOND:
            log.info("t=%.3f stopping the MAVLink shell", self.t)
            self.shell = None

    def _shell_tick(self, now: float) -> None:
        """Run the shell; send one SERIAL_CONTROL (REPLY, device 10, <= 70 bytes) of its output
        per pass, as mavlink_main.cpp does."""
        if self.shell is None:
            return
        self.shell.tick(now)
        if self.shell.available():
            data = self.shell.read()
            padded = list(data) + [0] * (CHUNK - len(data))
            dev, reply = S.SERIAL_CONTROL_DEV_SHELL, S.SERIAL_CONTROL_FLAG_REPLY
            self.link.send(self.link.mav.serial_control_encode(dev, reply, 0, 0, len(data), padded))

    def _set_origin(self, msg) -> None:
        """SET_GPS_GLOBAL_ORIGIN (mavlink_receiver.cpp -> EKF2 setEkfGlobalOrigin), answered
        with GPS_GLOBAL_ORIGIN (streams/GPS_GLOBAL_ORIGIN.hpp sends on a change)."""
        lat, lon, alt = msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3
        if self.ap.set_origin(lat, lon, alt):
            self.link.send(self.msgs.gps_global_origin())  # None (nothing sent) on 1.14
        else:
            log.warning("t=%.3f SET_GPS_GLOBAL_ORIGIN ignored: %r %r %r", self.t, lat, lon, alt)

    # --- parameters ----------------------------------------------------------------------
    def _send_param(self, pv) -> None:
        self.link.send(
            self.link.mav.param_value_encode(
                pv.name.encode("ascii"), pv.wire_value(), pv.ptype, pv.count, pv.index
            )
        )

    def _param_set(self, msg) -> None:
        name = param_name(msg.param_id)
        pv, text = self.params.handle_set(name, msg.param_value, msg.param_type)
        if pv is None or "rejected" in text:
            log.warning("t=%.3f %s", self.t, text)
        else:
            log.info("t=%.3f %s", self.t, text)
        if pv is None:
            return
        if self.faults.active("param_echo_off", self.t):
            log.info("t=%.3f PARAM_VALUE %s not sent (fault param_echo_off)", self.t, name)
            return
        self._send_param(pv)

    def _param_read(self, msg) -> None:
        if msg.param_index >= 0:
            pv = self.params.by_index(msg.param_index)
        else:
            name = param_name(msg.param_id)
            pv = self.params.value(name) if name in self.params else None
        if pv is None:
            self._warn_once(
                f"pr-{msg.param_id}{msg.param_index}",
                "PARAM_REQUEST_READ of unknown %r / index %d",
                msg.param_id,
                msg.param_index,
            )
            return
        self._send_param(pv)

    # --- commands ------------------------------------------------------------------------
    def _ack(self, msg, result: int, text: str = "") -> None:
        self.link.send(
            self.link.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
        level = logging.INFO if result == ACCEPTED else logging.WARNING
        if (
            msg.command not in (S.MAV_CMD_REQUEST_MESSAGE, S.MAV_CMD_SET_MESSAGE_INTERVAL)
            or result != ACCEPTED
        ):
            log.log(level, "t=%.3f COMMAND %d -> result %d %s", self.t, msg.command, result, text)

    def _command(self, msg) -> None:
        """COMMAND_LONG / COMMAND_INT: act and ACK (FAILED if handling raised)."""
        try:
            self._command_unsafe(msg)
        except Exception:
            log.exception("t=%.3f COMMAND %d failed", self.t, msg.command)
            self._ack(msg, FAILED, "error")

    def _command_unsafe(self, msg) -> None:
        c = int(msg.command)
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        cm = self.commander
        if c == S.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = p[0] > 0.5
            force = round(p[1]) == FORCE_DISARM_MAGIC if math.isfinite(p[1]) else False
            result, text = cm.cmd_arm(arm, force)
            self._send_notices()
        elif c == S.MAV_CMD_NAV_TAKEOFF:
            result, text = cm.cmd_takeoff()
        elif c == S.MAV_CMD_NAV_LAND:
            result, text = cm.cmd_land()
        elif c == S.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, text = cm.cmd_rtl()
        elif c == S.MAV_CMD_DO_FLIGHTTERMINATION:
            result, text = cm.cmd_kill() if p[0] > 0.5 else (ACCEPTED, "termination off")
        elif c == S.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            result, text = self._reboot_command(p[0])
        elif c == S.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]):
                result, text = DENIED, "mode parameters not finite"
            elif not int(p[0]) & 1:
                result, text = UNSUPPORTED, "only custom modes"
            else:
                result, text = cm.cmd_set_mode(FlightMode.from_main_sub(p[1], p[2]))
            if result == ACCEPTED:
                self._ack(msg, result, text)
                self._shown = (self.commander.mode, self.commander.armed)
                self.link.send(self.msgs.heartbeat())  # report the mode at once
                return
        elif c == S.MAV_CMD_REQUEST_MESSAGE:
            build = self._requestable(int(p[0])) if math.isfinite(p[0]) else None
            reply = build() if build is not None else None
            if build is None:
                result, text = UNSUPPORTED, f"message {p[0]} not available"
            elif reply is None:  # e.g. HOME_POSITION before there is a global position
                self._info_once(
                    f"nodata{p[0]}", "t=%.3f message %d requested, none yet", self.t, int(p[0])
                )
                self.link.send(
                    self.link.mav.command_ack_encode(
                        msg.command, FAILED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
                return
            else:
                self._ack(msg, ACCEPTED)
                self.link.send(reply)
                return
        elif c == S.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, ACCEPTED)
            self.link.send(self.msgs.autopilot_version())
            return
        elif c == S.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = (
                math.isfinite(p[0])
                and math.isfinite(p[1])
                and self.sched.set_message_interval(int(p[0]), p[1], time.monotonic())
            )
            result, text = (ACCEPTED, "") if ok else (UNSUPPORTED, f"no stream {p[0]}")
        elif c == S.MAV_CMD_GET_MESSAGE_INTERVAL:
            s = self.sched.streams.get(int(p[0])) if math.isfinite(p[0]) else None
            if s is None:
                result, text = UNSUPPORTED, f"no stream {p[0]}"
            else:
                us = -1 if math.isinf(s.interval) else int(s.interval * 1e6)
                self._ack(msg, ACCEPTED)
                self.link.send(self.link.mav.message_interval_encode(s.msg_id, us))
                return
        else:
            result, text = UNSUPPORTED, "unknown command"
        self._ack(msg, result, text)

    def _requestable(self, msg_id: int):
        if msg_id == AUTOPILOT_VERSION:
            return self.msgs.autopilot_version
        if msg_id == GPS_GLOBAL_ORIGIN:
            return self.msgs.gps_global_origin
        s = self.sched.streams.get(msg_id)
        return None if s is None else s.build

    # --- mocap ---------------------------------------------------------------------------
    def mocap_frame(self, p_ned: np.ndarray, q_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose as the mocap system reports it: in its own frame, rotated ``--mocap-yaw``
        from north (a NED-like frame: x forward in the room, z down), of a rigid body whose
        forward axis is misdefined by ``--body-yaw``. (3,), (4,) w x y z."""
        m, b = self._mocap_yaw, self._body_yaw
        if m == 0.0 and b == 0.0:
            return p_ned, q_ned
        c, s_ = math.cos(-m), math.sin(-m)
        p = np.array([c * p_ned[0] - s_ * p_ned[1], s_ * p_ned[0] + c * p_ned[1], p_ned[2]])
        q = quat_mul(quat_mul(quat_from_yaw(-m), q_ned), quat_from_yaw(b))
        return p, q

    def _publish_mocap(self) -> None:
        if self.faults.active("mocap_dropout", self.t):
            return
        pose = self.sim.mocap_pose()
        # The mocap system's own clock: it runs on through an autopilot reboot, and a frame is
        # never sent twice (when the physics has not advanced since the last one, skip it).
        stamp = pose.t + self._mocap_clock
        if stamp <= self._mocap_last:
            self.mocap_skipped += 1
            return
        self._mocap_last = stamp
        p, q = self.mocap_frame(pose.pos, pose.q)
        try:
            self._pub.put(encode_pose_stamped(stamp, ned_to_enu(p), q_ned_frd_to_enu_flu(q)))
            self.mocap_sent += 1
        except Exception as exc:
            self._warn_once("mocap-put", "mocap publish failed: %s", exc)

    # --- telemetry builders --------------------------------------------------------------
