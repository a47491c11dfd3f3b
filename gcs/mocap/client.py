"""Motion capture over Zenoh: an asyncio client that subscribes, decodes, converts to NED,
tracks rate and age, records and fans samples out to listeners.

Threading: Zenoh calls the subscriber callback on one of its own threads. There each sample
is stamped with ``time.monotonic()`` (the GCS clock), decoded, stored as ``latest``, appended
to every active :class:`MocapRecorder` (lock-protected lists: recording is lossless even when
the event loop is busy) and handed to the asyncio loop with ``loop.call_soon_threadsafe``,
where listeners run in arrival order. Bad payloads are counted and logged (rate-limited), never
raised.

Plausibility (`gcs.mocap.checks`): every decoded sample is judged in :meth:`MocapClient.ingest`,
the one path every source takes, before it becomes ``latest``, is recorded or reaches a listener
(and so the vehicle). Refused samples are only counted (``stats.bad``, ``rejected``,
``duplicate``, ``late``); a burst of them or a second publisher latches :attr:`MocapClient.alarm`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import zenoh

from gcs.mocap import formats
from gcs.mocap.checks import Limits, Plausibility
from gcs.mocap.zenoh_config import MocapError, read_zenoh_config, zenoh_config

log = logging.getLogger(__name__)
_DELETE = zenoh.SampleKind.DELETE

Listener = Callable[["MocapSample"], object]


class MocapSource(Protocol):
    """A transport other than Zenoh (see gcs.mocap.sources). ``open(client)`` connects
    (blocking, raises MocapError naming what failed) and from then on calls
    ``client.feed(key, payload, attachment, t)`` for every received pose from its own thread;
    ``close()`` stops it; ``describe()`` names it in messages."""

    def open(self, client: MocapClient) -> None: ...
    def close(self) -> None: ...
    def describe(self) -> str: ...


@dataclass(frozen=True, slots=True)
class MocapSample:
    """One pose as the GCS received it.

    ``t`` GCS receive time (``time.monotonic()``, s); ``pos`` (3,) NED [m]; ``q`` (4,) w x y z,
    NED <- FRD; ``t_source`` the source's stamp [s] in its own clock (None if it sent none);
    ``key`` the Zenoh key it arrived on; ``seq`` the rmw_zenoh sequence number if any.
    """

    t: float
    pos: np.ndarray
    q: np.ndarray
    t_source: float | None = None
    key: str = ""
    seq: int | None = None


@dataclass(frozen=True, slots=True)
class MocapTrace:
    """Recorded samples as arrays: ``t`` (M,) GCS monotonic [s], ``pos`` (M, 3) NED [m],
    ``q`` (M, 4) w x y z NED <- FRD, ``t_source`` (M,) source stamps [s] (NaN where none)."""

    t: np.ndarray
    pos: np.ndarray
    q: np.ndarray
    t_source: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def from_samples(cls, samples: Sequence[MocapSample]) -> MocapTrace:
        n = len(samples)
        t = np.fromiter((s.t for s in samples), float, n)
        ts = np.fromiter((np.nan if s.t_source is None else s.t_source for s in samples), float, n)
        pos = np.array([s.pos for s in samples], float).reshape(n, 3)
        q = np.array([s.q for s in samples], float).reshape(n, 4)
        return cls(t, pos, q, ts)


@dataclass(slots=True)
class MocapStats:
    """Counters since ``start()``: ``received`` samples, ``decoded`` poses accepted, ``bad``
    payloads that did not decode or poses not finite / out of bounds, ``rejected`` jumps and
    samples of an unpinned publisher, ``duplicate`` stamps or sequence numbers that did not
    increase, ``late`` stamps outside the window, ``seq_gaps`` samples missing by rmw_zenoh
    sequence number, ``listener_errors`` exceptions raised by listeners."""

    received: int = 0
    decoded: int = 0
    bad: int = 0
    rejected: int = 0
    duplicate: int = 0
    late: int = 0
    seq_gaps: int = 0
    listener_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.__slots__}


class MocapRecorder:
    """Collects every decoded sample from its creation until :meth:`stop` (lossless: appended
    on the Zenoh thread under a lock). Use as a context manager or call ``stop()``."""

    def __init__(self, client: MocapClient) -> None:
        self._client = client
        self._lock = threading.Lock()
        self._samples: list[MocapSample] = []
        self._active = True

    def _append(self, sample: MocapSample) -> None:
        with self._lock:
            if self._active:
                self._samples.append(sample)

    def __len__(self) -> int:
        with self._lock:
            return len(self._samples)

    def samples(self) -> list[MocapSample]:
        """A copy of the samples recorded so far."""
        with self._lock:
            return list(self._samples)

    def stop(self) -> MocapTrace:
        """Stop recording and return the samples as a :class:`MocapTrace`."""
        with self._lock:
            self._active = False
            samples = list(self._samples)
        self._client._remove_recorder(self)
        return MocapTrace.from_samples(samples)

    def __enter__(self) -> MocapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        with self._lock:
            self._active = False
        self._client._remove_recorder(self)


class MocapClient:
    """Subscribe to mocap poses on Zenoh.

    ``endpoints`` Zenoh locators to connect to (e.g. ``["tcp/127.0.0.1:7447"]``); ``key`` key
    expression (wildcards allowed; for ``rmw-zenoh`` the type/hash chunks may be left out);
    ``fmt`` one of :data:`gcs.mocap.formats.FORMATS`; ``frame`` ``"enu"`` (converted to NED) or
    ``"ned"`` (taken as is); ``max_age_s`` the age above which :meth:`is_fresh` is False;
    ``multicast`` enables Zenoh multicast scouting; ``rate_window_s`` sliding window of
    :attr:`rate_hz`; ``connect_timeout_s`` how long :meth:`start` retries connecting;
    ``limits`` what a plausible sample is (`gcs.mocap.checks.Limits`; generic bounds by default);
    ``zenoh_config`` the path of a Zenoh JSON5 file merged under the session's configuration.
    """

    def __init__(
        self,
        endpoints: Sequence[str],
        key: str,
        fmt: str = "ros2-posestamped",
        frame: str = "enu",
        max_age_s: float = 0.1,
        multicast: bool = False,
        *,
        rate_window_s: float = 1.0,
        connect_timeout_s: float = 5.0,
        source: MocapSource | None = None,
        limits: Limits | None = None,
        zenoh_config: str = "",
    ) -> None:
        if isinstance(endpoints, str):
            endpoints = [endpoints]
        self.endpoints = [str(e) for e in endpoints]
        self.source = source  # another transport than Zenoh (gcs.mocap.sources), or None
        if not self.endpoints and not multicast and source is None:
            raise ValueError("endpoints: no Zenoh endpoint given and multicast scouting is off")
        self.fmt = formats.check_format(fmt)
        self.frame = formats.check_frame(frame)
        self.key = key
        self.sub_key = formats.subscription_key(key, fmt)
        if not max_age_s > 0:
            raise ValueError(f"max_age_s: must be > 0 s, got {max_age_s!r}")
        if not rate_window_s > 0:
            raise ValueError(f"rate_window_s: must be > 0 s, got {rate_window_s!r}")
        self.max_age_s = float(max_age_s)
        self.multicast = bool(multicast)
        self.rate_window_s = float(rate_window_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.stats = MocapStats()
        self.plausibility = Plausibility(limits)
        self.zenoh_config_path = str(zenoh_config)
        self.latest: MocapSample | None = None
        self.last_error: str | None = None
        self._lock = threading.Lock()
        self._times: collections.deque[float] = collections.deque()
        self._recorders: list[MocapRecorder] = []
        self._listeners: list[Listener] = []
        self._last_seq: dict[bytes, int] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._session = None
        self._subscriber = None
        self._got_sample: asyncio.Event | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    async def start(self) -> None:
        """Open the Zenoh session (retrying until ``connect_timeout_s``) and subscribe."""
        if self._session is not None:
            return
        self._loop = asyncio.get_running_loop()
        self._got_sample = asyncio.Event()
        await asyncio.to_thread(formats.warm_up, self.fmt)  # not on the first sample
        # -- other sources (gcs.mocap.sources): they call feed() from their own thread --
        if self.source is not None:
            await asyncio.to_thread(self.source.open, self)
            self._session = self.source
            log.info("mocap: %s (%s, %s)", self.source.describe(), self.fmt, self.frame)
            return
        # -- Zenoh --
        base = read_zenoh_config(self.zenoh_config_path) if self.zenoh_config_path else ""
        conf = zenoh_config(self.endpoints, self.multicast, base=base)
        deadline = time.monotonic() + self.connect_timeout_s
        while True:
            try:
                session = await asyncio.to_thread(zenoh.open, conf)
                break
            except zenoh.ZError as exc:
                if time.monotonic() >= deadline:
                    raise MocapError(
                        f"mocap: cannot reach Zenoh at {', '.join(self.endpoints) or 'multicast'}"
                        f" within {self.connect_timeout_s:g} s: {exc}"
                    ) from None
                await asyncio.sleep(0.2)
        try:
            self._subscriber = session.declare_subscriber(self.sub_key, self._on_sample)
        except Exception:
            session.close()
            raise
        self._session = session
        log.info("mocap: subscribed to %r (%s, %s)", self.sub_key, self.fmt, self.frame)

    async def stop(self) -> None:
        """Undeclare the subscriber and close the session (idempotent)."""
        session, sub = self._session, self._subscriber
        self._session = self._subscriber = None
        if session is not None and session is self.source:  # another source than Zenoh
            with contextlib.suppress(Exception):
                await asyncio.to_thread(self.source.close)
            return
        if sub is not None:
            with contextlib.suppress(Exception):
                await asyncio.to_thread(sub.undeclare)
        if session is not None:
            with contextlib.suppress(Exception):
                await asyncio.to_thread(session.close)

    async def __aenter__(self) -> MocapClient:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    @property
    def running(self) -> bool:
        return self._session is not None

    # -- state -------------------------------------------------------------------------------
    @property
    def rate_hz(self) -> float:
        """Receive rate [Hz] over the last ``rate_window_s`` (0 with fewer than 2 samples)."""
        now = time.monotonic()
        with self._lock:
            times = self._times
            while times and times[0] < now - self.rate_window_s:
                times.popleft()
            if len(times) < 2:
                return 0.0
            span = times[-1] - times[0]
            return (len(times) - 1) / span if span > 0 else 0.0

    def age_s(self, now: float | None = None) -> float:
        """Seconds since the latest sample was received (``inf`` before the first)."""
        latest = self.latest
        if latest is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - latest.t

    def is_fresh(self, now: float | None = None) -> bool:
        """True when the latest sample is at most ``max_age_s`` old."""
        return self.age_s(now) <= self.max_age_s

    async def wait_for_sample(self, timeout_s: float) -> MocapSample:
        """Wait until a sample has arrived (returns at once if one has); MocapError on timeout."""
        if self._got_sample is None:
            raise MocapError("mocap: wait_for_sample() before start()")
        try:
            await asyncio.wait_for(self._got_sample.wait(), timeout_s)
        except TimeoutError:
            raise MocapError(
                f"mocap: no valid pose on {self.sub_key!r} within {timeout_s:g} s "
                f"({self.stats.received} received, {self.stats.bad} bad"
                f"{'; last error: ' + self.last_error if self.last_error else ''})"
            ) from None
        assert self.latest is not None
        return self.latest

    @property
    def alarm(self) -> str | None:
        """Why the mocap stream is not trustworthy (a burst of implausible samples, a second
        publisher), latched from the first occurrence; None while all is well."""
        return self.plausibility.alarm

    # -- consumers ---------------------------------------------------------------------------
    def add_listener(self, cb: Listener) -> Callable[[], None]:
        """Call ``cb(sample)`` on the event loop for every sample, in arrival order. Returns a
        function that removes it. Exceptions in ``cb`` are logged and counted."""
        with self._lock:
            self._listeners = [*self._listeners, cb]

        def remove() -> None:
            self.remove_listener(cb)

        return remove

    def remove_listener(self, cb: Listener) -> None:
        with self._lock:
            self._listeners = [x for x in self._listeners if x is not cb]

    def record(self) -> MocapRecorder:
        """Start a lossless recording of every sample from now on."""
        rec = MocapRecorder(self)
        with self._lock:
            self._recorders = [*self._recorders, rec]
        return rec

    def _remove_recorder(self, rec: MocapRecorder) -> None:
        with self._lock:
            self._recorders = [r for r in self._recorders if r is not rec]

    # -- ingest (Zenoh thread) ---------------------------------------------------------------
    def _on_sample(self, zsample) -> None:
        t = time.monotonic()
        try:
            if zsample.kind == _DELETE:  # a publisher undeclaring / deleting: not a pose
                return
            key = str(zsample.key_expr)
            payload = zsample.payload.to_bytes()
            att = zsample.attachment
            info = zsample.source_info
            publisher = None
            if info is not None:
                sid = info.source_id
                publisher = f"{sid.zid}/{sid.eid}"
            self.feed(key, payload, None if att is None else att.to_bytes(), t, publisher=publisher)
        except Exception as exc:  # never let anything escape into Zenoh's thread
            self._bad(f"{type(exc).__name__}: {exc}")

    def feed(
        self,
        key: str,
        payload: bytes,
        attachment: bytes | None,
        t: float,
        *,
        publisher: str | None = None,
    ) -> None:
        """:meth:`ingest` one payload received at GCS time ``t`` (from ``publisher``, where the
        transport names it) and hand the sample to the listeners on the event loop. Called on the
        transport's thread (Zenoh's, or a :class:`MocapSource`'s); bad payloads are counted, never
        raised."""
        try:
            sample = self.ingest(key, payload, attachment, t, publisher=publisher)
        except Exception as exc:  # never let anything escape into the transport's thread
            self._bad(f"{type(exc).__name__}: {exc}")
            return
        if sample is None:
            return
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # loop closed during shutdown
                loop.call_soon_threadsafe(self._dispatch, sample)

    def ingest(
        self,
        key: str,
        payload: bytes,
        attachment: bytes | None,
        t: float,
        *,
        publisher: str | None = None,
    ) -> MocapSample | None:
        """Decode one payload received at GCS time ``t``, judge it (`gcs.mocap.checks`) and
        update state and recorders.

        ``publisher`` identifies the sender where the transport says (Zenoh source info);
        otherwise the rmw_zenoh GID is used. Returns the sample, or None when it is bad or
        implausible (counted in ``stats``). Runs on the Zenoh thread; listeners are dispatched
        separately on the event loop.
        """
        with self._lock:
            self.stats.received += 1
        try:
            raw = formats.decode(self.fmt, key, payload, attachment)
        except formats.DecodeError as exc:
            self._bad(f"{key}: {exc}")
            return None
        if self.frame == "enu":
            pos, q = formats.enu_to_ned(raw.pos, raw.q)
        else:
            pos, q = raw.pos, raw.q
        pos_a, q_a = np.array(pos), np.array(q)
        pos_a.flags.writeable = q_a.flags.writeable = False  # shared by every consumer
        sample = MocapSample(t, pos_a, q_a, raw.t_source, key, raw.seq)
        if publisher is None and raw.gid is not None:
            publisher = raw.gid.hex()
        with self._lock:
            verdict = self.plausibility.judge(t, pos_a, q_a, raw.t_source, publisher, raw.seq)
            if not verdict.ok:
                setattr(self.stats, verdict.kind, getattr(self.stats, verdict.kind) + 1)
                n = self.stats.bad + self.stats.rejected + self.stats.duplicate + self.stats.late
        if not verdict.ok:
            self.last_error = f"{key}: {verdict.kind}: {verdict.why}"
            if n <= 5 or n % 1000 == 0:
                log.warning("mocap: refused sample #%d: %s", n, self.last_error)
            return None
        with self._lock:
            self.stats.decoded += 1
            if raw.seq is not None and raw.gid is not None:
                last = self._last_seq.get(raw.gid)
                if last is not None and raw.seq > last + 1:
                    self.stats.seq_gaps += raw.seq - last - 1
                self._last_seq[raw.gid] = raw.seq
            self.latest = sample
            self._times.append(t)
            while self._times and self._times[0] < t - self.rate_window_s:
                self._times.popleft()
            recorders = self._recorders
        for rec in recorders:
            rec._append(sample)
        return sample

    def reject(self, why: str) -> None:
        """Count and log (rate-limited) data a source received but could not use (e.g. a
        frame without the configured rigid body)."""
        self._bad(why)

    def _bad(self, why: str) -> None:
        with self._lock:
            self.stats.bad += 1
            n = self.stats.bad
        self.last_error = why
        if n <= 5 or n % 1000 == 0:
            log.warning("mocap: bad payload #%d: %s", n, why)

    def _dispatch(self, sample: MocapSample) -> None:
        if self._got_sample is not None and not self._got_sample.is_set():
            self._got_sample.set()
        for cb in self._listeners:
            try:
                cb(sample)
            except Exception:
                self.stats.listener_errors += 1
                if self.stats.listener_errors <= 5:
                    log.exception("mocap: listener %r failed", cb)
