"""A fake OptiTrack Motive NatNet server on loopback (unicast) for the tests and benchmarks.

It follows the packet layout of the NatNet SDK's PacketClient for NatNet 4.1 (Motive 3.x), the
one libmotioncapture's OptiTrack backend decodes: on the command port it answers NAT_CONNECT
(0) with NAT_SERVERINFO (1: app name[256], app version[4], NatNet version[4], high-resolution
clock [ticks/s] u64, data port u16, is-multicast bool, multicast group[4]) and
NAT_REQUEST_MODELDEF (4) with NAT_MODELDEF (5: one rigid-body description); then it streams
NAT_FRAMEOFDATA (7) to the client's address on the data port, unicast. All little endian.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import numpy as np

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_FRAMEOFDATA = 0, 1, 4, 5, 7
NATNET_VERSION = (4, 1, 0, 0)
CLOCK_HZ = 10_000_000  # ticks per second of the high-resolution timestamps


def server_info(data_port: int) -> bytes:
    """NAT_SERVERINFO: unicast (is-multicast false), data on ``data_port``."""
    body = struct.pack(
        "<256s4B4BQH?4B", b"Motive", 3, 1, 0, 0, *NATNET_VERSION, CLOCK_HZ, data_port, False,
        0, 0, 0, 0,
    )  # fmt: skip
    return struct.pack("<HH", NAT_SERVERINFO, len(body)) + body


def model_def(name: str, body_id: int) -> bytes:
    """NAT_MODELDEF with one rigid body (type 1) named ``name`` without markers (4.1: each
    description is preceded by its size in bytes)."""
    desc = name.encode() + b"\0" + struct.pack("<iifffi", body_id, -1, 0.0, 0.0, 0.0, 0)
    body = struct.pack("<iii", 1, 1, len(desc)) + desc
    return struct.pack("<HH", NAT_MODELDEF, len(body)) + body


def frame(number: int, bodies: list[tuple[int, tuple, tuple, bool]], ticks: int) -> bytes:
    """NAT_FRAMEOFDATA with rigid bodies ``(id, (x, y, z) [m], (qx, qy, qz, qw), tracked)``;
    no marker sets, markers, skeletons, assets, force plates or devices (4.1: every list is its
    count followed by its size in bytes)."""
    rb = b"".join(struct.pack("<i3f4ffh", i, *p, *q, 0.0, 1 if ok else 0) for i, p, q, ok in bodies)
    parts = [
        struct.pack("<i", number),
        struct.pack("<ii", 0, 0),  # marker sets
        struct.pack("<ii", 0, 0),  # other (legacy unlabeled) markers
        struct.pack("<ii", len(bodies), len(rb)) + rb,
        struct.pack("<ii", 0, 0),  # skeletons
        struct.pack("<ii", 0, 0),  # assets (4.1)
        struct.pack("<ii", 0, 0),  # labeled markers
        struct.pack("<ii", 0, 0),  # force plates
        struct.pack("<ii", 0, 0),  # devices
        struct.pack("<II", 0, 0),  # timecode, subframe
        struct.pack("<d", ticks / CLOCK_HZ),  # timestamp [s]
        struct.pack("<QQQ", ticks, ticks + 20_000, ticks + 30_000),  # exposure, received, sent
        struct.pack("<II", 0, 0),  # precision timestamp s, fraction (4.1)
        struct.pack("<h", 0),  # frame params
        struct.pack("<i", 0),  # end of data
    ]
    body = b"".join(parts)
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(body)) + body


def circle_pose(k: int, rate_hz: float) -> tuple[tuple, tuple]:
    """Frame ``k`` of a 1 m circle at 1.5 m up (Z-up), yawing with it: ``(pos, q xyzw)``."""
    a = 0.5 * k / rate_hz
    return (math.cos(a), math.sin(a), 1.5), (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))


def circle_frames(x: np.ndarray, y: np.ndarray, rate_hz: float) -> np.ndarray:
    """The frame numbers ``k`` (int, shape (n,)) of :func:`circle_pose` positions ``x, y``
    (Z-up world, shape (n,), in arrival order; gaps under half a turn)."""
    return np.rint(np.unwrap(np.arctan2(y, x)) * 2 * rate_hz).astype(int)


class NatNetServer:
    """Serve NatNet on ``127.0.0.1``: :attr:`command_port` answers the client, frames of
    ``body`` (id 1) go at ``rate_hz`` to the client's address on :attr:`data_port` once it has
    requested the model definitions. ``count`` frames (0: until :meth:`stop`); every
    ``drop_every``-th frame (0: none) has the body untracked.

    Pacing as a Motive server's: each frame leaves on its own deadline ``k / rate_hz`` (the
    cameras' clock), one at a time. When this process was held up (a loaded computer), a late
    frame still leaves at least ``min_gap`` (half a period) after the one before, never
    back-to-back with it: libmotioncapture keeps only the newest of frames that arrive
    together, so a burst would measure the server, not the client. :attr:`sent` counts frames,
    :attr:`late` those sent more than half a period after their deadline, :attr:`closest` is
    the shortest time between two sends [s]."""

    def __init__(
        self, body: str = "cf1", rate_hz: float = 240.0, count: int = 0, drop_every: int = 0
    ) -> None:
        self.body, self.rate_hz, self.count, self.drop_every = body, rate_hz, count, drop_every
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind(("127.0.0.1", 0))
        self.cmd.settimeout(0.1)
        self.command_port = self.cmd.getsockname()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.data_port = s.getsockname()[1]
        self.sent = 0
        self.late = 0
        self.closest = math.inf
        self.min_gap = 0.5 / rate_hz
        self.started = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self) -> NatNetServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.cmd.close()

    def _serve(self) -> None:
        client = None
        while client is None and not self._stop.is_set():
            try:
                data, addr = self.cmd.recvfrom(2048)
            except TimeoutError:
                continue
            msg = struct.unpack_from("<H", data)[0] if len(data) >= 2 else -1
            if msg == NAT_CONNECT:
                self.cmd.sendto(server_info(self.data_port), addr)
            elif msg == NAT_REQUEST_MODELDEF:
                self.cmd.sendto(model_def(self.body, 1), addr)
                client = addr[0]
        if client is None:
            return
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        time.sleep(0.05)  # the client binds its data socket after parsing the definitions
        self.started.set()
        t0 = time.monotonic()
        k, t_last = 0, -math.inf
        while not self._stop.is_set() and (self.count <= 0 or k < self.count):
            deadline = t0 + k / self.rate_hz
            target = max(deadline, t_last + self.min_gap)
            while (delay := target - time.monotonic()) > 0:  # the last 0.5 ms spun
                if delay > 0.0005:
                    time.sleep(delay - 0.0005)
            pos, q = circle_pose(k, self.rate_hz)
            tracked = not (self.drop_every and k % self.drop_every == self.drop_every - 1)
            ticks = int(k * CLOCK_HZ / self.rate_hz)
            data.sendto(frame(k, [(1, pos, q, tracked)], ticks), (client, self.data_port))
            t_send = time.monotonic()
            self.closest = min(self.closest, t_send - t_last)
            self.late += t_send - deadline > 0.5 / self.rate_hz
            k, t_last = k + 1, t_send
            self.sent = k
        data.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m tests.tools.natnet_server [--body cf1] [--rate 240] [--count N]
    [--drop-every K]``: prints ``natnet ready command=PORT data=PORT``, serves until the
    frames are sent (then ``natnet sent N late M closest G ms``) or SIGTERM. A process of its
    own, so that its pacing does not wait on the client's interpreter."""
    import argparse
    import signal

    ap = argparse.ArgumentParser()
    ap.add_argument("--body", default="cf1")
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--count", type=int, default=0)
    ap.add_argument("--drop-every", type=int, default=0)
    args = ap.parse_args(argv)
    srv = NatNetServer(args.body, args.rate, args.count, args.drop_every)
    signal.signal(signal.SIGTERM, lambda *_: srv._stop.set())
    print(f"natnet ready command={srv.command_port} data={srv.data_port}", flush=True)
    with srv:
        while srv._thread.is_alive():
            srv._thread.join(0.2)
    print(f"natnet sent {srv.sent} late {srv.late} closest {srv.closest * 1e3:.3f} ms", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
