"""A minimal ULog writer: the file format PX4's logger writes (PX4-Autopilot
``src/modules/logger/logger.cpp`` and ``messages.h``; format described in
``docs/en/dev_log/ulog_file_format.md``), readable by pyulog and PX4 Flight Review.

Layout: the 16-byte header (magic ``ULog\\x01\\x12\\x35``, version 1, uint64 start timestamp
[us]), then messages of ``uint16 size, uint8 type, payload``: one flag-bits message ``B``
(no compat/incompat flags, no appended data), one format ``F`` per topic
(``name:type field;...``), information ``I`` (``sys_name``, ``ver_hw``, ...), parameters ``P``,
then per topic an ``A`` (subscription: multi id 0, msg id) and its data ``D`` (msg id, fields
packed little endian without padding, ``uint64_t timestamp`` [us] first).
"""

from __future__ import annotations

import struct
from pathlib import Path

MAGIC = b"ULog\x01\x12\x35"
_TYPES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i",
    "uint32_t": "I", "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?",
    "char": "c",
}  # fmt: skip


def _field_code(ftype: str) -> str:
    base, _, n = ftype.partition("[")
    code = _TYPES[base]
    return f"{int(n[:-1])}{code}" if n else code


class ULogWriter:
    """Write one ULog file. ``topics`` maps a topic name to its fields ``[(type, name), ...]``
    (the first must be ``("uint64_t", "timestamp")``); ``info`` string information;
    ``params`` float parameters. ``write(topic, values)`` appends one sample (a flat sequence
    in field order, arrays flattened); ``close()`` ends the file."""

    def __init__(
        self,
        path: str | Path,
        start_us: int,
        topics: dict[str, list[tuple[str, str]]],
        info: dict[str, str] | None = None,
        params: dict[str, float] | None = None,
    ) -> None:
        self.path = Path(path)
        self._f = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._f.write(MAGIC + struct.pack("<BQ", 1, int(start_us)))
        self._msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        self._ids: dict[str, tuple[int, struct.Struct]] = {}
        for name, fields in topics.items():
            if fields[0] != ("uint64_t", "timestamp"):
                raise ValueError(f"{name}: the first field must be uint64_t timestamp")
            fmt = "".join(f"{t} {n};" for t, n in fields)
            self._msg(b"F", f"{name}:{fmt}".encode())
        for key, value in (info or {}).items():
            v = value.encode()
            k = f"char[{len(v)}] {key}".encode()
            self._msg(b"I", struct.pack("<B", len(k)) + k + v)
        for key, value in (params or {}).items():
            k = f"float {key}".encode()
            self._msg(b"P", struct.pack("<B", len(k)) + k + struct.pack("<f", float(value)))
        for msg_id, (name, fields) in enumerate(topics.items()):
            packer = struct.Struct("<" + "".join(_field_code(t) for t, _ in fields))
            self._ids[name] = (msg_id, packer)
            self._msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode())

    def _msg(self, kind: bytes, payload: bytes) -> None:
        self._f.write(struct.pack("<H", len(payload)) + kind + payload)

    def write(self, topic: str, values) -> None:
        """One sample of ``topic``: ``values`` flat, in field order (timestamp [us] first)."""
        msg_id, packer = self._ids[topic]
        self._msg(b"D", struct.pack("<H", msg_id) + packer.pack(*values))

    def close(self) -> int:
        """Flush and close; returns the file size [bytes]."""
        if not self._f.closed:
            self._f.close()
        return self.path.stat().st_size
