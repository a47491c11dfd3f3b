"""Mocap read straight from the mocap system with ``motioncapture`` (the Python bindings of
libmotioncapture, the library behind Crazyswarm2's ``motion_capture_tracking``): OptiTrack
(NatNet), Vicon (DataStream), Qualisys (RT protocol) and VRPN, with no ROS at all.

A reader process of its own (this module run with ``-m``) connects, waits for each frame, takes
the configured rigid body and writes its pose, stamped with its ``time.monotonic()`` when the
frame arrived, in the ``compact`` layout to a pipe; a thread of the GCS reads the pipe and
feeds :meth:`gcs.mocap.client.MocapClient.feed`, so the pose is decoded, framed (``mocap.frame``),
timed and recorded like every other source. A frame without the body (not tracked, or another
name) is counted as bad and logged, never fatal.

Why a process: libmotioncapture's ``waitForNextFrame`` returns only the newest of the frames
waiting in its socket (OptiTrack: ``do receive_from while socket.available() > 0``,
``src/optitrack.cpp``), so a reader that comes back late loses frames. A thread in the GCS
must retake the interpreter after each frame and waits while another thread holds it (5 ms,
``sys.getswitchinterval()``, for pure Python; as long as it lasts for C code that keeps it),
longer than the 4.2 ms between frames at 240 Hz; the reader process waits for no one, and the
pipe holds what the GCS has not read yet. The bindings also hold the interpreter while they
connect, which no longer freezes the GCS. Frames are still collapsed by the library when they
arrive together, or while the reader process waits for a CPU (a computer with none to spare).

Frames: libmotioncapture passes on the system's world frame: Vicon, Qualisys and OptiTrack
streaming with "Up Axis" = Z are right-handed Z-up (use ``frame = "enu"``: the system's x axis
becomes East, y North, z Up); see the README for each system. The bindings expose no source
timestamp: ``t_source`` is the reader process's receive time (same clock as the GCS's).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from typing import IO, TYPE_CHECKING

from gcs.mocap.client import MocapError
from gcs.mocap.formats import encode_compact

if TYPE_CHECKING:
    from gcs.mocap.client import MocapClient

log = logging.getLogger(__name__)

SYSTEMS = ("optitrack", "vicon", "qualisys", "vrpn")
NATNET_COMMAND_PORT = 1510
NAT_CONNECT, NAT_SERVERINFO = 0, 1
READER_START_S = 5.0
"""Seconds the reader process may take to start (interpreter and imports, on a loaded
computer) on top of ``connect_timeout_s``."""
RECORD = struct.Struct("<cH")
"""A record on the reader's pipe: kind, length of what follows. Kinds: ``O`` connected,
``E`` cannot connect (text), ``P`` a pose (``compact``), ``B`` a bad frame (text)."""


def natnet_probe(host: str, port: int, timeout_s: float) -> None:
    """Ask a NatNet server for its server info (NAT_CONNECT -> NAT_SERVERINFO) within
    ``timeout_s``; MocapError when none answers. libmotioncapture's own connect waits forever
    (holding the interpreter) when nothing answers, so the GCS asks first."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        try:
            s.sendto(struct.pack("<HH", NAT_CONNECT, 0), (host, port))
            data, _ = s.recvfrom(2048)
        except OSError as exc:  # timeout, unreachable, bad address
            raise MocapError(
                f"mocap: no OptiTrack NatNet server answered at {host}:{port} within "
                f"{timeout_s:g} s ({type(exc).__name__}: {exc}); is Motive streaming?"
            ) from None
    if len(data) < 4 or struct.unpack_from("<H", data)[0] != NAT_SERVERINFO:
        raise MocapError(f"mocap: {host}:{port} answered, but not as a NatNet server")


class MotionCaptureSource:
    """Read ``rigid_body`` from ``system`` (one of :data:`SYSTEMS`) at ``hostname``
    (``host`` or ``host:port``: the NatNet command port for OptiTrack, default 1510; the RT
    port for Qualisys; Vicon and VRPN take ``host:port`` natively)."""

    def __init__(
        self, system: str, hostname: str, rigid_body: str, *, connect_timeout_s: float = 3.0
    ) -> None:
        if system not in SYSTEMS:
            raise ValueError(f"system: unknown mocap system {system!r}; allowed: {SYSTEMS}")
        if not hostname:
            raise ValueError("hostname: the mocap server's address is needed")
        if not rigid_body:
            raise ValueError("rigid_body: the vehicle's rigid body name is needed")
        self.system, self.hostname, self.rigid_body = system, hostname, rigid_body
        self.key = f"{system}/{rigid_body}"
        self.connect_timeout_s = float(connect_timeout_s)
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._first: tuple[bytes, bytes] | None = None
        self._proc: subprocess.Popen | None = None
        self._thread: threading.Thread | None = None

    def describe(self) -> str:
        return f"{self.system} rigid body {self.rigid_body!r} at {self.hostname}"

    def connect_args(self) -> dict[str, str]:
        """The libmotioncapture configuration for ``motioncapture.connect``."""
        host, sep, port = self.hostname.rpartition(":")
        if self.system == "optitrack":
            host, port = (host, port) if sep else (self.hostname, str(NATNET_COMMAND_PORT))
            return {"hostname": host, "port_command": port}
        if self.system == "qualisys" and sep:
            return {"hostname": host, "port": port}
        return {"hostname": self.hostname}

    def open(self, client: MocapClient) -> None:
        """Start the reader process and wait until it is connected; MocapError if it cannot
        connect within ``connect_timeout_s`` (plus :data:`READER_START_S`)."""
        args = self.connect_args()
        if self.system == "optitrack":
            natnet_probe(args["hostname"], int(args["port_command"]), self.connect_timeout_s)
        cmd = [sys.executable, "-m", __name__, self.system, json.dumps(args), self.rigid_body]
        # a session of its own: a Ctrl-C at the terminal stops the campaign, which lands on
        # mocap, so it must not stop the reader too (it ends when its stdin closes)
        proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True
        )
        self._stop.clear()
        self._ready.clear()
        self._first = None
        self._proc = proc
        self._thread = threading.Thread(
            target=self._run, args=(proc, client), name="mocap-motioncapture", daemon=True
        )
        self._thread.start()
        wait_s = self.connect_timeout_s + READER_START_S
        self._ready.wait(wait_s)
        kind, text = self._first or (b"", b"")
        if kind != b"O":
            if kind == b"E":
                why = text.decode(errors="replace")
            elif proc.poll() is None:
                why = f"no answer within {wait_s:g} s"
            else:
                why = f"the reader process exited ({proc.returncode})"
            proc.kill()  # it may be stuck connecting, deaf to its stdin
            self.close()
            raise MocapError(f"mocap: cannot connect to {self.describe()}: {why}")

    def close(self) -> None:
        """Stop the reader process (closing its stdin ends it) and the thread feeding its poses."""
        self._stop.set()
        proc, thread = self._proc, self._thread
        self._proc = self._thread = None
        if proc is not None:
            proc.stdin.close()
            try:
                proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if thread is not None:
            thread.join(timeout=1)
        if proc is not None:
            proc.stdout.close()

    def _run(self, proc: subprocess.Popen, client: MocapClient) -> None:
        """Feed the reader's records to ``client`` until its pipe closes."""
        key = self.key
        while (rec := read_record(proc.stdout)) is not None:
            kind, data = rec
            if kind == b"P":
                client.feed(key, data, None, time.monotonic())
            elif kind == b"B":
                client.reject(data.decode(errors="replace"))
            else:  # O or E: the outcome of connecting
                self._first = rec
                self._ready.set()
        self._ready.set()
        if not self._stop.is_set() and self._first and self._first[0] == b"O":
            client.reject(f"{self.describe()}: the reader process ended")


def read_record(f: IO[bytes]) -> tuple[bytes, bytes] | None:
    """The next :data:`RECORD` from ``f`` as ``(kind, data)``; None at its end."""
    head = f.read(RECORD.size)
    if len(head) < RECORD.size:
        return None
    kind, n = RECORD.unpack(head)
    data = f.read(n)
    return None if len(data) < n else (kind, data)


def reader(system: str, args: dict[str, str], rigid_body: str) -> int:
    """The reader process: connect with libmotioncapture, then write a ``P`` record for each
    frame with ``rigid_body`` (``B`` for a frame without it, or a broken stream) to stdout; end
    when stdin closes (the GCS stopped or died)."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)  # the library prints on stdout: not our pipe

    def send(kind: bytes, data: bytes) -> None:
        data = data[:4000]  # a long library message, cut
        out.write(RECORD.pack(kind, len(data)) + data)
        out.flush()

    def watch_stdin() -> None:
        while os.read(0, 4096):  # the raw descriptor: no buffer lock held at shutdown
            pass
        os._exit(0)

    threading.Thread(target=watch_stdin, daemon=True).start()
    try:
        import motioncapture

        mc = motioncapture.connect(system, args)
    except Exception as exc:  # the bindings raise RuntimeError with the library's text
        send(b"E", str(exc).encode())
        return 1
    send(b"O", b"")
    while True:
        try:
            mc.waitForNextFrame()
            t_ns = time.monotonic_ns()
            bodies = mc.rigidBodies
        except Exception as exc:  # a broken stream: counted, retried after a pause
            send(b"B", f"{system}: {type(exc).__name__}: {exc}".encode())
            time.sleep(0.1)
            continue
        body = bodies.get(rigid_body)
        if body is None:
            tracked = ", ".join(sorted(bodies)) or "none"
            why = f"{system} frame without rigid body {rigid_body!r} (tracked: {tracked})"
            send(b"B", why.encode())
            continue
        r = body.rotation
        send(b"P", encode_compact(t_ns, body.position, (r.w, r.x, r.y, r.z)))


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError, KeyboardInterrupt):
        raise SystemExit(reader(sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]))
