"""Autopilot commands refused or lost on the way, flown against the simulated PX4 through a
hostile MAVLink path: the GCS never exits first, the vehicle ends on the ground (or in a
pilot's hands) with the GCS still commanding, and the user sees one line with the reason."""

from __future__ import annotations

import asyncio
import os
import time

import pytest
from fly_helpers import mock_mavlink_port, relayed_mock, send_set_mode

from gcs.engine.campaign import Campaign, CampaignError
from mission.plan import build_plan

pytestmark = pytest.mark.integration

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

NAV_LAND, NAV_TAKEOFF = mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_TAKEOFF


def deny_ack_of(command: int):
    """A rewrite of the autopilot's datagrams: every COMMAND_ACK of `command` says DENIED
    (the command itself reached the vehicle and is carried out: only its answer is forged)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True

    def rewrite(data: bytes) -> bytes:
        out = b""
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                enc = mavlink.MAVLink(None, msg.get_srcSystem(), msg.get_srcComponent())
                enc.seq = msg.get_seq()
                forged = enc.command_ack_encode(command, mavlink.MAV_RESULT_DENIED)
                out += forged.pack(enc)
            else:
                out += bytes(msg.get_msgbuf())
        return out

    return rewrite


def is_land(msg) -> bool:
    return msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and msg.command == NAV_LAND


@pytest.mark.timeout(150)
async def test_a_denied_take_off_ack_ends_landed_and_disarmed(tmp_path) -> None:
    async with relayed_mock(tmp_path) as (relay, cfg):
        relay.rewrite = deny_ack_of(NAV_TAKEOFF)
        c = Campaign(build_plan(cfg), n_trials=1)
        try:
            await c.connect()
            with pytest.raises(CampaignError) as err:
                await c.takeoff()
            st = c.vehicle.status
            down, armed, phase = st.on_ground, st.armed, c.phase
            warnings = [e.message for e in c.events.history if e.level == "warning"]
        finally:
            await c.shutdown()
    assert str(err.value).startswith("takeoff refused: COMMAND_DENIED"), err.value
    assert down and not armed and phase == "landed", (down, armed, phase)
    assert any(w.startswith("take-off stopped: takeoff refused") for w in warnings), warnings
    assert relay.arrivals.get("COMMAND_LONG"), "the GCS commanded the landing"


@pytest.mark.timeout(180)
async def test_a_dropped_land_is_commanded_again_until_the_vehicle_is_down(tmp_path) -> None:
    async with relayed_mock(tmp_path) as (relay, cfg):
        c = Campaign(build_plan(cfg), n_trials=1)
        try:
            await c.connect()
            await c.takeoff()
            t_drop = time.monotonic()
            relay.drop = lambda m: is_land(m) and time.monotonic() - t_drop < 8.0
            await c.land()
            st = c.vehicle.status
            down, armed, phase = st.on_ground, st.armed, c.phase
            warnings = [e.message for e in c.events.history if e.level == "warning"]
        finally:
            await c.shutdown()
    assert down and not armed and phase == "landed", (down, armed, phase)
    assert relay.dropped, "Land was dropped on the way"
    assert any("landing, try 1" in w for w in warnings), warnings


def held(c) -> bool:
    return any("holding; Land again" in e.message for e in c.events.history)


@pytest.mark.timeout(180)
async def test_land_never_arriving_holds_and_hands_over_to_the_pilot(tmp_path) -> None:
    """Land never reaches the vehicle: the GCS puts it in Hold, goes on commanding Land and
    never exits while it flies; a pilot then switches to Position mode and the GCS stops
    commanding: the vehicle is in the pilot's hands, still armed, in the air (a safety pilot's
    RC link: PX4 allows Position mode only with manual control)."""
    async with relayed_mock(tmp_path, sim={"rc": True}) as (relay, cfg):
        c = Campaign(build_plan(cfg), n_trials=1)
        try:
            await c.connect()
            await c.takeoff()
            relay.drop = is_land
            land = asyncio.ensure_future(c.land())
            deadline = time.monotonic() + 40.0
            while time.monotonic() < deadline and not held(c):  # three tries, then Hold
                await asyncio.sleep(0.2)
            await asyncio.sleep(2.0)  # Hold reported by the heartbeat
            still_landing = not land.done()
            mode_then = c.vehicle.status.flight_mode
            send_set_mode(mock_mavlink_port(tmp_path / "mock.log"), 3)  # a pilot: POSCTL
            await asyncio.wait_for(land, 20.0)
            st = c.vehicle.status
            pilot, armed, in_air = c.pilot_control, st.armed, st.in_air
            warnings = [e.message for e in c.events.history if e.level == "warning"]
        finally:
            relay.drop = None
            c.flight.pilot_control = False  # the test's pilot hands back: land it at the end
            await c.shutdown()
    assert still_landing, "the GCS gave up landing while the vehicle flew"
    assert mode_then == "HOLD", mode_then
    assert any("holding; Land again every" in w for w in warnings), warnings
    assert pilot and armed and in_air
