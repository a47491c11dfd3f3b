"""The MAVLink sender lock (gcs.link.lock) on real UDP sockets, and forged HEARTBEATs sent
to the GCS while it flies the real `mockpx4` (MAVSDK 4): from another address they are
ignored, counted, reported and the trial is flown; from the autopilot's own address (a relay
injecting heartbeats among the autopilot's own, then rewriting them all) the heartbeats never
confirm a change, or PX4's position target contradicts them, so the GCS streams on and then
lands, never abandoning the vehicle as if a pilot had it."""

from __future__ import annotations

import asyncio
import os
import socket
import time

import pytest
from fly_helpers import flying, relayed_mock

from gcs.engine.campaign import Campaign
from gcs.engine.safety.takeover import DOUBT_LAND_S, heartbeats_left, is_offboard, trailing_run
from gcs.link.lock import SenderLock, parse_udpin
from mission.plan import build_plan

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


def parse_url(url: str) -> tuple[str, int]:
    host, _, port = url.split("://", 1)[1].rpartition(":")
    return host, int(port)


def free_port() -> int:
    with udp() as s:
        return s.getsockname()[1]


@pytest.fixture
def relay():
    """A SenderLock on a free port; yields (lock, its address, MAVSDK's side socket)."""
    port = free_port()
    lock = SenderLock(f"udpin://127.0.0.1:{port}")
    inner = lock.start()
    mavsdk = udp()
    mavsdk.sendto(heartbeat(255, 0, mavlink.MAV_TYPE_GCS), parse_url(inner))  # MAVSDK: udpout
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


async def test_a_mode_change_is_believed_only_after_heartbeats_over_more_than_a_period(
    relay,
) -> None:
    lock, addr, _ = relay
    autopilot = udp()

    async def beats(modes, period):
        for m in modes:
            autopilot.sendto(heartbeat(1, m), addr)
            await asyncio.sleep(period)

    await beats([OFFBOARD, OFFBOARD], 0.05)
    await beats([POSCTL] * 5, 0.05)  # a burst between two of the autopilot's heartbeats
    assert not heartbeats_left(lock.recent_beats())  # 5 beats, but over 0.2 s only
    await beats([OFFBOARD], 0.05)
    assert trailing_run(lock.recent_beats()) == []
    await beats([POSCTL] * 3, 0.65)  # every heartbeat over 1.3 s says Position
    assert heartbeats_left(lock.recent_beats())
    assert [is_offboard(m) for m in lock.recent_modes(4)] == [True, False, False, False]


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


def as_posctl(data: bytes) -> bytes:
    """The datagram with every HEARTBEAT re-encoded as the same autopilot in Position mode
    (armed flag, status and sequence kept)."""
    parser = mavlink.MAVLink(None)
    out = b""
    for msg in parser.parse_buffer(data) or []:
        if msg.get_type() != "HEARTBEAT":
            return data
        enc = mavlink.MAVLink(
            None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent()
        )
        enc.seq = msg.get_seq()
        forged = enc.heartbeat_encode(
            msg.type, msg.autopilot, msg.base_mode, POSCTL, msg.system_status, msg.mavlink_version
        )
        out += forged.pack(enc)
    return out or data


@pytest.mark.integration
@pytest.mark.timeout(150)
async def test_heartbeats_forged_from_the_autopilots_address_end_in_a_landing(tmp_path) -> None:
    async with relayed_mock(tmp_path) as (relay, cfg):
        c = Campaign(build_plan(cfg), n_trials=2)
        loop = asyncio.get_running_loop()
        forged: list[float] = []
        interleaved: list = []

        def inject() -> None:  # 5 Hz "Position mode" among the autopilot's own heartbeats
            if not forged:
                forged.append(time.monotonic())
            if time.monotonic() - forged[0] < 1.6:
                relay.transport.sendto(heartbeat(1, POSCTL), relay.gcs)
                loop.call_later(0.2, inject)
            else:  # then a man in the middle: every heartbeat the GCS gets says Position mode
                interleaved.extend(c.vehicle.sender_lock.recent_beats())
                relay.rewrite = as_posctl

        def on_event(ev) -> None:
            if ev.kind == "trial_start" and not forged:
                loop.call_later(0.5, inject)

        c.events.add_listener(on_event)
        try:
            await c.connect()
            results = await c.run()
            pilot = c.pilot_control
            lock = c.vehicle.sender_lock.stats
            vehicle = c.vehicle
        finally:
            await c.shutdown()
    assert forged, "the trial never started"
    t0 = forged[0]
    statuses = [r.status for r in results]
    assert any(s.startswith("aborted: mode unconfirmed") for s in statuses), statuses
    assert not pilot and lock.impostors == 0  # the lock cannot tell: same address
    # interleaved with the autopilot's own OFFBOARD heartbeats, the forged ones never made a run
    beats = [(t, m) for t, m in interleaved if t >= t0]
    assert {is_offboard(m) for _, m in beats} == {True, False} and not heartbeats_left(beats)
    warnings = [e for e in c.events.history if e.level == "warning" and e.t > t0]
    assert any("not believed" in e.message for e in warnings), [e.message for e in warnings]
    landing = [
        e for e in c.events.history if e.kind == "failsafe" and "mode unconfirmed" in e.message
    ]
    assert landing and DOUBT_LAND_S <= landing[0].t - t0 <= DOUBT_LAND_S + 2.5
    # until then the GCS streamed on: setpoints reached the vehicle at the stream rate
    rate = relay.rate("SET_POSITION_TARGET_LOCAL_NED", t0 + 0.5, t0 + DOUBT_LAND_S - 0.5)
    assert rate >= 0.8 * cfg.trajectory.stream_rate, rate
    ph = [e.data["phase"] for e in c.events.history if e.kind == "phase"]
    assert "pilot" not in ph and "land" in ph[ph.index("trial") :], ph
    assert c.phase == "done" and ph[-2:] == ["landed", "done"], ph
    assert not vehicle.status.armed and vehicle.status.on_ground  # landed, not abandoned
