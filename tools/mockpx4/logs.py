"""Flight logs of the mock and the MAVLink log protocol that serves them.

Logging follows PX4's logger with ``SDLOG_MODE`` 0 (PX4-Autopilot
``src/modules/logger/logger.cpp``): a ULog file opens when the vehicle arms and closes when it
disarms, topics ``vehicle_local_position`` (the estimate, NED [m], [m/s]), ``vehicle_attitude``
(q w x y z, NED <- FRD) and ``vehicle_status`` (arming_state 1 standby / 2 armed, nav_state),
logged at ``rate_hz`` with the boot timestamp [us] (``hrt_absolute_time``).

Download follows PX4's ``src/modules/mavlink/mavlink_log_handler.cpp``: LOG_REQUEST_LIST
(start, end ids) -> one LOG_ENTRY per log (``num_logs``, ``last_log_num``, ``time_utc`` 0
without GPS time, ``size``). The list is made at the request by reading the log directory:
ids count from 0 in directory-read order (``os.scandir``, as PX4's ``readdir``: the highest id
is not the newest log), and a log still being written is listed with the size it has on disk
then (short: the logger has not closed it). LOG_REQUEST_DATA (id, ofs, count) -> LOG_DATA
messages of up to 90 bytes from ``ofs`` (past the end: one LOG_DATA with count 0);
LOG_REQUEST_END stops; LOG_ERASE removes every log. PX4 paces LOG_DATA by link bandwidth; the
mock sends a request's bytes (MAVSDK asks 512 x 90 bytes at a time) at once.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from pathlib import Path

from .ulog_writer import ULogWriter

log = logging.getLogger("mockpx4.logs")

LOG_DATA_LEN = 90
TOPICS = {
    "vehicle_local_position": [
        ("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
        ("float", "vx"), ("float", "vy"), ("float", "vz"), ("float", "heading"),
        ("bool", "xy_valid"), ("bool", "z_valid"),
    ],
    "vehicle_attitude": [("uint64_t", "timestamp"), ("float[4]", "q")],
    "vehicle_status": [
        ("uint64_t", "timestamp"), ("uint8_t", "arming_state"), ("uint8_t", "nav_state"),
    ],
}  # fmt: skip
NAV_STATE = {"POSCTL": 2, "HOLD": 4, "RTL": 5, "OFFBOARD": 14, "TAKEOFF": 17, "LAND": 18}
"""vehicle_status.nav_state of each mode (PX4 msg/VehicleStatus.msg NAVIGATION_STATE_*)."""


class FlightLogs:
    """The logs of one mock process, in ``directory`` (a temporary one, removed by
    :meth:`close`, when None). ``tick`` once per physics step; ``handle`` each LOG_* message."""

    def __init__(self, link, directory: str | Path | None = None, rate_hz: float = 50.0) -> None:
        self.link = link
        self._tmp = None if directory else tempfile.TemporaryDirectory(prefix="mockpx4-logs-")
        self.dir = Path(directory or self._tmp.name)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.period_us = int(1e6 / rate_hz)
        self.files: list[tuple[Path, int]] = []  # closed logs: path, size [bytes]
        self._writer: ULogWriter | None = None
        self._next_us = 0

    # -- logging ------------------------------------------------------------------------------
    @property
    def logging(self) -> bool:
        """A log is open."""
        return self._writer is not None

    def tick(self, t_us: int, armed: bool, mode: str, pos, vel, q) -> None:
        """Open a log at arming, write samples every period, close it at disarming. ``t_us``
        boot time [us], ``mode`` the flight mode's name, ``pos`` ``vel`` (3,) NED estimate,
        ``q`` (4,) w x y z (NED <- FRD)."""
        if armed and self._writer is None:
            path = self.dir / f"log_{len(self.files) + 1:03d}.ulg"
            self._writer = ULogWriter(
                path, t_us, TOPICS, info={"sys_name": "PX4", "ver_hw": "MOCKPX4"}
            )
            self._next_us = t_us
            log.info("logging to %s", path.name)
        w = self._writer
        if w is None:
            return
        if t_us >= self._next_us or not armed:
            p, v = [float(x) for x in pos], [float(x) for x in vel]
            qw, qx, qy, qz = (float(x) for x in q)
            yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            w.write("vehicle_local_position", [t_us, *p, *v, yaw, True, True])
            w.write("vehicle_attitude", [t_us, qw, qx, qy, qz])
            w.write("vehicle_status", [t_us, 2 if armed else 1, NAV_STATE.get(mode, 0)])
            self._next_us = max(self._next_us + self.period_us, t_us)
        if not armed:
            self.files.append((w.path, w.close()))
            self._writer = None
            log.info("log %d closed (%d bytes)", len(self.files), self.files[-1][1])

    def directory_list(self) -> list[tuple[Path, int]]:
        """The logs as the directory reads now: (path, size on disk [bytes]), in ``readdir``
        order; a log being written is there with the bytes its buffered writer has put on
        disk so far (as PX4's logger, which writes in chunks)."""
        return [
            (Path(e.path), e.stat().st_size)
            for e in os.scandir(self.dir)
            if e.is_file() and e.name.endswith(".ulg")
        ]

    def close(self) -> None:
        if self._writer is not None:
            self.files.append((self._writer.path, self._writer.close()))
            self._writer = None
        if self._tmp is not None:
            self._tmp.cleanup()

    # -- MAVLink log protocol -----------------------------------------------------------------
    def handle(self, msg) -> None:
        kind = msg.get_type()
        mav = self.link.mav
        if kind == "LOG_REQUEST_LIST":
            self._listed = self.directory_list()
            n = len(self._listed)
            if n == 0:  # PX4 answers an empty list with one entry of zeros
                self.link.send(mav.log_entry_encode(0, 0, 0, 0, 0))
                return
            last = min(msg.end, n - 1)
            for i in range(max(msg.start, 0), last + 1):
                self.link.send(mav.log_entry_encode(i, n, n - 1, 0, self._listed[i][1]))
        elif kind == "LOG_REQUEST_DATA":
            listed = getattr(self, "_listed", None) or self.directory_list()
            if not 0 <= msg.id < len(listed):
                return
            path, size = listed[msg.id]
            if msg.ofs >= size:
                self.link.send(mav.log_data_encode(msg.id, msg.ofs, 0, bytes(LOG_DATA_LEN)))
                return
            with open(path, "rb") as f:
                f.seek(msg.ofs)
                data = f.read(min(msg.count, size - msg.ofs))
            for k in range(0, len(data), LOG_DATA_LEN):
                chunk = data[k : k + LOG_DATA_LEN]
                self.link.send(
                    mav.log_data_encode(msg.id, msg.ofs + k, len(chunk), chunk.ljust(90, b"\0"))
                )
        elif kind == "LOG_ERASE":
            for path, _ in self.files:
                path.unlink(missing_ok=True)
            self.files.clear()
            self._listed = []
        # LOG_REQUEST_END: nothing is streaming between requests here
