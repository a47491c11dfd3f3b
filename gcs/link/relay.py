"""Other ground stations alongside the GCS (`vehicle.forward`): QGroundControl on a safety
pilot's laptop sees the vehicle the GCS flies.

PX4 has one offboard link, and the sender lock (`gcs.link.lock`) relays it to MAVSDK alone.
:class:`StationRelay` holds one UDP socket per station (``udpout://HOST:PORT``: the GCS sends
to the station, e.g. QGroundControl listening on 14550, and believes only that address;
``udpin://HOST:PORT``: the GCS listens and the first address that sends there is the
station). The lock drives it from its own select loop:

- to the stations: every frame the lock accepted from the locked autopilot (after its address
  and component checks), nothing else (never what MAVSDK or another station sends). PX4 sends
  its answers to the link's peer, so the answers to a station's reads (PARAM_VALUE, MISSION_*)
  come back on the vehicle link and reach every station and MAVSDK; MAVSDK ignores what it did
  not ask for (a COMMAND_ACK addressed to another system, `mavlink_command_sender.cpp`; a
  PARAM_VALUE of another name, `mavlink_parameter_client.cpp`). A PARAM_VALUE of the name it
  waits for is its answer: the same value for a read; during a write (`gcs px4 setup`) a
  stale one makes it send the PARAM_SET again, one of its retries.
- from a station: to the vehicle only, never to MAVSDK. By default only reads pass
  (:data:`READS`, an allow-list); everything else is dropped, counted per message name
  (``Station.dropped``) and reported (``on_drop``, at most once per REPORT_S per message and
  station). ``commands=True`` (`vehicle.forward_commands`) lets everything pass. In both cases a
  frame claiming the autopilot's system id, or this GCS's own (MAVSDK's: PX4 would address its
  COMMAND_ACKs to MAVSDK), is dropped as an impostor.

What is not a read, and why some reads are dropped too:
- REQUEST_DATA_STREAM and MAV_CMD_SET_MESSAGE_INTERVAL change the rates of the one link, which
  the GCS has set for its own telemetry (`gcs.link.vehicle`): commands.
- MAVLink FTP (FILE_TRANSFER_PROTOCOL), even its read opcodes: PX4 keeps one FTP session per
  link (`src/modules/mavlink/mavlink_ftp.cpp`, ``_session_info``, session 0 for every sender),
  which MAVSDK uses to fetch PX4's events metadata (`gcs.link.events`); a station's
  OpenFileRO, TerminateSession or ResetSessions would close or replace it. QGroundControl works
  without (it falls back to the parameter metadata it ships).
- TIMESYNC: PX4 keeps one clock offset per link (`src/modules/mavlink/mavlink_timesync.cpp`);
  a station's answers to PX4's requests would mix another computer's clock into the offset the
  ``capture`` mocap timestamps are converted with. SYSTEM_TIME sets PX4's clock: dropped.
- LOG_REQUEST_*: PX4 streams one log download per link, which the GCS uses after landing
  (`gcs.px4.logs`); LOG_ERASE erases the flight's logs.
- MAV_CMD_REQUEST_MESSAGE (in COMMAND_LONG or COMMAND_INT) passes: PX4 sends the message once
  and changes nothing (`src/modules/mavlink/mavlink_receiver.cpp`, handle_message_command_both).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from gcs.link.transports import UdpLink, parse_url

__all__ = ["READS", "Station", "StationRelay", "allowed", "message_name"]

log = logging.getLogger(__name__)

MAV_TYPE_GCS = 6
MAV_CMD_REQUEST_MESSAGE = 512
COMMANDS = frozenset({mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT})
READS = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT,  # 0, of a ground station only (`allowed`)
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,  # 20
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,  # 21
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,  # 40
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,  # 43
    mavlink.MAVLINK_MSG_ID_MISSION_ACK,  # 47: the end of a download (uploads cannot start)
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,  # 51
})  # fmt: skip
"""Message ids a station may send the vehicle by default (see the module docstring); COMMAND_LONG
and COMMAND_INT pass only as MAV_CMD_REQUEST_MESSAGE."""

REPORT_S = 30.0
"""A station's dropped message is reported at its first drop, then at most this often [s]."""


def allowed(msgid: int, payload: bytes) -> bool:
    """Whether a station's frame (message id, payload as sent: MAVLink 2 may truncate trailing
    zeros) is a read that passes to the vehicle by default: :data:`READS` (a HEARTBEAT only of a
    ground station, type MAV_TYPE_GCS) and MAV_CMD_REQUEST_MESSAGE."""
    if msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
        return payload.ljust(9, b"\0")[4] == MAV_TYPE_GCS  # custom_mode u32, then type
    if msgid in COMMANDS:
        return command_id(payload) == MAV_CMD_REQUEST_MESSAGE
    return msgid in READS


def command_id(payload: bytes) -> int:
    """The MAV_CMD of a COMMAND_LONG or COMMAND_INT payload (uint16 after 28 bytes in both)."""
    return struct.unpack_from("<H", payload.ljust(30, b"\0"), 28)[0]


def message_name(msgid: int, payload: bytes = b"") -> str:
    """A message's name (COMMAND_LONG and COMMAND_INT with their MAV_CMD's name)."""
    cls = mavlink.mavlink_map.get(msgid)
    name = cls.msgname if cls is not None else f"message {msgid}"
    if msgid in COMMANDS and payload:
        cmd = command_id(payload)
        entry = mavlink.enums["MAV_CMD"].get(cmd)
        name += f" {entry.name if entry is not None else cmd}"
    return name


@dataclass
class Station:
    """One ground station: ``name`` its URL, ``link`` its socket (`gcs.link.transports.UdpLink`,
    ``peer`` None until a ``udpin://`` station has spoken); ``sent`` datagrams forwarded to it;
    ``passed`` frames it sent that went to the vehicle; ``dropped`` {message name: frames
    dropped}; ``impostors`` frames claiming the autopilot's or this GCS's system; ``others``
    datagrams from other addresses; ``reported`` {message name: monotonic time of its last
    report [s]}."""

    name: str
    link: UdpLink
    sent: int = 0
    passed: int = 0
    dropped: collections.Counter = field(default_factory=collections.Counter)
    impostors: int = 0
    others: int = 0
    reported: dict = field(default_factory=dict)


class StationRelay:
    """The stations of `urls` (``udpout://`` or ``udpin://``; ValueError names another);
    ``commands``: let them command the vehicle (every frame passes but impostors).
    ``on_drop(text)`` is called on the lock's thread with each report of a dropped frame.
    ``open()`` opens the sockets (OSError naming the URL), ``close()`` closes them."""

    def __init__(
        self,
        urls: Iterable[str],
        commands: bool = False,
        on_drop: Callable[[str], None] | None = None,
    ) -> None:
        self.specs = []
        for url in urls:
            spec = parse_url(url)
            if spec is None or spec.kind not in ("udpout", "udpin"):
                raise ValueError(f"vehicle.forward: expected udpout:// or udpin://, got {url!r}")
            self.specs.append(spec)
        self.commands = bool(commands)
        self.on_drop = on_drop
        self.stations: list[Station] = []
        self._by_fd: dict[int, Station] = {}

    def open(self) -> None:
        try:
            for spec in self.specs:
                station = Station(spec.url, UdpLink(spec))
                self.stations.append(station)
                self._by_fd[station.link.sock.fileno()] = station
        except OSError:
            self.close()
            raise

    def close(self) -> None:
        for station in self.stations:
            station.link.close()
        self._by_fd.clear()

    def fds(self) -> list[int]:
        """The stations' sockets, for the lock's select()."""
        return list(self._by_fd)

    def send(self, data: bytes) -> None:
        """What the locked autopilot sent (whole frames), to every station that has a peer."""
        for station in self.stations:
            if station.link.peer is not None:
                station.link.write(data)
                station.sent += 1

    def read(self, fd: int) -> tuple[Station | None, bytes]:
        """One datagram of the station on `fd`: (station, bytes), or (None, b"") when it came
        from another address (counted) or could not be read."""
        station = self._by_fd.get(fd)
        if station is None:
            return None, b""
        try:
            (data, addr), *_ = station.link.read()
        except OSError:  # e.g. ICMP port unreachable: nobody listens at the station yet
            return None, b""
        link = station.link
        if link.peer is None:
            link.peer = addr  # udpin://: the first sender is the station
            log.info("MAVLink: ground station %s at %s", station.name, _name(addr))
        if addr != link.peer:
            station.others += 1
            return None, b""
        return station, data

    def admit(
        self,
        station: Station,
        parsed: Iterable[tuple[int, int, int, bytes, bytes]],
        autopilot: int | None,
        own: int | None,
    ) -> bytes:
        """The frames of `parsed` ((sysid, compid, msgid, payload, frame bytes) of one datagram
        of `station`) that go on to the vehicle: reads (or everything with ``commands``), none
        claiming system `autopilot` (the locked one) or `own` (this GCS's MAVSDK)."""
        out = []
        for sysid, _, msgid, payload, frame in parsed:
            if sysid in (autopilot, own):
                station.impostors += 1
                if station.impostors == 1:
                    who = "the autopilot's" if sysid == autopilot else "this GCS's"
                    self._report(f"ground station {station.name} claims {who} system {sysid}: "
                                 "its frames are dropped")  # fmt: skip
                continue
            if self.commands or allowed(msgid, payload):
                out.append(frame)
                station.passed += 1
                continue
            name = message_name(msgid, payload)
            station.dropped[name] += 1
            now = time.monotonic()
            if now - station.reported.get(name, -REPORT_S) >= REPORT_S:
                station.reported[name] = now
                n = station.dropped[name]
                self._report(f"ground station {station.name} sent {name}: dropped ({n} so far; "
                             "vehicle.forward_commands is off)")  # fmt: skip
        return b"".join(out)

    def dropped(self) -> dict[str, dict[str, int]]:
        """{station URL: {message name: frames dropped}} of every station that had any."""
        return {s.name: dict(s.dropped) for s in self.stations if s.dropped}

    def summary(self) -> str:
        """One line of what the stations sent that was dropped ("" if nothing)."""
        parts = []
        for name, counts in self.dropped().items():
            items = ", ".join(f"{k} x{v}" for k, v in sorted(counts.items()))
            parts.append(f"{name}: {items}")
        return "; ".join(parts)

    def _report(self, text: str) -> None:
        log.warning("MAVLink: %s", text)
        if self.on_drop is not None:
            with contextlib.suppress(Exception):  # a listener must never stop the relay
                self.on_drop(text)


def _name(addr: object) -> str:
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
