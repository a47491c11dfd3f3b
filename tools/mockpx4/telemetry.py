"""Telemetry streams on absolute deadlines.

Each stream has an interval and a next deadline on the monotonic clock; after a send the
deadline advances by exactly one interval (no drift), and a stream that fell more than one
interval behind is re-anchored to now (counted in ``late``). SET_MESSAGE_INTERVAL changes the
interval (``-1`` stops, ``0`` restores the default).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

# Message ids of the streams.
HEARTBEAT = 0
SYS_STATUS = 1
ATTITUDE = 30
ATTITUDE_QUATERNION = 31
LOCAL_POSITION_NED = 32
POSITION_TARGET_LOCAL_NED = 85
BATTERY_STATUS = 147
AUTOPILOT_VERSION = 148
EXTENDED_SYS_STATE = 245
HOME_POSITION = 242
GLOBAL_POSITION_INT = 33
GPS_GLOBAL_ORIGIN = 49

#: Stream name -> (message id, default rate [Hz]); names are the ``[telemetry]`` TOML keys. The
#: rates of PX4's offboard link (``mavlink start ... -m onboard`` in SITL's
#: ``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``), MAVLINK_MODE_ONBOARD in
#: ``src/modules/mavlink/mavlink_main.cpp`` configure_streams_to_default (release/1.14 and main
#: alike); HEARTBEAT is PX4's fixed 1 Hz.
DEFAULT_RATES: dict[str, tuple[int, float]] = {
    "HEARTBEAT": (HEARTBEAT, 1.0),
    "SYS_STATUS": (SYS_STATUS, 5.0),
    "ATTITUDE": (ATTITUDE, 100.0),
    "ATTITUDE_QUATERNION": (ATTITUDE_QUATERNION, 50.0),
    "LOCAL_POSITION_NED": (LOCAL_POSITION_NED, 30.0),
    "POSITION_TARGET_LOCAL_NED": (POSITION_TARGET_LOCAL_NED, 10.0),
    "BATTERY_STATUS": (BATTERY_STATUS, 0.5),
    "EXTENDED_SYS_STATE": (EXTENDED_SYS_STATE, 5.0),
    "HOME_POSITION": (HOME_POSITION, 0.5),
    "GLOBAL_POSITION_INT": (GLOBAL_POSITION_INT, 50.0),
    "GPS_GLOBAL_ORIGIN": (GPS_GLOBAL_ORIGIN, 1.0),
}


def telemetry_rates(table: dict) -> dict[str, float]:
    """Rates [Hz] from the ``[telemetry]`` table over the defaults; ValueError names a bad key."""
    rates = {name: hz for name, (_, hz) in DEFAULT_RATES.items()}
    for key, value in table.items():
        if key not in rates:
            raise ValueError(f"[telemetry]: unknown stream {key!r} (known: {', '.join(rates)})")
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not (0.0 <= value <= 1000.0)
        ):
            raise ValueError(f"[telemetry].{key}: expected a rate in [0, 1000] Hz, got {value!r}")
        rates[key] = float(value)
    return rates


@dataclass
class Stream:
    """One periodic message; ``interval`` [s] (inf = off), ``next`` monotonic deadline [s]."""

    name: str
    msg_id: int
    default_interval: float
    build: Callable[[], object]
    interval: float = math.inf
    next: float = math.inf
    sent: int = 0
    late: int = 0

    def set_interval(self, interval: float, now: float) -> None:
        """New interval [s] (inf stops the stream); the first send is due now."""
        self.interval = interval
        self.next = now if math.isfinite(interval) else math.inf


@dataclass
class Scheduler:
    """The set of streams, keyed by message id."""

    streams: dict[int, Stream] = field(default_factory=dict)

    def add(
        self, name: str, msg_id: int, rate_hz: float, build: Callable[[], object], now: float
    ) -> None:
        """Register a stream at ``rate_hz`` (0 = off by default)."""
        interval = 1.0 / rate_hz if rate_hz > 0 else math.inf
        s = Stream(name, msg_id, interval, build)
        s.set_interval(interval, now)
        self.streams[msg_id] = s

    def restart(self, now: float) -> None:
        """Make every running stream due at ``now`` (the start of the loop)."""
        for s in self.streams.values():
            s.set_interval(s.interval, now)

    def next_deadline(self) -> float:
        """The earliest deadline of any stream."""
        return min((s.next for s in self.streams.values()), default=math.inf)

    def due(self, now: float) -> list[Stream]:
        """Streams due at ``now``, with their deadlines advanced."""
        out = []
        for s in self.streams.values():
            if s.next <= now:
                out.append(s)
                s.sent += 1
                s.next += s.interval
                if s.next <= now:  # fell behind a whole interval: re-anchor, do not burst
                    s.late += 1
                    s.next = now + s.interval
        return out

    def set_message_interval(self, msg_id: int, interval_us: float, now: float) -> bool:
        """SET_MESSAGE_INTERVAL; False when the message is not a stream of this vehicle."""
        s = self.streams.get(int(msg_id))
        if s is None:
            return False
        if interval_us < 0:
            s.set_interval(math.inf, now)
        elif interval_us == 0:
            s.set_interval(s.default_interval, now)
        else:
            s.set_interval(interval_us * 1e-6, now)
        return True
