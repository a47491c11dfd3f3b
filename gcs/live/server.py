"""``gcs fly --foxglove [HOST:]PORT`` (and ``gcs tui``, config ``[live] foxglove``): a Foxglove
WebSocket server (the Foxglove SDK's: the Foxglove WebSocket protocol, subprotocol name
``foxglove.sdk.v1`` in SDK 0.30) streaming the
campaign on the topics of `gcs.live.topics`, the same as ``gcs export --mcap`` writes.

What is streamed: every accepted mocap pose (``/mocap/*``, ``/tf``), PX4's estimate and its
position and attitude gaps to mocap (``/px4/*``, by the ``gaps`` function it is given:
`gcs.px4.gaps.estimate_gaps`), every setpoint
the pump sent (``/setpoint/*``), each trial's desired path and input U_j as line strips and
its boundaries (``/trial/*``), the phase, e_pos per trial and every event (``/rosout``,
PX4's events-protocol messages among them as "autopilot: ..." events).

The flight pays nothing for it: the event loop only appends the mocap samples and events to
deques (the listeners, ~1 us each); a thread of its own (`Feed`) drains them at `RATE_HZ`,
reads the pump's and the vehicle's latest values, builds the messages and hands them to the
SDK, yielding the interpreter after each message so the setpoint pump never waits for it.
The SDK's server queues per client and drops the oldest data for a slow one
(``message_backlog_size``); no client, no encoding cost beyond the messages themselves.
Times: wall clock [ns], the GCS's monotonic times shifted by one offset taken at start.
Late viewers get the frames, the paths and the phase again every `REPEAT_S`.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.live.topics import Topics, to_ns

log = logging.getLogger(__name__)

__all__ = ["RATE_HZ", "LiveView", "start_live"]

RATE_HZ = 20.0
"""How often the feed thread drains and publishes [Hz]."""
REPEAT_S = 1.0
"""The frames, the current paths and the phase are published again this often [s]."""
BACKLOG = 4096
"""Messages queued per client before the oldest is dropped (the SDK's server)."""
FEED_NICE = 10
"""The feed thread's nice value (Linux: per thread): the CPU goes to the flight first."""
STOP_GRACE_S = 0.5
"""At stop, viewers get this long to receive the last messages [s]."""
Gaps = Callable[[Any, Any, float], tuple[float, float]]
"""``gaps(mocap_sample, vehicle_status, now)`` -> (position gap [m], attitude gap [deg])."""


class LiveView:
    """The Foxglove server of one campaign (`gcs.engine.campaign.Campaign`) on ``host``:
    ``port``; `start` / `stop` (idempotent). ``port`` the bound port once started."""

    def __init__(self, campaign, host: str = "127.0.0.1", port: int = 8765,
                 gaps: Gaps | None = None) -> None:  # fmt: skip
        self.campaign = campaign
        self.gaps = gaps
        self.host, self.port = host, int(port)
        self.offset = time.time() - time.monotonic()  # GCS monotonic -> wall [s]
        self._samples: collections.deque = collections.deque(maxlen=20000)
        self._events: collections.deque = collections.deque(maxlen=5000)
        self._mocap = None
        self._remove_mocap = None
        self._server = None
        self._topics: Topics | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the server and the feed thread; OSError naming the address when it cannot
        bind."""
        import foxglove

        ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="kilc-gcs", host=self.host, port=self.port, context=ctx,
                message_backlog_size=BACKLOG,
            )  # fmt: skip
        except Exception as exc:  # the SDK raises its own error type
            raise OSError(f"--foxglove {self.host}:{self.port}: cannot serve: {exc}") from None
        self.port = int(self._server.port)
        self._topics = Topics(ctx)
        self._topics.open_all()
        self.campaign.events.add_listener(self._on_event)
        self._attach_mocap()
        self._thread = threading.Thread(target=self._run, name="foxglove-feed", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Publish what is left, stop the thread and the server."""
        self.campaign.events.remove_listener(self._on_event)
        if self._remove_mocap is not None:
            self._remove_mocap()
            self._remove_mocap = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._server is not None:
            if self._topics is not None and self._topics.watched():
                time.sleep(STOP_GRACE_S)  # the last messages reach the viewers
            self._server.stop()
            self._server = None

    # ------------------------------------------------------------- on the event loop
    def _attach_mocap(self) -> None:
        mocap = self.campaign.mocap
        if mocap is not None and mocap is not self._mocap:
            if self._remove_mocap is not None:
                self._remove_mocap()
            self._mocap = mocap
            self._remove_mocap = mocap.add_listener(self._samples.append)

    def _on_event(self, event) -> None:
        """Queue ``event`` (with the grid and U_j at a trial's start: replaced, never mutated,
        so they can be read later from the feed thread)."""
        self._attach_mocap()  # the client exists once connect() started it
        c = self.campaign
        extra = (c.grid, c.U) if event.kind == "trial_start" else None
        self._events.append((event, extra))

    # ------------------------------------------------------------- on the feed thread
    def _run(self) -> None:
        import os

        with contextlib.suppress(OSError, AttributeError):  # below the flight's threads
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), FEED_NICE)
        feed = Feed(self._topics, self.campaign, self.offset, self.gaps)
        period = 1.0 / RATE_HZ
        while not self._stop.wait(period):
            try:
                feed.tick(self._samples, self._events)
            except Exception:
                log.exception("the Foxglove feed failed a tick")
        feed.tick(self._samples, self._events)


class Feed:
    """What the feed thread publishes on ``topics`` for ``campaign``: the queued samples and
    events and the latest setpoints and estimate; ``offset`` GCS monotonic -> wall [s];
    ``gaps`` see `Gaps` (None: NaN)."""

    def __init__(self, topics: Topics, campaign, offset: float, gaps: Gaps | None) -> None:
        self.t, self.c, self.offset, self.gaps = topics, campaign, offset, gaps
        self.last_sp = -np.inf  # time of the last setpoint published [s]
        self.last_vel = 0  # velocities published of the running program
        self.prog = None
        self.last_att = np.nan
        self.last_repeat = -np.inf
        self.paths: tuple | None = None  # (j, desired (N, 3), U_full (N, 3)) of the trial
        self.start_pos: dict[int, np.ndarray] = {}
        self.phase: tuple | None = None

    def ns(self, t: float) -> int:
        return to_ns(t, self.offset)

    def tick(self, samples: collections.deque, events: collections.deque) -> None:
        now = time.monotonic()
        if now - self.last_repeat >= REPEAT_S:
            self.last_repeat = now
            self._repeat(now)
        while samples:
            s = samples.popleft()
            self.t.mocap(self.ns(s.t), s.pos, s.q)
            time.sleep(0)  # yield the interpreter: the pump may be waiting for it
        self._setpoints()
        self._estimate(now)
        while events:
            self._event(*events.popleft())
            time.sleep(0)

    def _repeat(self, now: float) -> None:
        n = self.ns(now)
        self.t.world(n)
        if self.paths is not None:
            self.t.paths(n, *self.paths)
        if self.phase is not None:
            self.t.phase(n, *self.phase)

    def _setpoints(self) -> None:
        pump = self.c.flight.pump
        if pump is None:
            return
        sent = list(pump.sent)  # (t, pos) of the last 2 s
        prog = pump.program
        vel: dict[float, Any] = {}
        if prog is not None and prog.record:
            if prog is not self.prog:
                self.prog, self.last_vel = prog, 0
            k = min(len(prog.sent_t), len(prog.sent_vel))
            vel = dict(zip(prog.sent_t[self.last_vel : k], prog.sent_vel[self.last_vel : k],
                           strict=True))  # fmt: skip
            self.last_vel = k
        for t, pos in sent:
            if t > self.last_sp:
                self.t.setpoint(self.ns(t), pos, vel.get(t))
                self.last_sp = t
                time.sleep(0)

    def _estimate(self, now: float) -> None:
        v, m = self.c.vehicle, self.c.mocap
        if v is None or m is None:
            return
        st = v.status
        if st.t_attitude == self.last_att or not np.isfinite(st.t_attitude):
            return
        self.last_att = st.t_attitude
        gap_m = gap_deg = float("nan")
        if self.gaps is not None:
            gap_m, gap_deg = self.gaps(m.latest, st, now)
        self.t.estimate(self.ns(st.t_attitude), st.position, st.attitude, gap_m, gap_deg)

    def _event(self, e, extra) -> None:
        n = self.ns(e.t)
        if e.kind == "phase":
            self.phase = (str(e.data.get("phase", "")), e.j, e.message)
            self.t.phase(n, *self.phase)
        elif e.kind == "trial_start" and extra is not None and e.j is not None:
            grid, U = extra
            self.paths = (e.j, np.asarray(grid.y_desired_full), grid.full_setpoints(U))
            self.t.paths(n, *self.paths)
            latest = self.c.mocap.latest if self.c.mocap is not None else None
            pos = np.asarray(latest.pos) if latest is not None else np.zeros(3)
            self.start_pos[e.j] = pos
            self.t.boundary(n, e.j, pos, f"trial {e.j} start")
        elif e.kind == "trial_result" and e.j is not None:
            status = str(e.data.get("status", ""))
            pos = self.start_pos.get(e.j, np.zeros(3))
            self.t.boundary(n, e.j, pos, f"trial {e.j} end: {status}")
            self.t.result(n, e.j, e.data.get("e_pos"), e.data.get("ratio"), status)
        self.t.event(n, e.level, e.kind, e.message)


def start_live(campaign, bind: str, gaps: Gaps | None = None) -> LiveView:
    """A started `LiveView` of ``campaign`` on ``bind`` "[HOST:]PORT" (`mission.config.
    parse_bind`: HOST 127.0.0.1 unless given), the estimate's gaps by ``gaps``."""
    from mission.config import parse_bind

    host, port = parse_bind(bind, "live.foxglove")
    view = LiveView(campaign, host, port, gaps)
    view.start()
    return view
