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
