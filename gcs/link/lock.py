"""Sender lock for a MAVLink link: only the autopilot first heard is believed.

MAVLink 1/2 carries no sender authentication (unless signed, which MAVSDK 4 cannot do; see the
README's "Security"), and MAVSDK answers and streams to every address that sends it packets of
a known system id. :class:`SenderLock` sits between the network and MAVSDK: it opens the link
of the configured URL itself (`gcs.link.transports`: ``udpin://``, ``udpout://``, ``tcpout://``,
``serial://``) and relays it to MAVSDK over a loopback UDP socket (MAVSDK connects with
``udpout://127.0.0.1:PORT``). Two locks:

- the address: on ``udpin://`` the first address that sends a HEARTBEAT of an autopilot (not a
  ground station, MAV_TYPE_GCS = 6) is locked; on ``udpout://`` only the URL's address is
  believed; on TCP and serial the link is point-to-point and is the address. Datagrams from
  any other address are dropped and counted: ``impostors`` when they claim the locked system
  id, ``others`` for other senders. MAVSDK's datagrams go to the locked address only.
- the component: within the locked address the first autopilot heard (system id, component
  id) is locked; another component of that system whose HEARTBEAT claims to be an autopilot
  (autopilot field not MAV_AUTOPILOT_INVALID = 8, not a GCS) is an impostor: its frames are
  dropped and counted (``impostors``); other components (a camera, a gimbal) pass.
- a second autopilot: an autopilot's HEARTBEAT from another system id (a second vehicle or
  SITL instance sending to the same port, or behind the same router), or from another address
  claiming the locked system, is recorded in ``autopilots`` (system id, sender) and reported
  once (``on_other``); frames of another system id that has claimed to be an autopilot are
  dropped, from any address, so MAVSDK only ever sees the locked one. `Vehicle.connect`
  refuses a link on which a second autopilot was heard while connecting.

Other ground stations (`vehicle.forward`, `gcs.link.relay.StationRelay`) get every frame of the
locked autopilot that passes these checks; what they send goes to the autopilot only (never to
MAVSDK), reads only unless they may command. Their sockets are in the same select loop.

The locked autopilot's HEARTBEAT custom modes are kept (``modes``, one per heartbeat) for the
pilot-takeover check (`gcs.engine.safety.takeover`).

MAVLink framing (mavlink.io, "Packet serialization"): v2 starts 0xFD, len, incompat, compat,
seq, sysid, compid, msgid (3 bytes, little endian), payload, CRC (2), signature (13 when
incompat & 1); v1 starts 0xFE, len, seq, sysid, compid, msgid, payload, CRC (2). HEARTBEAT
(msgid 0) payload: custom_mode uint32, type, autopilot, base_mode, system_status,
mavlink_version (v2 may truncate trailing zero bytes). Frames are split by their headers;
MAVSDK checks their CRC.

Runs on its own thread with blocking calls, so a busy event loop never delays the link.
"""

from __future__ import annotations

import collections
import logging
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from gcs.link.transports import parse_url

if TYPE_CHECKING:
    from gcs.link.relay import StationRelay

__all__ = ["LockStats", "SenderLock", "lockable", "parse_udpin"]

log = logging.getLogger(__name__)

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MODES_KEPT = 32
MAX_FRAME = 280  # v2: 10 + 255 + 2 + 13

Frame = tuple[int, int, int, bytes, bytes]
"""(sysid, compid, msgid, payload, frame bytes) of one MAVLink frame."""


def parse_udpin(url: str) -> tuple[str, int] | None:
    """(host, port) of a ``udpin://host:port`` URL, None for any other URL."""
    spec = parse_url(url) if url.startswith("udpin://") else None
    return None if spec is None else (spec.host, spec.port)


def lockable(url: str) -> bool:
    """Whether the sender lock can relay `url` (ValueError names a malformed one)."""
    return parse_url(url) is not None


def split(data: bytes) -> tuple[list[Frame], bytes]:
    """The whole MAVLink frames in `data` as (sysid, compid, msgid, payload, frame bytes), and
    the bytes of an unfinished last frame (kept for the next read of a stream). Bytes before a
    start marker are skipped."""
    out: list[Frame] = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic not in (0xFD, 0xFE):
            i += 1
            continue
        if i + 2 > n:
            break
        plen = data[i + 1]
        if magic == 0xFD:
            head, size = 10, 10 + plen + 2
            if i + 3 <= n and data[i + 2] & 1:
                size += 13
        else:
            head, size = 6, 6 + plen + 2
        if i + max(size, head) > n:
            break
        if magic == 0xFD:
            sysid, compid = data[i + 5], data[i + 6]
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        else:
            sysid, compid, msgid = data[i + 3], data[i + 4], data[i + 5]
        frame = data[i : i + size]
        out.append((sysid, compid, msgid, frame[head : head + plen], frame))
        i += size
    return out, data[i:]


def frames(data: bytes) -> Iterator[tuple[int, int, int, bytes]]:
    """(sysid, compid, msgid, payload) of each whole MAVLink frame in a datagram."""
    for sysid, compid, msgid, payload, _ in split(data)[0]:
        yield sysid, compid, msgid, payload


MAV_STATE_FLIGHT_TERMINATION = 7
"""HEARTBEAT system_status PX4 sends in Termination and lockdown (`src/modules/mavlink/streams/
HEARTBEAT.hpp`: force_failsafe, lockdown, manual_lockdown or NAVIGATION_STATE_TERMINATION)."""


def system_status(payload: bytes) -> int:
    """The system_status (MAV_STATE) of a HEARTBEAT payload."""
    return payload.ljust(9, b"\0")[7]


def heartbeat(payload: bytes) -> tuple[int, int, int]:
    """(custom_mode, type, autopilot) of a HEARTBEAT payload (zero-padded as MAVLink 2
    truncates)."""
    p = payload.ljust(9, b"\0")
    custom_mode, mav_type, autopilot = struct.unpack_from("<IBB", p)
    return custom_mode, mav_type, autopilot


def _is_autopilot(payload: bytes) -> bool:
    """Whether a HEARTBEAT payload is an autopilot's (neither a GCS nor MAV_AUTOPILOT_INVALID)."""
    _, mav_type, autopilot = heartbeat(payload)
    return mav_type != MAV_TYPE_GCS and autopilot != MAV_AUTOPILOT_INVALID


@dataclass
class LockStats:
    """``locked`` the autopilot's address ((host, port), or the link's name on a
    point-to-point link) or None; ``sysid``, ``compid`` its ids; ``heartbeats`` its
    heartbeats relayed; ``impostors`` datagrams
    or frames dropped as claiming to be it; ``others`` datagrams of other senders;
    ``impostor_addrs`` the addresses, ``impostor_components`` the (sysid, compid) seen;
    ``modes`` (t monotonic [s], custom_mode) of the autopilot's latest heartbeats;
    ``t_locked`` when the lock was taken (monotonic [s]); ``autopilots`` {(sysid, sender):
    t monotonic [s] first heard} of every other autopilot heard (see the module docstring)."""

    locked: object = None
    sysid: int | None = None
    compid: int | None = None
    heartbeats: int = 0
    system_status: int = 0  # MAV_STATE of the autopilot's latest heartbeat
    impostors: int = 0
    others: int = 0
    impostor_addrs: set = field(default_factory=set)
    impostor_components: set = field(default_factory=set)
    modes: collections.deque = field(default_factory=lambda: collections.deque(maxlen=MODES_KEPT))
    t_locked: float = math.nan
    autopilots: dict = field(default_factory=dict)


class SenderLock:
    """The relay (see the module docstring). ``start()`` returns the URL MAVSDK must use
    instead of ``url``; ``close()`` stops it. ``on_impostor(addr, sysid)`` is called (on the
    relay thread) for the first datagram of each impostor address or component (``addr`` then
    names the link and the component); ``on_other(sender, sysid)`` likewise for the first
    HEARTBEAT of each other autopilot (another system id). ``relay``: the other ground stations
    (`gcs.link.relay`), opened by ``start()`` and closed by ``close()``."""

    def __init__(
        self,
        url: str,
        on_impostor: Callable[[str, int], None] | None = None,
        on_other: Callable[[str, int], None] | None = None,
        relay: StationRelay | None = None,
    ) -> None:
        spec = parse_url(url)
        if spec is None:
            raise ValueError(f"url: the sender lock cannot relay {url!r}")
        self.spec = spec
        self.stats = LockStats()
        self.on_impostor = on_impostor
        self.on_other = on_other
        self._dropped_systems: set[int] = set()
        self._link = None
        self._inner: socket.socket | None = None
        self._mavsdk_addr: tuple[str, int] | None = None
        self._mavsdk_sysid: int | None = None  # MAVSDK's own system id, from its first frame
        self.relay = relay
        self._rest = b""
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.inner_url = ""

    def start(self) -> str:
        """Open the link (OSError naming the URL) and start relaying."""
        from gcs.link.transports import open_link

        self._link = open_link(self.spec)
        if self.relay is not None:
            try:
                self.relay.open()
            except OSError:
                self._link.close()
                raise
        inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        inner.bind(("127.0.0.1", 0))
        self._inner = inner
        self._thread = threading.Thread(target=self._run, name="mavlink-lock", daemon=True)
        self._thread.start()
        self.inner_url = f"udpout://127.0.0.1:{inner.getsockname()[1]}"
        return self.inner_url

    def close(self) -> None:
        """Stop relaying and close the link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._link is not None:
            self._link.close()
        if self._inner is not None:
            self._inner.close()
        if self.relay is not None:
            self.relay.close()

    # -- relay thread ------------------------------------------------------------------------
    def _run(self) -> None:
        """Relay between the link and MAVSDK's loopback socket until closed."""
        link, inner = self._link, self._inner
        relay = self.relay
        stations = relay.fds() if relay is not None else []
        while not self._stop.is_set():
            fd = link.fileno()
            waiting = [inner, *stations] if fd is None else [inner, fd, *stations]
            try:
                ready, _, _ = select.select(waiting, [], [], 0.2)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            for r in ready:
                if r is inner:
                    try:
                        data, addr = inner.recvfrom(65535)
                    except OSError:
                        continue
                    self._mavsdk_addr = addr  # MAVSDK speaks first (udpout)
                    if self._mavsdk_sysid is None:
                        self._mavsdk_sysid = next((f[0] for f in split(data)[0]), None)
                    if self.stats.locked is not None or link.fixed is not None:
                        link.write(data)
                    continue
                if r != fd:
                    self._from_station(r)
                    continue
                try:
                    chunks = link.read()
                except OSError:
                    continue
                for data, addr in chunks:
                    out = self._accept(data, addr, link.stream)
                    if out and self._mavsdk_addr is not None:
                        inner.sendto(out, self._mavsdk_addr)
                    if out and relay is not None:
                        relay.send(out)

    def _from_station(self, fd: int) -> None:
        """One datagram of a ground station: what the relay admits goes to the autopilot (once
        locked), never to MAVSDK."""
        station, data = self.relay.read(fd)
        if station is None or self.stats.sysid is None:
            return
        out = self.relay.admit(station, split(data)[0], self.stats.sysid, self._mavsdk_sysid)
        if out:
            self._link.write(out)

    def _accept(self, data: bytes, addr: object, stream: bool = False) -> bytes:
        """What of `data` from `addr` goes on to MAVSDK (the address and component locks)."""
        st = self.stats
        if stream:
            data, self._rest = self._rest + data, b""
        parsed, rest = split(data)
        if stream:
            self._rest = rest[-MAX_FRAME:]
        fixed = self._link.fixed if self._link is not None else None
        if fixed is not None and addr != fixed:
            self._foreign(parsed, addr)
            return b""
        if st.locked is None:
            for sysid, compid, msgid, payload, _ in parsed:
                if msgid == 0 and _is_autopilot(payload):
                    st.locked, st.sysid, st.compid = addr, sysid, compid
                    st.t_locked = time.monotonic()
                    if self._link is not None and fixed is None:
                        self._link.peer = addr
                    log.info("MAVLink: locked onto the autopilot at %s (system %d, component %d)",
                             _name(addr), sysid, compid)  # fmt: skip
                    break
            else:
                st.others += 1
                return b""
        if addr != st.locked:
            self._foreign(parsed, addr)
            return b""
        out = []
        for sysid, compid, msgid, payload, frame in parsed:
            if sysid != st.sysid:
                if msgid == 0 and _is_autopilot(payload):
                    self._other_autopilot(sysid, addr)
                if sysid in self._dropped_systems:
                    st.others += 1
                    continue
            elif compid != st.compid:
                comp = (sysid, compid)
                if msgid == 0 and _is_autopilot(payload) and comp not in st.impostor_components:
                    st.impostor_components.add(comp)
                    log.warning("MAVLink: ignoring component %d on %s, which claims to be the "
                                "autopilot of system %d (locked onto component %d)",
                                compid, _name(addr), sysid, st.compid)  # fmt: skip
                    if self.on_impostor is not None:
                        self.on_impostor(f"{_name(addr)} component {compid}", sysid)
                if comp in st.impostor_components:
                    st.impostors += 1
                    continue
            elif sysid == st.sysid and msgid == 0 and _is_autopilot(payload):
                with self._lock:
                    st.modes.append((time.monotonic(), heartbeat(payload)[0]))
                    st.system_status = system_status(payload)
                    st.heartbeats += 1
            out.append(frame)
        return b"".join(out)

    def _other_autopilot(self, sysid: int, addr: object) -> None:
        """An autopilot's HEARTBEAT that is not the locked one's: recorded, reported once; the
        frames of another system id are dropped from now on."""
        st = self.stats
        if sysid != st.sysid:
            self._dropped_systems.add(sysid)
        if (sysid, addr) in st.autopilots:
            return
        st.autopilots[(sysid, addr)] = time.monotonic()
        if sysid == st.sysid:
            return  # the same system from another address: an impostor (`_foreign`)
        log.warning("MAVLink: ignoring a second autopilot, system %d at %s (locked onto system "
                    "%d at %s)", sysid, _name(addr), st.sysid, _name(st.locked))  # fmt: skip
        if self.on_other is not None:
            self.on_other(_name(addr), sysid)

    def others_heard(self) -> list[tuple[int, str]]:
        """(system id, sender) of every other autopilot heard, in the order first heard."""
        items = sorted(self.stats.autopilots.items(), key=lambda kv: kv[1])
        return [(sysid, _name(addr)) for (sysid, addr), _ in items]

    def _foreign(self, parsed: list[Frame], addr: object) -> None:
        """A datagram from an address that is not the autopilot's: counted, reported once."""
        st = self.stats
        for sysid, _, msgid, payload, _ in parsed:
            if msgid == 0 and _is_autopilot(payload):
                self._other_autopilot(sysid, addr)
        claims = st.sysid is not None and any(f[0] == st.sysid for f in parsed)
        if not claims:
            st.others += 1
            return
        st.impostors += 1
        if addr not in st.impostor_addrs:
            st.impostor_addrs.add(addr)
            log.warning("MAVLink: ignoring %s, which claims system %d (locked onto %s)",
                        _name(addr), st.sysid, _name(st.locked))  # fmt: skip
            if self.on_impostor is not None:
                self.on_impostor(_name(addr), st.sysid)

    def recent_modes(self, n: int) -> list[int]:
        """The custom modes of the autopilot's last ``n`` heartbeats (oldest first)."""
        return [m for _, m in self.recent_beats()[-n:]]

    def recent_beats(self) -> list[tuple[float, int]]:
        """(t monotonic [s], custom_mode) of the autopilot's latest heartbeats, oldest first."""
        with self._lock:
            return list(self.stats.modes)


def _name(addr: object) -> str:
    """'host:port' of a UDP address, the link's name otherwise."""
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
