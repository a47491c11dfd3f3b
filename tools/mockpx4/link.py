"""The MAVLink 2 UDP link of the mock autopilot (pymavlink codec, sysid 1, compid 1).

Binds an ephemeral UDP port, sends to ``--mavlink-out`` until a GCS sends something, then to
the address the GCS sends from (as PX4 SITL does with a ``udpin://`` GCS). A receive thread
queues datagrams; the vehicle loop parses them with ``receive()``; undecodable bytes are counted
and logged, never raised.
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from .events import EventsServer

log = logging.getLogger("mockpx4.mavlink")

SYSTEM_ID = 1
COMPONENT_ID = 1


def parse_hostport(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); ValueError naming the argument."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"--mavlink-out: expected HOST:PORT, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"--mavlink-out: port must be an integer, got {port!r}") from None
    if not 0 < number < 65536:
        raise ValueError(f"--mavlink-out: port out of range: {number}")
    return host, number


class MavlinkLink:
    """UDP socket + pymavlink encoder/decoder; thread-safe ``send``; ``receive()`` parses.

    ``outage`` (set by the vehicle loop) drops all traffic both ways while True.
    """

    def __init__(self, out: tuple[str, int], bind_host: str | None = None) -> None:
        self.out = out
        self.remote: tuple[str, int] = out
        host = (
            bind_host
            if bind_host is not None
            else ("127.0.0.1" if out[0] in ("127.0.0.1", "localhost") else "0.0.0.0")
        )
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.settimeout(0.2)
        self.local = self.sock.getsockname()
        self._enc = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self._dec = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self._dec.robust_parsing = True
        self._send_lock = threading.Lock()
        self._raw: queue.SimpleQueue = queue.SimpleQueue()
        self.outage = False
        self.bad_packets = 0
        self.sent = 0
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._rx_loop, name="mavlink-rx", daemon=True)
        self.events = EventsServer(self)  # PX4's events protocol and its metadata (events.py)

    @property
    def mav(self) -> mavlink.MAVLink:
        """The encoder (``link.mav.heartbeat_encode(...)``) - use with ``send``."""
        return self._enc

    def start(self) -> None:
        """Start the receive thread."""
        self._thread.start()

    def close(self) -> None:
        """Stop the receive thread and close the socket."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()

    def send(self, msg) -> None:
        """Pack and send one message to the current remote (dropped during an outage or None)."""
        if self.outage or msg is None:
            return
        with self._send_lock:
            try:
                data = msg.pack(self._enc)
            except Exception as exc:  # a bad field value must not stop the vehicle
                log.error("cannot pack %s: %s", msg.get_type(), exc)
                return
            try:
                self.sock.sendto(data, self.remote)
                self.sent += 1
            except OSError as exc:
                log.debug("sendto %s failed: %s", self.remote, exc)

    def _rx_loop(self) -> None:
        # Only receive and queue here: the parsing runs in the caller's loop (``receive``), so
        # that this thread holds the GIL for microseconds, not for a pymavlink parse.
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    return
                log.debug("recvfrom failed: %s", exc)  # e.g. ICMP port unreachable
                time.sleep(0.01)
                continue
            if not self.outage:
                self._raw.put((time.monotonic(), data, addr))

    def _bad(self, addr, reason: str) -> None:
        self.bad_packets += 1
        if self.bad_packets <= 20 or self.bad_packets % 100 == 0:
            log.warning("malformed MAVLink from %s (%d so far): %s", addr, self.bad_packets, reason)

    def receive(self) -> list[tuple[float, object]]:
        """Parse what arrived since the last call: ``[(t_monotonic, message), ...]``.

        Undecodable bytes are counted and logged; the GCS address is taken from good packets.
        """
        out = []
        self.events.pump(time.monotonic())
        while True:
            try:
                now, data, addr = self._raw.get_nowait()
            except queue.Empty:
                return out
            if self.events.take(now, data):
                continue
            try:
                msgs = self._dec.parse_buffer(data) or []
            except Exception as exc:
                self._bad(addr, f"{len(data)} bytes: {exc}")
                self._dec = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
                self._dec.robust_parsing = True
                continue
            good = False
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self._bad(addr, getattr(m, "reason", "bad data"))
                    continue
                good = True
                self.received += 1
                if not self.events.handle(now, m):
                    out.append((now, m))
            if good and addr != self.remote:
                log.info("GCS at %s:%d", *addr)
                self.remote = addr
