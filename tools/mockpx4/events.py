"""PX4's events protocol, as the mock speaks it: EVENT with sequence numbers, re-sent on
REQUEST_EVENT (RESPONSE_EVENT_ERROR when gone), CURRENT_EVENT_SEQUENCE every 3 s, and the event
metadata a GCS needs to decode them, served as PX4 serves it (COMPONENT_METADATA -> MAVLink FTP).

Follows ``src/modules/mavlink/mavlink_events.cpp`` (SendProtocol, EventBuffer),
``src/modules/mavlink/streams/COMPONENT_METADATA.hpp``, ``src/modules/mavlink/mavlink_ftp.cpp``
(OpenFileRO, ReadFile, BurstReadFile, TerminateSession, ResetSessions) and, for what is sent,
``src/modules/commander/HealthAndArmingChecks/Common.cpp`` ``Report::report`` (an
``arming_check`` summary, one event per failing check, a ``health`` summary; at most every 2 s,
at once on MAV_CMD_RUN_PREARM_CHECKS and on a refused arm (``commander.arm_events``), as
``ArmStateMachine.cpp`` runs the checks then), ``Commander::printRejectMode``
(``commander_modeswitch_not_avail``) and the failsafe's ``commander_failsafe_enter_generic``.
A refused arm sends no event of its own, as in PX4 1.14: its reason is the report.

The metadata is a libevents JSON (schema: libevents ``validation/schema.json``; PX4 builds its
``all_events.json`` the same way) holding only the mock's own events; the texts of the arming
checks are ``requirements.ARM_REASONS``, the single source of the mock's refusal reasons.
Event ids are PX4's: ``1 << 24 | fnv1a_32(name) & 0xFFFFFF`` (``px4_platform_common/events.h``).
The messages 397 and 410-413 are not in pymavlink's dialects: they are framed here (MAVLink 2).
"""

from __future__ import annotations

import json
import logging
import struct
import time
import weakref
import zlib
from collections import deque
from dataclasses import dataclass

from pymavlink.mavutil import x25crc

from . import requirements as R
from .modes import FlightMode as M

log = logging.getLogger("mockpx4.events")

MSG_FTP = "FILE_TRANSFER_PROTOCOL"
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_RUN_PREARM_CHECKS = 401
COMPONENT_METADATA = 397
# msg id: (struct format of the fields in wire order, CRC_EXTRA) from common.xml.
FRAMES = {
    397: ("<II100s", 182),  # COMPONENT_METADATA: time_boot_ms, file_crc, uri
    410: ("<IIHBBB40s", 160),  # EVENT: id, time_boot_ms, sequence, dst comp, dst sys, levels
    411: ("<HB", 106),  # CURRENT_EVENT_SEQUENCE: sequence, flags
    412: ("<HHBB", 33),  # REQUEST_EVENT: first, last, target sys, target comp
    413: ("<HHBBB", 77),  # RESPONSE_EVENT_ERROR: seq, oldest, target sys, comp, reason
}
SEQUENCE_FLAGS_RESET = 1  # MAV_EVENT_CURRENT_SEQUENCE_FLAGS_RESET
ERROR_REASON_UNAVAILABLE = 0  # MAV_EVENT_ERROR_REASON_UNAVAILABLE
BUFFER = 50  # events kept for re-sending (PX4: EventBuffer)
CURRENT_SEQUENCE_S = 3.0  # SendProtocol::current_sequence_interval
REPORT_S = 2.0  # Report::_min_reporting_interval
CHECK_S = 0.1  # the arming checks run at 10 Hz
# libevents log levels (external | internal << 4).
PROTOCOL = 0x88
CHECK_ERROR = 0x33
CRITICAL_INFO = 0x62

GENERAL_PATH = "mock/component_general.json"
EVENTS_PATH = "mock/events.json"


def event_id(name: str) -> int:
    """PX4's ``events::ID(name)``: the autopilot component (1) and a 24-bit FNV-1a hash."""
    h = 0x811C9DC5
    for c in name.encode():
        h = ((h ^ c) * 0x01000193) & 0xFFFFFFFF
    return (1 << 24) | (h & 0xFFFFFF)


# --- the metadata -----------------------------------------------------------------------
#: PX4's health components (health_component_t bits) the mock's checks name.
COMPONENTS = {
    "none": (1, "None"),
    "remote_control": (128, "Remote Control (RC or Joystick)"),
    "communication_links": (4096, "Communication links"),
    "system": (1 << 20, "System"),
    "local_position_estimate": (1 << 17, "Local position estimate"),
    "global_position_estimate": (1 << 24, "Global position estimate"),
    "mission": (1 << 18, "Mission"),
}
#: Mode groups (navigation_mode_group_t bit = 1 << nav state; PX4 "navigation_mode_groups").
GROUPS = {
    M.MANUAL: "manual", M.ALTCTL: "altctl", M.POSCTL: "posctl", M.MISSION: "mission",
    M.HOLD: "loiter", M.RTL: "rtl", M.OFFBOARD: "offboard", M.STABILIZED: "stab",
    M.TAKEOFF: "takeoff", M.LAND: "land",
}  # fmt: skip
#: navigation_mode_t of each nav state (mode_util::navigation_mode); 255 = unknown.
NAV_MODE = {
    M.MANUAL: 0, M.ALTCTL: 1, M.POSCTL: 2, M.MISSION: 3, M.HOLD: 4, M.RTL: 5,
    M.OFFBOARD: 7, M.STABILIZED: 8, M.TAKEOFF: 10, M.LAND: 11,
}  # fmt: skip
NAV_MODE_NAMES = {
    0: "manual", 1: "altctl", 2: "posctl", 3: "auto_mission", 4: "auto_loiter", 5: "auto_rtl",
    7: "offboard", 8: "stab", 10: "auto_takeoff", 11: "auto_land", 255: "unknown",
}  # fmt: skip
FAILSAFE_ACTIONS = (
    "none",
    "warn",
    "fallback_posctrl",
    "fallback_altctrl",
    "fallback_stabilized",
    "hold",
    "rtl",
    "land",
    "descend",
    "disarm",
    "terminate",
)  # fmt: skip  (failsafe_action_t = failsafe.Action values)


@dataclass(frozen=True)
class Check:
    """An arming check event: PX4's event name, the mock's text, the health component."""

    name: str
    message: str
    component: str


#: The health component of each refusal reason (``requirements.ARM_REASONS`` key).
_COMPONENT_OF = {
    R.LOCAL_POSITION: "local_position_estimate",
    R.LOCAL_POSITION_RELAXED: "local_position_estimate",
    R.LOCAL_ALT: "local_position_estimate",
    R.GLOBAL_POSITION: "global_position_estimate",
    R.MISSION: "mission",
    R.MANUAL_CONTROL: "remote_control",
    "gcs_link": "communication_links",
}
#: Every refusal reason of ``requirements.ARM_REASONS`` -> its check event.
CHECKS: dict[str, Check] = {
    key: Check(name, text, _COMPONENT_OF.get(key, "system"))
    for key, (name, text, _legacy) in R.ARM_REASONS.items()
}
OTHER_CHECK = Check("check_mock_other", "Arming check failed", "system")

_CHECK_ARGS = [
    {"name": "modes", "type": "navigation_mode_group_t"},
    {"name": "health_component_index", "type": "uint8_t"},
]


def _enum(type_: str, entries: dict[int, tuple[str, str]], bitfield: bool = False) -> dict:
    out = {
        "type": type_,
        "description": type_,
        "entries": {str(k): {"name": n, "description": d} for k, (n, d) in entries.items()},
    }
    if bitfield:
        out["is_bitfield"] = True
    return out


def events_metadata() -> dict:
    """The mock's events metadata (libevents JSON, version 2, component 1 namespace "px4")."""
    arming = {
        str(event_id("commander_arming_check_summary") & 0xFFFFFF): {
            "name": "commander_arming_check_summary",
            "message": "Arming check summary event",
            "type": "summary",
            "arguments": [
                {"name": "chunk_idx", "type": "uint8_t"},
                {"name": "error", "type": "px4::health_component_t"},
                {"name": "warning", "type": "px4::health_component_t"},
                {"name": "can_arm", "type": "px4::navigation_mode_group_t"},
                {"name": "can_run", "type": "px4::navigation_mode_group_t"},
            ],
        }
    }
    for check in [*CHECKS.values(), OTHER_CHECK]:
        arming[str(event_id(check.name) & 0xFFFFFF)] = {
            "name": check.name,
            "message": check.message,
            "arguments": _CHECK_ARGS,
        }
    health = {
        str(event_id("commander_health_summary") & 0xFFFFFF): {
            "name": "commander_health_summary",
            "message": "Health report summary event",
            "type": "summary",
            "arguments": [
                {"name": "chunk_idx", "type": "uint8_t"},
                {"name": "is_present", "type": "px4::health_component_t"},
                {"name": "error", "type": "px4::health_component_t"},
                {"name": "warning", "type": "px4::health_component_t"},
            ],
        }
    }
    default = {
        str(event_id("commander_modeswitch_not_avail") & 0xFFFFFF): {
            "name": "commander_modeswitch_not_avail",
            "message": "Switching to mode '{2}' is currently not possible",
            "type": "append_health_and_arming_messages",
            "arguments": [
                {"name": "arg0", "type": "uint32_t"},
                {"name": "arg1", "type": "px4::navigation_mode_t"},
            ],
        },
        str(event_id("commander_failsafe_enter_generic") & 0xFFFFFF): {
            "name": "commander_failsafe_enter_generic",
            "message": "Failsafe activated, triggering {2}",
            "type": "append_health_and_arming_messages",
            "arguments": [
                {"name": "arg0", "type": "uint32_t"},
                {"name": "arg1", "type": "px4::failsafe_action_t"},
            ],
        },
    }
    enums = {
        "health_component_t": _enum(
            "uint32_t", {b: (n, d) for n, (b, d) in COMPONENTS.items()}, True
        ),
        "navigation_mode_group_t": _enum(
            "uint32_t", {m.bit: (g, m.px4_name) for m, g in GROUPS.items()}, True
        ),
        "navigation_mode_t": _enum("uint8_t", {k: (v, v) for k, v in NAV_MODE_NAMES.items()}),
        "failsafe_action_t": _enum("uint8_t", {i: (a, a) for i, a in enumerate(FAILSAFE_ACTIONS)}),
    }  # fmt: skip
    return {
        "version": 2,
        "components": {
            "1": {
                "namespace": "px4",
                "enums": enums,
                "event_groups": {
                    "arming_check": {"events": arming},
                    "health": {"events": health},
                    "default": {"events": default},
                },
                "supported_protocols": ["health_and_arming_check"],
                "navigation_mode_groups": {
                    "groups": {str(m.value): [m.custom_mode] for m in GROUPS}
                },
            }
        },
    }


def _files() -> dict[str, bytes]:
    events = json.dumps(events_metadata(), separators=(",", ":")).encode()
    general = {
        "version": 1,
        "metadataTypes": [
            {"type": 4, "uri": f"mftp://{EVENTS_PATH}", "fileCrc": zlib.crc32(events)}
        ],
    }
    return {EVENTS_PATH: events, GENERAL_PATH: json.dumps(general).encode()}


FILES = _files()


# --- MAVLink 2 frames of the messages pymavlink lacks ---------------------------------
class Frame:
    """A message for ``MavlinkLink.send``: ``pack(mav)`` frames it with the link's sequence."""

    def __init__(self, msg_id: int, *fields) -> None:
        self.msg_id = msg_id
        self.seq = 0  # an EVENT's sequence number (for REQUEST_EVENT)
        self.payload = struct.pack(FRAMES[msg_id][0], *fields)

    def get_type(self) -> str:
        return f"MSG{self.msg_id}"

    def pack(self, mav) -> bytes:
        body = self.payload.rstrip(b"\0") or b"\0"  # MAVLink 2 payload truncation
        hdr = struct.pack("<BBBBBBB", len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                          self.msg_id & 0xFF) + struct.pack("<H", self.msg_id >> 8)  # fmt: skip
        mav.seq = (mav.seq + 1) % 256
        crc = x25crc(hdr + body)
        crc.accumulate(bytes([FRAMES[self.msg_id][1]]))
        return b"\xfd" + hdr + body + struct.pack("<H", crc.crc)


def parse_frame(data: bytes) -> tuple[int, int, int, tuple] | None:
    """(msg id, sysid, compid, fields) of a datagram holding one MAVLink 2 frame of a message
    in ``FRAMES``, None for anything else (or a bad CRC)."""
    if len(data) < 12 or data[0] != 0xFD:
        return None
    n = data[1]
    msg_id = data[7] | data[8] << 8 | data[9] << 16
    if msg_id not in FRAMES or len(data) < 12 + n:
        return None
    fmt, extra = FRAMES[msg_id]
    crc = x25crc(data[1 : 10 + n])
    crc.accumulate(bytes([extra]))
    if struct.unpack_from("<H", data, 10 + n)[0] != crc.crc:
        return None
    body = data[10 : 10 + n].ljust(struct.calcsize(fmt), b"\0")
    return msg_id, data[5], data[6], struct.unpack(fmt, body)


# --- what the commander reports ---------------------------------------------------------
_latest: weakref.ref | None = None


class CommanderEvents:
    """The commander's outbox of events (``commander.events``): default events to send and
    whether a report is due now. The newest one made is the one the link serves."""

    def __init__(self, commander) -> None:
        global _latest
        self.commander = weakref.proxy(commander)
        self.pending: list[tuple[str, int, bytes]] = []  # (name, log levels, arguments)
        self.report_now = True
        self.t_boot = time.monotonic()
        _latest = weakref.ref(self)

    def mode_rejected(self, mode: M) -> None:
        """Commander::printRejectMode."""
        args = struct.pack("<IB", mode.custom_mode, NAV_MODE.get(mode, 255))
        self.pending.append(("commander_modeswitch_not_avail", CRITICAL_INFO, args))

    def failsafe(self, action: int) -> None:
        """A failsafe action took effect (FailsafeBase::notifyUser)."""
        args = struct.pack("<IB", self.commander.user_mode.custom_mode, int(action))
        self.pending.append(("commander_failsafe_enter_generic", CRITICAL_INFO, args))

    def report(self) -> list[tuple[str, int, bytes]]:
        """Report::report's events for the commander's state now (arming checks as
        ``requirements.arm_failures``; armed: what stops each mode from running)."""
        c = self.commander
        # The commander's own answer for the intended mode; the checks that hold in any mode
        # (estimator, magnetometer) apply to the other modes too.
        here = R.arm_failure_keys(c.user_mode, c.flags)
        extra = [k for k in c.arm_failure_keys() if k not in here]
        modes: dict[Check, int] = {}
        can_arm = can_run = 0
        for mode in GROUPS:
            keys = R.arm_failure_keys(mode, c.flags) + extra
            if mode == M.OFFBOARD and c.deny_offboard:
                keys.append(R.OFFBOARD_SIGNAL)
            if not keys:
                can_arm |= mode.bit
            if R.can_run(mode, c.flags):
                can_run |= mode.bit
            for key in R.run_failure_keys(mode, c.flags) if c.armed else keys:
                check = CHECKS.get(key, OTHER_CHECK)
                modes[check] = modes.get(check, 0) | mode.bit
        error = 0
        out = []
        for check, mask in modes.items():
            bit = COMPONENTS[check.component][0]
            error |= bit
            out.append((check.name, CHECK_ERROR, struct.pack("<IB", mask, bit.bit_length() - 1)))
        present = COMPONENTS["system"][0] | COMPONENTS["local_position_estimate"][0]
        if c.flags.manual_control:
            present |= COMPONENTS["remote_control"][0]
        if c.flags.gcs_link:
            present |= COMPONENTS["communication_links"][0]
        summary = struct.pack("<BIIII", 0, error, 0, can_arm, can_run)
        health = struct.pack("<BIII", 0, present, 0, 0)
        return [
            ("commander_arming_check_summary", PROTOCOL, summary),
            *out,
            ("commander_health_summary", PROTOCOL, health),
        ]


def latest() -> CommanderEvents | None:
    """The outbox of the newest commander (the flight stack now running)."""
    return _latest() if _latest is not None else None


# --- the link side ----------------------------------------------------------------------
class EventsServer:
    """Sends the commander's events on ``link`` and answers the GCS (see module docstring).

    ``take(now, data)`` consumes a raw datagram of REQUEST_EVENT; ``handle(now, msg)`` consumes
    a decoded FILE_TRANSFER_PROTOCOL or COMMAND_LONG it answers; both return True if so.
    ``pump(now)`` sends what is due; call it often (the link does, on each ``receive``).
    """

    def __init__(self, link) -> None:
        self.link = link
        self.source: CommanderEvents | None = None
        self.sequence = 0  # the last sequence number sent
        self.buffer: deque[Frame] = deque(maxlen=BUFFER)
        self.sent_ids: list[str] = []  # names of the events sent, the last 200
        self._t_seq = -1e9
        self._t_report = -1e9
        self._t_check = -1e9
        self._last: list | None = None
        self._ftp_file: bytes | None = None

    def _send_event(self, name: str, levels: int, args: bytes) -> None:
        self.sequence = (self.sequence + 1) % 65536
        ms = int((time.monotonic() - self.source.t_boot) * 1000) if self.source else 0
        frame = Frame(410, event_id(name), ms, self.sequence, 0, 0, levels, args.ljust(40, b"\0"))
        frame.seq = self.sequence
        self.buffer.append(frame)
        self.sent_ids.append(name)
        del self.sent_ids[:-200]
        self.link.send(frame)

    def _send_sequence(self, now: float, reset: bool = False) -> None:
        self._t_seq = now
        flags = SEQUENCE_FLAGS_RESET if reset or not self.buffer else 0
        self.link.send(Frame(411, self.sequence, flags))

    def pump(self, now: float) -> None:
        src = latest()
        if src is None:
            return
        if src is not self.source:  # a (re)boot: a new sequence
            self.source, self.sequence, self._last = src, 0, None
            self.buffer.clear()
            self._send_sequence(now, reset=True)
        while src.pending:
            self._send_event(*src.pending.pop(0))
        try:
            if src.commander.arm_events:  # an arm was refused: ArmStateMachine ran the checks
                src.commander.arm_events.clear()
                src.report_now = True
        except ReferenceError:
            return
        if src.report_now or now - self._t_check >= CHECK_S:
            self._t_check = now
            try:
                report = src.report()
            except ReferenceError:  # the commander is gone (a reboot under way)
                return
            due = report != self._last and now - self._t_report >= REPORT_S
            if src.report_now or due:
                src.report_now = False
                self._last, self._t_report = report, now
                for ev in report:
                    self._send_event(*ev)
        if now - self._t_seq >= CURRENT_SEQUENCE_S:
            self._send_sequence(now)

    def take(self, now: float, data: bytes) -> bool:
        """REQUEST_EVENT: re-send the events asked for, or RESPONSE_EVENT_ERROR."""
        frame = parse_frame(data)
        if frame is None:
            return False
        msg_id, sysid, compid, fields = frame
        if msg_id != 412:
            return True  # another message of these only a GCS receives: ignore
        first, last, target_sys, _target_comp = fields
        if target_sys not in (0, 1):
            return True
        seq = first
        while True:
            found = next((f for f in self.buffer if f.seq == seq), None)
            if found is not None:
                self.link.send(found)
            else:
                newer = [f.seq for f in self.buffer if (f.seq - seq) % 65536 < 32768]
                oldest = newer[0] if newer else self.sequence
                self.link.send(Frame(413, seq, oldest, sysid, compid, ERROR_REASON_UNAVAILABLE))
            if seq == last:
                return True
            seq = (seq + 1) % 65536

    def handle(self, now: float, msg) -> bool:
        kind = msg.get_type()
        if kind == MSG_FTP and msg.target_system in (0, 1) and msg.target_component in (0, 1):
            self._ftp(msg)
            return True
        if kind != "COMMAND_LONG" or msg.target_system not in (0, 1):
            return False
        if msg.command == MAV_CMD_RUN_PREARM_CHECKS:
            self._ack(msg, 0)
            if self.source is not None:
                self.source.report_now = True
            return True
        if msg.command == MAV_CMD_REQUEST_MESSAGE and msg.param1 == COMPONENT_METADATA:  # NaN-safe
            self._ack(msg, 0)
            crc = zlib.crc32(FILES[GENERAL_PATH])
            uri = f"mftp://{GENERAL_PATH}".encode()
            ms = int((time.monotonic() - self.source.t_boot) * 1000) if self.source else 0
            self.link.send(Frame(397, ms, crc, uri))
            return True
        return False

    def _ack(self, msg, result: int) -> None:
        mav = self.link.mav
        sys_, comp = msg.get_srcSystem(), msg.get_srcComponent()
        self.link.send(mav.command_ack_encode(msg.command, result, 0, 0, sys_, comp))

    def _ftp(self, msg) -> None:
        """MavlinkFTP for the metadata files (read only, one session)."""
        p = bytes(msg.payload)
        seq, _session, op, size, _req, _burst, _pad, offset = struct.unpack_from("<HBBBBBBI", p)
        data = p[12 : 12 + size]

        def reply(ack: bool, body: bytes = b"", off: int = 0, burst_done: int = 0, n: int = 1):
            head = struct.pack("<HBBBBBBI", (seq + n) % 65536, 0, 128 if ack else 129,
                               len(body), op, burst_done, 0, off)  # fmt: skip
            payload = list((head + body).ljust(251, b"\0"))
            mav = self.link.mav
            self.link.send(mav.file_transfer_protocol_encode(
                0, msg.get_srcSystem(), msg.get_srcComponent(), payload))  # fmt: skip

        if op in (1, 2):  # TerminateSession, ResetSessions
            self._ftp_file = None
            reply(True)
        elif op == 4:  # OpenFileRO
            path = data.split(b"\0")[0].decode(errors="replace").lstrip("/")
            self._ftp_file = FILES.get(path)
            if self._ftp_file is None:
                reply(False, bytes([10]))  # kErrFileNotFound
            else:
                reply(True, struct.pack("<I", len(self._ftp_file)))
        elif op in (5, 15) and self._ftp_file is not None:  # ReadFile, BurstReadFile
            f = self._ftp_file
            if offset >= len(f):
                reply(False, bytes([6]))  # kErrEOF
                return
            chunks = range(offset, len(f), 239) if op == 15 else [offset]
            for i, off in enumerate(chunks):
                last = off + 239 >= len(f)
                reply(True, f[off : off + 239], off, int(op == 15 and last), i + 1)
        elif op in (5, 15):
            reply(False, bytes([4]))  # kErrInvalidSession
        else:
            reply(False, bytes([7]))  # kErrUnknownCommand
