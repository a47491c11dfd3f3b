"""The network side of a MAVLink connection URL, opened by the GCS itself (for the sender lock,
`gcs.link.lock`): ``udpin://``, ``udpout://``, ``tcpout://`` and ``serial://``, in
MAVSDK's URL forms (``serial:///dev/ttyUSB0:57600``; ``serial_flowcontrol://`` the same with
RTS/CTS).

Every link offers ``fileno()`` (None while a TCP link is down), ``read()`` -> [(bytes, peer)],
``write(bytes)`` and ``close()``. ``peer`` is the sender's (host, port) on UDP and the link's
own name on a point-to-point link (TCP, serial), where the link is the address. ``fixed`` is
the only peer a link believes (None on ``udpin://``, which learns it); ``stream`` says whether
frames may be split across reads (TCP, serial) or come whole in datagrams (UDP).
"""

from __future__ import annotations

import contextlib
import os
import socket
import termios
import time
import tty
from dataclasses import dataclass

__all__ = ["LinkSpec", "open_link", "parse_url"]

TCP_RETRY_S = 1.0
"""A TCP link that is down is dialled again this often [s] (MAVSDK reconnects too)."""


@dataclass(frozen=True)
class LinkSpec:
    """A parsed URL: ``kind`` udpin | udpout | tcpout | serial; ``host`` and ``port`` (or the
    serial ``device`` and ``baud``); ``flow``: RTS/CTS flow control."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    flow: bool = False

    @property
    def url(self) -> str:
        if self.kind == "serial":
            return f"serial{'_flowcontrol' if self.flow else ''}://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def parse_url(url: str) -> LinkSpec | None:
    """The LinkSpec of a URL the lock can relay; None for any other (``tcpin://``, the
    deprecated ``udp://`` and ``tcp://``). ValueError names a malformed one."""
    scheme, sep, rest = url.partition("://")
    if not sep:
        return None
    if scheme in ("udpin", "udpout", "tcpout"):
        host, _, port = rest.rpartition(":")
        if not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"vehicle.url: no valid port in {url!r}")
        if scheme == "udpin":
            host = host or "0.0.0.0"
        elif not host:
            raise ValueError(f"vehicle.url: no host in {url!r}")
        return LinkSpec(scheme, host=host, port=int(port))
    if scheme in ("serial", "serial_flowcontrol"):
        device, _, baud = rest.rpartition(":")
        if not device.startswith("/") or not baud.isdigit():
            raise ValueError(f"vehicle.url: expected serial:///dev/NAME:BAUD, got {url!r}")
        return LinkSpec("serial", device=device, baud=int(baud), flow=scheme != "serial")
    return None


class UdpLink:
    """``udpin://`` (bound to the URL's address, the peer learnt) or ``udpout://`` (an
    ephemeral port, the URL's address the only peer)."""

    stream = False

    def __init__(self, spec: LinkSpec) -> None:
        self.name = spec.url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if spec.kind == "udpin":
                self.sock.bind((spec.host, spec.port))
                self.fixed = None
            else:
                self.fixed = (socket.gethostbyname(spec.host), spec.port)
                self.sock.bind(("127.0.0.1" if self.fixed[0].startswith("127.") else "", 0))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"cannot open {spec.url}: {exc}") from exc
        self.peer = self.fixed

    def fileno(self) -> int | None:
        return self.sock.fileno()

    def read(self) -> list[tuple[bytes, object]]:
        data, addr = self.sock.recvfrom(65535)
        return [(data, addr)]

    def write(self, data: bytes) -> None:
        if self.peer is not None:
            with contextlib.suppress(OSError):  # e.g. ICMP port unreachable: the link monitor
                self.sock.sendto(data, self.peer)

    def close(self) -> None:
        self.sock.close()


class TcpLink:
    """``tcpout://``: the GCS dials the vehicle; redialled every TCP_RETRY_S while down."""

    stream = True

    def __init__(self, spec: LinkSpec) -> None:
        self.name = spec.url
        self.addr = (spec.host, spec.port)
        self.fixed = self.peer = self.name
        self.sock: socket.socket | None = None  # dialled on the relay's thread (fileno)
        self._next_try = 0.0

    def _dial(self) -> None:
        now = time.monotonic()
        if self.sock is not None or now < self._next_try:
            return
        self._next_try = now + TCP_RETRY_S
        try:
            self.sock = socket.create_connection(self.addr, timeout=TCP_RETRY_S)
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            self.sock = None

    def fileno(self) -> int | None:
        self._dial()
        return None if self.sock is None else self.sock.fileno()

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def read(self) -> list[tuple[bytes, object]]:
        if self.sock is None:
            return []
        try:
            data = self.sock.recv(65535)
        except OSError:
            data = b""
        if not data:  # closed by the vehicle: dial again
            self._drop()
            return []
        return [(data, self.peer)]

    def write(self, data: bytes) -> None:
        if self.sock is not None:
            try:
                self.sock.sendall(data)
            except OSError:
                self._drop()

    def close(self) -> None:
        self._drop()


class SerialLink:
    """``serial://DEVICE:BAUD``: the device in raw mode at BAUD (8N1)."""

    stream = True

    def __init__(self, spec: LinkSpec) -> None:
        self.name = spec.url
        self.fixed = self.peer = self.name
        speed = getattr(termios, f"B{spec.baud}", None)
        if speed is None:
            raise OSError(f"cannot open {spec.url}: baud rate {spec.baud} not supported")
        try:
            self.fd = os.open(spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise OSError(f"cannot open {spec.url}: {exc}") from exc
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            if spec.flow:
                attrs[2] |= termios.CRTSCTS
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(self.fd)
            raise OSError(f"cannot open {spec.url}: not a serial port ({exc})") from exc

    def fileno(self) -> int | None:
        return self.fd

    def read(self) -> list[tuple[bytes, object]]:
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return []
        return [(data, self.peer)] if data else []

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.1  # a full output buffer drops, never blocks the relay
        while view and time.monotonic() < deadline:
            try:
                view = view[os.write(self.fd, view) :]
            except BlockingIOError:
                time.sleep(0.001)
            except OSError:
                return

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


def open_link(spec: LinkSpec) -> UdpLink | TcpLink | SerialLink:
    """The open link of `spec` (OSError naming the URL when it cannot be opened; a TCP link
    that cannot connect yet is opened down and dialled again)."""
    if spec.kind in ("udpin", "udpout"):
        return UdpLink(spec)
    if spec.kind == "tcpout":
        return TcpLink(spec)
    return SerialLink(spec)
