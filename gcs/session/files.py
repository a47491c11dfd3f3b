"""Low-level file helpers of the session folder: durable writes (fsync, atomic replace), the
bytes of .npz / .csv / .jsonl files, and JSON-able values. Nothing here knows a session."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import secrets
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(v: Any) -> Any:
    """``v`` as plain JSON values: mappings (keys as str), lists, numbers, str, None; arrays
    and numpy scalars converted, non-finite floats None, anything else its str()."""
    if isinstance(v, Mapping):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, bool | int | float | str):
        return v
    return str(v)


def fsync_dir(path: Path) -> None:
    """Fsync the folder ``path`` (so a rename or a new file in it reaches the disk)."""
    with contextlib.suppress(OSError):  # not supported on every platform/filesystem
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_file(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` and fsync it."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder, fsync, os.replace."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """The bytes of an (uncompressed) .npz holding ``arrays``."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def csv_bytes(columns: Mapping[str, np.ndarray]) -> bytes:
    """The bytes of a CSV with one column per entry of ``columns`` (each (N,), same N)."""
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*cols, strict=True):
        w.writerow(csv_cell(x) for x in row)
    return buf.getvalue().encode()


def csv_cell(x: Any) -> str:
    """One CSV cell: None and NaN empty, a bool 1/0, a float its repr()."""
    if isinstance(x, np.generic):
        x = x.item()
    if x is None:
        return ""
    if isinstance(x, bool):
        return "1" if x else "0"
    if isinstance(x, float):
        return "" if math.isnan(x) else repr(x)
    return str(x)


def rows_csv_bytes(rows: Sequence[Mapping[str, Any]], names: Sequence[str] | None = None) -> bytes:
    """The bytes of a CSV with one line per row: columns ``names`` (default: every key of the
    rows, in order of appearance), a missing key an empty cell."""
    if names is None:
        names = []
        for r in rows:
            names.extend(k for k in r if k not in names)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for r in rows:
        w.writerow(csv_cell(jsonable(r.get(k))) for k in names)
    return buf.getvalue().encode()


def jsonl_bytes(items: Sequence[Mapping[str, Any]]) -> bytes:
    """The bytes of a JSON-lines file, one JSON object a line."""
    return "".join(json.dumps(jsonable(e)) + "\n" for e in items).encode()


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The objects of a JSON-lines file (none when it is absent; a line cut short is skipped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # the last line of a crashed write
    return out
