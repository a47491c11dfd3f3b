"""An independent protobuf reader for the tests: parses the FileDescriptorSet a Foxglove
channel carries as its schema (the bytes of an MCAP schema record or a WebSocket
``advertise``) and decodes messages with it into dicts, by the protobuf wire format alone
(no generated code, no protobuf library, nothing of the GCS)."""

from __future__ import annotations

import struct
from typing import Any

_DEFAULTS = {1: 0.0, 2: 0.0, 8: False, 9: "", 12: b""}  # double float bool string bytes


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return out, i


def fields(buf: bytes) -> list[tuple[int, int, Any]]:
    """(field number, wire type, raw value) of each field of a message, in order."""
    out, i = [], 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(buf, i)
        elif wt == 1:
            v, i = buf[i : i + 8], i + 8
        elif wt == 5:
            v, i = buf[i : i + 4], i + 4
        elif wt == 2:
            n, i = _varint(buf, i)
            v, i = buf[i : i + n], i + n
        else:
            raise ValueError(f"wire type {wt}")
        out.append((num, wt, v))
    return out


def _str(b: bytes) -> str:
    return b.decode()


class Schemas:
    """Message types of a FileDescriptorSet: full name -> {number: (name, type, type name,
    repeated)}."""

    def __init__(self, descriptor_set: bytes) -> None:
        self.types: dict[str, dict[int, tuple[str, int, str, bool]]] = {}
        for num, _, fdp in fields(descriptor_set):
            if num != 1:
                continue
            package = next((_str(v) for n, _, v in fields(fdp) if n == 2), "")
            for n, _, dp in fields(fdp):
                if n == 4:
                    self._message(package, dp)

    def _message(self, prefix: str, dp: bytes) -> None:
        parts = fields(dp)
        name = next(_str(v) for n, _, v in parts if n == 1)
        full = f"{prefix}.{name}" if prefix else name
        table: dict[int, tuple[str, int, str, bool]] = {}
        for n, _, v in parts:
            if n == 2:  # FieldDescriptorProto: 1 name, 3 number, 4 label, 5 type, 6 type_name
                f = {k: val for k, _, val in fields(v)}
                table[f[3]] = (_str(f[1]), f[5], _str(f.get(6, b"")).lstrip("."), f[4] == 3)
            elif n == 3:
                self._message(full, v)
        self.types[full] = table

    def decode(self, type_name: str, buf: bytes) -> dict[str, Any]:
        table = self.types[type_name]
        out: dict[str, Any] = {}
        for name, ftype, _, rep in table.values():
            out[name] = [] if rep else (None if ftype == 11 else _DEFAULTS.get(ftype, 0))
        for num, wt, raw in fields(buf):
            if num not in table:
                continue
            name, ftype, tname, rep = table[num]
            if rep and wt == 2 and ftype in (1, 2, 3, 4, 5, 8, 13, 14):  # packed scalars
                vals = self._packed(ftype, raw)
            else:
                vals = [self._value(ftype, tname, raw)]
            if rep:
                out[name].extend(vals)
            else:
                out[name] = vals[-1]
        return out

    def _packed(self, ftype: int, raw: bytes) -> list[Any]:
        if ftype == 1:
            return list(struct.unpack(f"<{len(raw) // 8}d", raw))
        if ftype == 2:
            return list(struct.unpack(f"<{len(raw) // 4}f", raw))
        out, i = [], 0
        while i < len(raw):
            v, i = _varint(raw, i)
            out.append(v)
        return out

    def _value(self, ftype: int, tname: str, raw: Any) -> Any:
        if ftype == 1:
            return struct.unpack("<d", raw)[0]
        if ftype == 2:
            return struct.unpack("<f", raw)[0]
        if ftype == 9:
            return _str(raw)
        if ftype == 12:
            return bytes(raw)
        if ftype == 11:
            return self.decode(tname, raw)
        if ftype == 8:
            return bool(raw)
        return raw  # varint kinds: int, uint, enum (all non-negative here)


def stamp_ns(ts: dict[str, Any] | None) -> int:
    """A decoded google.protobuf.Timestamp in ns."""
    return 0 if ts is None else int(ts["seconds"]) * 10**9 + int(ts["nanos"])
