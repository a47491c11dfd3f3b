"""The MAVLink sender lock (gcs.mavlink_lock) on real UDP sockets, and a forged HEARTBEAT sent
to the GCS while it flies the real `mockpx4` (MAVSDK 4): ignored, counted, reported; the trial
is flown and the vehicle lands at the end, never abandoned."""

from __future__ import annotations

import asyncio
import os
import socket
import time

import pytest
from fly_helpers import flying

from gcs.mavlink_lock import SenderLock, mode_change_confirmed, parse_udpin

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

OFFBOARD, POSCTL = 6 << 16, 3 << 16  # PX4 custom modes (px4_custom_mode.h)


def heartbeat(sysid: int, custom_mode: int, mav_type: int = mavlink.MAV_TYPE_QUADROTOR) -> bytes:
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    msg = enc.heartbeat_encode(
        mav_type, mavlink.MAV_AUTOPILOT_PX4, base, custom_mode, mavlink.MAV_STATE_ACTIVE
    )
    return msg.pack(enc)


def udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    return s


def free_port() -> int:
    with udp() as s:
        return s.getsockname()[1]


@pytest.fixture
def relay():
    """A SenderLock on a free port; yields (lock, its address, MAVSDK's side socket)."""
    port = free_port()
    lock = SenderLock(f"udpin://127.0.0.1:{port}")
    inner = lock.start()
    mavsdk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mavsdk.bind(parse_udpin(inner))
    mavsdk.settimeout(1.0)
    yield lock, ("127.0.0.1", port), mavsdk
    lock.close()
    mavsdk.close()


def test_the_first_autopilot_is_locked_and_impostors_are_dropped(relay) -> None:
    lock, addr, mavsdk = relay
    gcs2, autopilot, impostor = udp(), udp(), udp()
    gcs2.sendto(heartbeat(255, 0, mavlink.MAV_TYPE_GCS), addr)  # a ground station: not locked
    autopilot.sendto(heartbeat(1, OFFBOARD), addr)
    data, relay_addr = mavsdk.recvfrom(2048)
    assert data == heartbeat(1, OFFBOARD)
    assert lock.stats.locked == autopilot.getsockname() and lock.stats.sysid == 1
    for _ in range(3):
        impostor.sendto(heartbeat(1, POSCTL), addr)
    gcs2.sendto(heartbeat(255, 0, mavlink.MAV_TYPE_GCS), addr)
    autopilot.sendto(heartbeat(1, OFFBOARD), addr)
    assert mavsdk.recvfrom(2048)[0] == heartbeat(1, OFFBOARD)  # only the autopilot's
    mavsdk.settimeout(0.3)
    with pytest.raises(TimeoutError):
        mavsdk.recvfrom(2048)
    assert lock.stats.impostors == 3 and lock.stats.others == 2
    assert lock.stats.impostor_addrs == {impostor.getsockname()}
    mavsdk.sendto(b"\xfdsetpoint", relay_addr)  # what MAVSDK sends goes to the autopilot only
    assert autopilot.recvfrom(2048)[0] == b"\xfdsetpoint"
    impostor.settimeout(0.3)
    with pytest.raises(TimeoutError):
        impostor.recvfrom(2048)
    assert lock.recent_modes(5) == [OFFBOARD, OFFBOARD]


async def test_a_mode_change_is_believed_only_after_consecutive_heartbeats(relay) -> None:
    lock, addr, _ = relay
    autopilot = udp()
    autopilot.sendto(heartbeat(1, OFFBOARD), addr)
    await asyncio.sleep(0.1)

    async def beats(modes, period=0.1):
        for m in modes:
            autopilot.sendto(heartbeat(1, m), addr)
            await asyncio.sleep(period)

    autopilot.sendto(heartbeat(1, POSCTL), addr)  # one odd heartbeat, then OFFBOARD again
    await asyncio.sleep(0.05)
    confirm = asyncio.ensure_future(mode_change_confirmed(lock, n=3, timeout_s=2.0))
    await asyncio.sleep(0.01)  # it starts counting at the odd heartbeat
    await beats([OFFBOARD, OFFBOARD])
    assert await confirm is False
    autopilot.sendto(heartbeat(1, POSCTL), addr)  # a real change: every heartbeat says so
    await asyncio.sleep(0.05)
    confirm = asyncio.ensure_future(mode_change_confirmed(lock, n=3, timeout_s=2.0))
    await asyncio.sleep(0.01)
    t0 = time.monotonic()
    await beats([POSCTL, POSCTL])
    assert await confirm is True and time.monotonic() - t0 >= 0.15
    confirm = asyncio.ensure_future(mode_change_confirmed(lock, n=3, timeout_s=0.3))
    assert await confirm is False  # no heartbeats at all: not confirmed


@pytest.mark.integration
@pytest.mark.timeout(150)
async def test_a_forged_heartbeat_does_not_make_the_gcs_abandon_the_vehicle(tmp_path) -> None:
    async with flying(tmp_path, 1) as c:
        _, port = parse_udpin(c.cfg.vehicle.url)
        forger = udp()
        loop = asyncio.get_running_loop()
        sent = []

        def forge() -> None:  # 5 Hz for 3 s: "the pilot switched to Position mode"
            if len(sent) < 15:
                forger.sendto(heartbeat(1, POSCTL), ("127.0.0.1", port))
                sent.append(time.monotonic())
                loop.call_later(0.2, forge)

        def on_event(ev) -> None:
            if ev.kind == "trial_start" and not sent:
                loop.call_later(1.0, forge)

        c.events.add_listener(on_event)
        results = await c.run()
        assert len(sent) == 15
        assert [r.status for r in results] == ["ok"]
        assert not c.pilot_control
        assert c.vehicle.sender_lock.stats.impostors >= 15
        warnings = [e.message for e in c.events.history if e.kind == "link"]
        assert any(f"{forger.getsockname()[1]} claims system 1" in m for m in warnings)
        vehicle = c.vehicle
    st = vehicle.status  # after shutdown: landed and disarmed, not left in the air
    assert c.phase in ("done", "landed") and not st.armed and st.on_ground
