"""Write small PX4 ULog files for tests with pyulog's own writer (``ULog.write_ulog``).

pyulog 1.x can write a log it holds in memory but has no public constructor for one, so this
builds the in-memory form (message formats and one ``ULog.Data`` per topic) from plain arrays
and lets pyulog serialise it.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from pyulog import ULog

from learner import identification as idf


def write_ulog(path: Path, topics: dict[str, dict[str, tuple[str, np.ndarray]]]) -> None:
    """Write ``topics`` ({topic: {field: (ulog type, values (M,))}}) to a ULog file at ``path``.

    Every topic needs a ``timestamp`` field of type ``uint64_t`` [us] first.
    """
    ulog = ULog(None)
    formats = {}
    for name, fields in topics.items():
        if next(iter(fields)) != "timestamp":
            raise ValueError(f"topics[{name!r}]: the first field must be 'timestamp'")
        text = name + ":" + "".join(f"{kind} {field};" for field, (kind, _) in fields.items())
        formats[name] = ULog.MessageFormat(text.encode(), None)
    ulog._message_formats = formats
    data_list = []
    for msg_id, (name, fields) in enumerate(topics.items()):
        added = ULog._MessageAddLogged(struct.pack("<BH", 0, msg_id) + name.encode(), None, formats)
        n = len(fields["timestamp"][1])
        rows = np.zeros(n, dtype=added.dtype)
        for field, (_, values) in fields.items():
            rows[field] = values
        added.buffer = bytearray(rows.tobytes())
        data_list.append(ULog.Data(added))
    ulog._data_list = data_list
    ulog._start_timestamp = int(min(int(f["timestamp"][1][0]) for f in topics.values()))
    ulog.write_ulog(str(path))


T0_US = 5_000_000  # log start [us]
# Known per-axis closed loops (K, wn, zeta, delay) used to synthesise the log.
TRUE = {"n": (1.0, 1.5, 0.7, 0.10), "e": (0.95, 1.2, 0.8, 0.12), "d": (1.0, 2.5, 0.9, 0.06)}


def make_log(path: Path, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Hover, then a 0.5 m doublet on N, E and D in turn; setpoints 50 Hz, positions 100 Hz.

    Setpoints are NaN for the first 2 s (take-off in a non-position mode) and between the
    experiments (3 separate stretches of position control).
    """
    hover = np.array([0.2, -0.1, -1.5])
    t_y = np.arange(0.0, 41.0, 0.01)
    t_u = np.arange(0.0, 41.0, 0.02)
    u = np.full((t_u.size, 3), np.nan)
    y = np.tile(hover, (t_y.size, 1))
    for i, name in enumerate("ned"):
        k, wn, zeta, delay = TRUE[name]
        a, b = 2.0 + 13.0 * i, 2.0 + 13.0 * i + 12.0  # a 12 s stretch per axis
        sel_u = (t_u >= a) & (t_u < b)
        tau = t_u[sel_u] - a
        u[sel_u] = hover
        u[sel_u, i] += 0.5 * ((tau >= 1.0) * 1.0 - 2.0 * (tau >= 5.0) + (tau >= 9.0))
        # The plant sees the held setpoint; simulate on the 100 Hz grid of the positions.
        sel_y = (t_y >= a) & (t_y < b)
        idx = np.searchsorted(t_u, t_y[sel_y], side="right") - 1
        u_y = u[idx, i]
        resp = idf.simulate(
            [k * wn**2], [1.0, 2 * zeta * wn, wn**2], delay, t_y[sel_y], u_y - u_y[0]
        )
        y[sel_y, i] = hover[i] + resp
    y += rng.normal(0.0, 0.002, y.shape)
    write_ulog(
        path,
        {
            "vehicle_local_position": {
                "timestamp": ("uint64_t", (T0_US + t_y * 1e6).round().astype(np.uint64)),
                "x": ("float", y[:, 0]),
                "y": ("float", y[:, 1]),
                "z": ("float", y[:, 2]),
                "vx": ("float", np.zeros(t_y.size)),
            },
            "vehicle_local_position_setpoint": {
                "timestamp": ("uint64_t", (T0_US + t_u * 1e6).round().astype(np.uint64)),
                "x": ("float", u[:, 0]),
                "y": ("float", u[:, 1]),
                "z": ("float", u[:, 2]),
                "yaw": ("float", np.zeros(t_u.size)),
            },
        },
    )
    return {"t_y": t_y, "y": y, "t_u": t_u, "u": u}
