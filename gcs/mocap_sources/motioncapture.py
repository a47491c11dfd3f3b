"""Mocap read straight from the mocap system with ``motioncapture`` (the Python bindings of
libmotioncapture, the library behind Crazyswarm2's ``motion_capture_tracking``): OptiTrack
(NatNet), Vicon (DataStream), Qualisys (RT protocol) and VRPN, with no ROS at all.

A thread waits for each frame (``waitForNextFrame`` releases the GIL), takes the configured
rigid body and feeds its pose to :meth:`gcs.mocap.MocapClient.feed` in the ``compact`` layout,
so it is decoded, framed (``mocap.frame``), timed and recorded like every other source. A frame
without the body (not tracked, or another name) is counted as bad and logged, never fatal.

Frames: libmotioncapture passes on the system's world frame: Vicon, Qualisys and OptiTrack
streaming with "Up Axis" = Z are right-handed Z-up (use ``frame = "enu"``: the system's x axis
becomes East, y North, z Up); see the README for each system. The bindings expose no source
timestamp: ``t_source`` is the GCS receive time.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
from typing import TYPE_CHECKING

from gcs.mocap import MocapError
from gcs.mocap_formats import encode_compact

if TYPE_CHECKING:
    from gcs.mocap import MocapClient

log = logging.getLogger(__name__)

SYSTEMS = ("optitrack", "vicon", "qualisys", "vrpn")
NATNET_COMMAND_PORT = 1510
NAT_CONNECT, NAT_SERVERINFO = 0, 1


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
        import motioncapture

        args = self.connect_args()
        if self.system == "optitrack":
            natnet_probe(args["hostname"], int(args["port_command"]), self.connect_timeout_s)
        try:
            mc = motioncapture.connect(self.system, args)
        except Exception as exc:  # the bindings raise RuntimeError with the library's text
            raise MocapError(f"mocap: cannot connect to {self.describe()}: {exc}") from None
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, args=(mc, client), name="mocap-motioncapture", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        """Stop taking frames (the thread ends after the frame it waits for, if any)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=0.5)

    def _run(self, mc, client: MocapClient) -> None:
        name, key = self.rigid_body, self.key
        while not self._stop.is_set():
            try:
                mc.waitForNextFrame()
                t = time.monotonic()
                bodies = mc.rigidBodies
            except Exception as exc:  # a broken stream: counted, retried after a pause
                client.reject(f"{self.system}: {type(exc).__name__}: {exc}")
                time.sleep(0.1)
                continue
            if self._stop.is_set():
                return
            body = bodies.get(name)
            if body is None:
                client.reject(
                    f"{self.system} frame without rigid body {name!r} "
                    f"(tracked: {', '.join(sorted(bodies)) or 'none'})"
                )
                continue
            r = body.rotation
            payload = encode_compact(int(t * 1e9), body.position, (r.w, r.x, r.y, r.z))
            client.feed(key, payload, None, t)
