"""The sender lock on the other transports (gcs.link.lock, gcs.link.transports): udpout://
believes only the URL's address; serial:// (a pty pair) and tcpout:// are point-to-point, and
within them a second component claiming to be the autopilot is dropped, counted and reported.
The TCP link flies for real: MAVSDK 4 to the real `mockpx4` through a TCP server in front of
its UDP port (as mavlink-router's TCP server offers a PX4)."""

from __future__ import annotations

import asyncio
import os
import socket
import time

import pytest

from gcs.link.lock import SenderLock, frames
from gcs.link.vehicle import Vehicle
from gcs.simproc import SimProcess

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

HOLD, POSCTL = 4 << 16 | 3 << 24, 3 << 16  # PX4 custom modes (px4_custom_mode.h)


def heartbeat(sysid: int, compid: int, custom_mode: int, autopilot=mavlink.MAV_AUTOPILOT_PX4):
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    msg = enc.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode, mavlink.MAV_STATE_STANDBY
    )
    return msg.pack(enc)


def statustext(sysid: int, compid: int, text: bytes) -> bytes:
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return enc.statustext_encode(6, text).pack(enc)


def udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    return s


def mavsdk_side(lock: SenderLock) -> socket.socket:
    """A socket in MAVSDK's place: it speaks first, as MAVSDK's udpout:// does."""
    s = udp()
    host, _, port = lock.inner_url.split("://", 1)[1].rpartition(":")
    s.connect((host, int(port)))
    s.send(heartbeat(255, 190, 0, mavlink.MAV_AUTOPILOT_INVALID))
    return s


def received(sock: socket.socket, quiet_s: float = 0.3) -> list[tuple[int, int, int]]:
    """(sysid, compid, msgid) of every frame that reaches `sock` until it is quiet."""
    out = []
    sock.settimeout(quiet_s)
    try:
        while True:
            out += [f[:3] for f in frames(sock.recv(65535))]
    except TimeoutError:
        return out


def test_udpout_believes_only_the_urls_address() -> None:
    vehicle, impostor = udp(), udp()
    lock = SenderLock(f"udpout://127.0.0.1:{vehicle.getsockname()[1]}")
    lock.start()
    try:
        mavsdk = mavsdk_side(lock)
        data, relay = vehicle.recvfrom(2048)  # MAVSDK's heartbeat reaches the vehicle
        assert next(iter(frames(data)))[:3] == (255, 190, 0)
        vehicle.sendto(heartbeat(1, 1, HOLD), relay)
        impostor.sendto(heartbeat(1, 1, POSCTL), relay)
        assert received(mavsdk) == [(1, 1, 0)]
        assert lock.stats.locked == vehicle.getsockname() and lock.stats.impostors == 1
        assert lock.recent_modes(5) == [HOLD]
    finally:
        lock.close()


def test_serial_reassembles_frames_and_drops_a_second_autopilot_component() -> None:
    master, slave = os.openpty()
    lock = SenderLock(f"serial://{os.ttyname(slave)}:57600")
    seen: list = []
    lock.on_impostor = lambda who, sysid: seen.append((who, sysid))
    lock.start()
    try:
        mavsdk = mavsdk_side(lock)
        time.sleep(0.2)
        assert next(iter(frames(os.read(master, 4096))))[:3] == (255, 190, 0)  # to the vehicle
        stream = (
            b"\x00\x55"  # line noise before the first frame
            + heartbeat(1, 1, HOLD)
            + statustext(1, 1, b"ours")
            + heartbeat(1, 7, POSCTL)  # another component claiming to be the autopilot
            + statustext(1, 7, b"forged")
            + heartbeat(1, 100, 0, mavlink.MAV_AUTOPILOT_INVALID)  # a camera: passes
            + heartbeat(1, 1, HOLD)
        )
        for i in range(0, len(stream), 7):  # in pieces that split the frames
            os.write(master, stream[i : i + 7])
            time.sleep(0.002)
        assert received(mavsdk) == [(1, 1, 0), (1, 1, 253), (1, 100, 0), (1, 1, 0)]
        st = lock.stats
        assert st.locked == f"serial://{os.ttyname(slave)}:57600" and (st.sysid, st.compid) == (
            1,
            1,
        )
        assert st.impostors == 2 and st.impostor_components == {(1, 7)}
        assert lock.recent_modes(5) == [HOLD, HOLD]
        assert seen == [(f"{st.locked} component 7", 1)]
    finally:
        lock.close()
        os.close(master)
        os.close(slave)


class TcpBridge:
    """A TCP server in front of the mock's UDP port: one client, bytes relayed both ways;
    `inject(data)` adds bytes to the stream towards the client, as if from the vehicle."""

    def __init__(self, mock_port: int):
        self.mock_port = mock_port
        self.mock_addr = None
        self.writer: asyncio.StreamWriter | None = None
        self.udp = None

    async def start(self) -> int:
        bridge = self
        loop = asyncio.get_running_loop()

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr) -> None:
                bridge.mock_addr = addr
                bridge.inject(data)

        self.udp, _ = await loop.create_datagram_endpoint(
            Proto, local_addr=("127.0.0.1", self.mock_port)
        )
        self.server = await asyncio.start_server(self._client, "127.0.0.1", 0)
        return self.server.sockets[0].getsockname()[1]

    async def _client(self, reader, writer) -> None:
        self.writer = writer
        while data := await reader.read(65535):
            if self.mock_addr is not None:
                self.udp.sendto(data, self.mock_addr)

    def inject(self, data: bytes) -> None:
        if self.writer is not None:
            self.writer.write(data)

    def close(self) -> None:
        self.server.close()
        if self.writer is not None:
            self.writer.close()
        self.udp.close()


@pytest.mark.integration
@pytest.mark.timeout(90)
async def test_tcpout_to_the_mock_locks_the_autopilot_component(tmp_path) -> None:
    async with SimProcess({}, log_path=tmp_path / "mock.log") as ep:
        bridge = TcpBridge(int(ep.mavlink_url.rsplit(":", 1)[1]))
        port = await bridge.start()
        vehicle = Vehicle(f"tcpout://127.0.0.1:{port}")
        events: list = []
        vehicle.add_listener(lambda kind, value: events.append((kind, value)))
        try:
            await vehicle.connect(15.0)
            await vehicle.wait_for(lambda s: s.flight_mode == "HOLD", 5.0, "the mock's mode")
            takeoff_alt = await vehicle.get_param("MIS_TAKEOFF_ALT")  # a round trip over TCP
            for _ in range(10):  # component 2 of system 1 claims to be the autopilot in Position
                bridge.inject(heartbeat(1, 2, POSCTL))
                await asyncio.sleep(0.1)
            await asyncio.sleep(1.5)  # the mock's own heartbeats go on (1 Hz)
            st = vehicle.status
            lock = vehicle.sender_lock.stats
            modes = vehicle.sender_lock.recent_modes(32)
        finally:
            await vehicle.close()
            bridge.close()
    assert takeoff_alt > 0 and st.connected
    assert lock.locked == f"tcpout://127.0.0.1:{port}" and (lock.sysid, lock.compid) == (1, 1)
    assert lock.impostor_components == {(1, 2)} and lock.impostors == 10
    assert modes and all(m == HOLD for m in modes), modes  # only the mock's heartbeats
    assert st.flight_mode == "HOLD"  # MAVSDK never saw the forged Position mode
    assert [v for k, v in events if k == "impostor"] == [
        f"tcpout://127.0.0.1:{port} component 2 claims system 1: ignored (not the autopilot)"
    ]
