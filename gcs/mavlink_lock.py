"""Sender lock for a UDP MAVLink link: only the autopilot first heard is believed.

MAVLink 1/2 carries no sender authentication (unless signed, which MAVSDK 4 cannot do; see the
README's "Security"), and MAVSDK answers and streams to every address that sends it packets of
a known system id. :class:`SenderLock` sits between the network and MAVSDK on a ``udpin://``
link: it listens on the configured address, locks onto the first address that sends a HEARTBEAT
of a vehicle (not a ground station, MAV_TYPE_GCS = 6) and from then on passes to MAVSDK only
that address's datagrams and sends MAVSDK's datagrams only to it. Datagrams from any other
address are dropped and counted: ``impostors`` when they claim the locked system id, ``others``
for other senders. The autopilot's HEARTBEAT custom modes are kept (``modes``), one per
heartbeat, for the pilot-takeover confirmation.

MAVLink framing (mavlink.io, "Packet serialization"): v2 starts 0xFD, len, incompat, compat,
seq, sysid, compid, msgid (3 bytes, little endian); v1 starts 0xFE, len, seq, sysid, compid,
msgid. HEARTBEAT (msgid 0) payload: custom_mode uint32, type, autopilot, base_mode,
system_status, mavlink_version (v2 may truncate trailing zero bytes).

Runs on its own thread with blocking sockets, so a busy event loop never delays the link.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

__all__ = ["LockStats", "SenderLock", "mode_change_confirmed", "parse_udpin"]

log = logging.getLogger(__name__)

MAV_TYPE_GCS = 6
MODES_KEPT = 16
PX4_OFFBOARD = 6
"""PX4 main mode OFFBOARD (custom_mode bits 16-23, `src/modules/commander/px4_custom_mode.h`)."""
CONFIRM_HEARTBEATS = 2
"""Consecutive heartbeats of the autopilot that must report a mode change before the GCS
believes a pilot took over (PX4 sends one a second)."""


def parse_udpin(url: str) -> tuple[str, int] | None:
    """(host, port) of a ``udpin://host:port`` URL, None for any other URL."""
    if not url.startswith("udpin://"):
        return None
    host, _, port = url[len("udpin://") :].rpartition(":")
    return host or "0.0.0.0", int(port)


def frames(data: bytes):
    """(sysid, compid, msgid, payload) of each MAVLink frame in a datagram (stops at garbage)."""
    i, n = 0, len(data)
    while i + 8 <= n:
        magic = data[i]
        if magic == 0xFD:
            plen, incompat = data[i + 1], data[i + 2]
            sysid, compid = data[i + 5], data[i + 6]
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16 if i + 10 <= n else -1
            start = i + 10
            size = 10 + plen + 2 + (13 if incompat & 1 else 0)
        elif magic == 0xFE:
            plen = data[i + 1]
            sysid, compid, msgid = data[i + 3], data[i + 4], data[i + 5]
            start = i + 6
            size = 6 + plen + 2
        else:
            return
        yield sysid, compid, msgid, data[start : start + plen]
        i += size


def heartbeat(payload: bytes) -> tuple[int, int] | None:
    """(custom_mode, type) of a HEARTBEAT payload (zero-padded as MAVLink 2 truncates)."""
    p = payload.ljust(9, b"\0")
    custom_mode, mav_type = struct.unpack_from("<IB", p)
    return custom_mode, mav_type


@dataclass
class LockStats:
    """``locked`` (host, port) of the autopilot or None; ``sysid`` its system id; ``impostors``
    datagrams from other addresses claiming that id; ``others`` datagrams of other senders;
    ``impostor_addrs`` the addresses seen; ``modes`` (t monotonic [s], custom_mode) of the
    autopilot's latest heartbeats."""

    locked: tuple[str, int] | None = None
    sysid: int | None = None
    heartbeats: int = 0
    impostors: int = 0
    others: int = 0
    impostor_addrs: set = field(default_factory=set)
    modes: collections.deque = field(default_factory=lambda: collections.deque(maxlen=MODES_KEPT))


class SenderLock:
    """The relay (see the module docstring). ``start()`` returns the ``udpin://`` URL MAVSDK
    must use instead of ``url``; ``close()`` stops it. ``on_impostor(addr, sysid)`` is called
    (on the relay thread) for the first datagram of each impostor address."""

    def __init__(self, url: str, on_impostor=None) -> None:
        bind = parse_udpin(url)
        if bind is None:
            raise ValueError(f"url: a sender lock needs a udpin:// URL, got {url!r}")
        self.bind = bind
        self.stats = LockStats()
        self.on_impostor = on_impostor
        self._net: socket.socket | None = None
        self._inner: socket.socket | None = None
        self._mavsdk_addr: tuple[str, int] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.inner_url = ""

    def start(self) -> str:
        net = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            net.bind(self.bind)
        except OSError as exc:
            net.close()
            raise OSError(f"cannot listen on udpin://{self.bind[0]}:{self.bind[1]}: {exc}") from exc
        inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        inner.bind(("127.0.0.1", 0))
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a free port for MAVSDK
        probe.bind(("127.0.0.1", 0))
        self._mavsdk_addr = probe.getsockname()
        probe.close()
        self._net, self._inner = net, inner
        self._thread = threading.Thread(target=self._run, name="mavlink-lock", daemon=True)
        self._thread.start()
        self.inner_url = f"udpin://127.0.0.1:{self._mavsdk_addr[1]}"
        return self.inner_url

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for s in (self._net, self._inner):
            if s is not None:
                s.close()

    # -- relay thread ------------------------------------------------------------------------
    def _run(self) -> None:
        net, inner = self._net, self._inner
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([net, inner], [], [], 0.2)
            except (OSError, ValueError):
                return
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is inner:
                    locked = self.stats.locked
                    if locked is not None:
                        net.sendto(data, locked)
                elif self._accept(data, addr):
                    inner.sendto(data, self._mavsdk_addr)

    def _accept(self, data: bytes, addr) -> bool:
        st = self.stats
        if st.locked is None:
            for sysid, _compid, msgid, payload in frames(data):
                if msgid == 0 and heartbeat(payload)[1] != MAV_TYPE_GCS:
                    st.locked, st.sysid = addr, sysid
                    log.info("MAVLink: locked onto the autopilot at %s:%d (system %d)",
                             addr[0], addr[1], sysid)  # fmt: skip
                    break
            else:
                st.others += 1
                return False
        if addr == st.locked:
            for sysid, _compid, msgid, payload in frames(data):
                if msgid == 0 and sysid == st.sysid:
                    mode, mav_type = heartbeat(payload)
                    if mav_type != MAV_TYPE_GCS:
                        with self._lock:
                            st.modes.append((time.monotonic(), mode))
                            st.heartbeats += 1
            return True
        claims = any(sysid == st.sysid for sysid, *_ in frames(data))
        if claims:
            st.impostors += 1
            if addr not in st.impostor_addrs:
                st.impostor_addrs.add(addr)
                log.warning("MAVLink: ignoring %s:%d, which claims system %d (locked onto %s:%d)",
                            addr[0], addr[1], st.sysid, *st.locked)  # fmt: skip
                if self.on_impostor is not None:
                    self.on_impostor(addr, st.sysid)
        else:
            st.others += 1
        return False

    def recent_modes(self, n: int) -> list[int]:
        """The custom modes of the autopilot's last ``n`` heartbeats (oldest first)."""
        with self._lock:
            return [m for _, m in list(self.stats.modes)[-n:]]


async def mode_change_confirmed(
    lock: SenderLock, n: int = CONFIRM_HEARTBEATS, timeout_s: float = 2.0 + CONFIRM_HEARTBEATS
) -> bool:
    """Whether the autopilot really left OFFBOARD: True once its ``n`` heartbeats from now on
    (counting the latest) all report another main mode, False as soon as one reports OFFBOARD
    (a forged or corrupted heartbeat, not a pilot) or after ``timeout_s`` [s] without ``n``."""
    with lock._lock:
        start = max(0, lock.stats.heartbeats - 1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with lock._lock:
            count = lock.stats.heartbeats
            modes = [m for _, m in lock.stats.modes][-(count - start) :] if count > start else []
        if any((m >> 16) & 0xFF == PX4_OFFBOARD for m in modes):
            return False
        if len(modes) >= n:
            return True
        await asyncio.sleep(0.05)
    return False
