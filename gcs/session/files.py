"""Low-level file helpers of the session folder: durable writes (fsync, atomic replace), the
bytes of .npz / .csv / .jsonl files, JSON-able values, and the bounded readers every reader of a
session's files goes through (:func:`read_bytes`, :func:`read_npz`). Nothing here knows a
session's layout."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import secrets
import stat
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.lib import format as npy_format

from gcs.session.errors import SessionError, SessionFormatError

NPZ_MAX_BYTES = 512 << 20
"""The most an .npz of a session may hold once read [bytes], all its arrays together."""
NPZ_MAX_MEMBERS = 1024
"""The most arrays an .npz of a session may hold."""
TEXT_MAX_ITEMSIZE = 4096
"""The widest element of a text array (``<U..``, ``|S..``) [bytes]."""
_NUMERIC_KINDS = "biufc"  # bool, signed and unsigned integers, floats, complex numbers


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


def read_bytes(path: Path, limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them: SessionError naming
    it when it is not a regular file (a device is never read), unreadable or larger."""
    try:
        with open(path, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                raise SessionError(f"{path}: not a regular file")
            data = f.read(limit + 1)
    except OSError as exc:
        raise SessionError(f"{path}: unreadable ({exc.strerror or type(exc).__name__})") from None
    if len(data) > limit:
        raise SessionFormatError(f"{path}: larger than {limit >> 20} MB", path=path)
    return data


def read_jsonl(path: Path, limit: int) -> list[tuple[int, Any]]:
    """``(line number, value)`` of every line of a JSON-lines file of at most ``limit`` bytes
    (none when it is absent; a line that does not parse, as a crash cuts the last one short,
    is skipped). The values are not checked: `gcs.session.schema` does."""
    if not path.exists():
        return []
    text = read_bytes(path, limit).decode("utf-8", errors="replace")
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append((n, json.loads(line)))
        except (ValueError, RecursionError):
            continue  # the last line of a crashed write
    return out


def read_npz(
    path: Path, names: Iterable[str] | None = None, *, max_bytes: int = NPZ_MAX_BYTES
) -> dict[str, np.ndarray]:
    """The arrays of the .npz ``path`` (only ``names`` when given; those it lacks are left
    out), each bounded by its .npy header BEFORE anything is allocated: plain numbers or short
    text only (no objects, records or dates), a shape whose elements fit ``max_bytes`` with
    the arrays read before it, and the data really there. SessionFormatError naming the file
    and the array otherwise, SessionError when it is not a readable .npz."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise SessionError(f"{path}: unreadable ({exc.strerror or type(exc).__name__})") from None
    if not path.is_file():
        raise SessionError(f"{path}: not a regular file")
    if size > 2 * max_bytes:
        raise SessionFormatError(f"{path}: larger than {2 * max_bytes >> 20} MB", path=path)
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            if len(infos) > NPZ_MAX_MEMBERS:
                raise SessionFormatError(
                    f"{path}: holds {len(infos)} members, more than {NPZ_MAX_MEMBERS}", path=path
                )
            members = {}
            for info in infos:
                if not info.filename.endswith(".npy") or info.is_dir():
                    raise SessionFormatError(f"{path}: {info.filename}: not an array", path=path)
                members[info.filename[:-4]] = info
            wanted = list(members) if names is None else [k for k in names if k in members]
            left = max_bytes
            for key in wanted:
                with zf.open(members[key]) as f:
                    out[key] = _read_npy(f, path, key, left)
                left -= out[key].nbytes
    except SessionError:
        raise
    except OSError as exc:
        raise SessionError(f"{path}: unreadable ({exc.strerror or type(exc).__name__})") from None
    except Exception as exc:  # zipfile, zlib, an encrypted or truncated member: damaged
        raise SessionError(f"{path}: unreadable ({type(exc).__name__})") from None
    return out


def npz_fingerprint(path: Path) -> tuple[tuple[str, int, int], ...]:
    """What tells two .npz files apart without reading their data: each member's name, CRC-32
    and size, from the zip's directory (SessionError when it is not a readable .npz)."""
    try:
        if path.stat().st_size > 2 * NPZ_MAX_BYTES:
            raise SessionFormatError(f"{path}: larger than {2 * NPZ_MAX_BYTES >> 20} MB", path=path)
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except SessionError:
        raise
    except Exception as exc:  # OSError, zipfile: a damaged file
        raise SessionError(f"{path}: unreadable ({type(exc).__name__})") from None
    if len(infos) > NPZ_MAX_MEMBERS:
        raise SessionFormatError(f"{path}: holds more than {NPZ_MAX_MEMBERS} members", path=path)
    return tuple(sorted((i.filename, i.CRC, i.file_size) for i in infos))


def _read_npy(f: IO[bytes], path: Path, key: str, max_bytes: int) -> np.ndarray:
    """One .npy member of ``path`` read from ``f``: its header checked (see
    :func:`read_npz`), then exactly the bytes it declares into an array of that size."""

    def bad(why: str) -> SessionFormatError:
        return SessionFormatError(f"{path}: array {key}: {why}", path=path, field=key)

    try:
        version = npy_format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = npy_format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = npy_format.read_array_header_2_0(f)
        else:
            raise bad(f"npy format version {version} is not read")
    except (ValueError, TypeError, SyntaxError) as exc:
        raise bad(f"not a valid .npy header ({type(exc).__name__})") from None
    if dtype.hasobject or dtype.names is not None or dtype.subdtype is not None:
        raise bad(f"dtype {dtype.str}: objects and records are not read")
    if dtype.kind not in _NUMERIC_KINDS and not (
        dtype.kind in "US" and dtype.itemsize <= TEXT_MAX_ITEMSIZE
    ):
        raise bad(f"dtype {dtype.str}: not plain numbers or short text")
    if any(not isinstance(n, int) or n < 0 for n in shape):
        raise bad(f"shape {shape} is not valid")
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    if nbytes > max_bytes:
        raise bad(
            f"shape {shape} of {dtype.str} needs {nbytes} bytes, more than the "
            f"{max_bytes} left of the {NPZ_MAX_BYTES >> 20} MB a session file may hold"
        )
    arr = np.empty(count, dtype=dtype)
    if nbytes:
        view = memoryview(arr.view(np.uint8))
        got = 0
        while got < nbytes:
            n = f.readinto(view[got:])
            if not n:
                raise bad(f"holds {got} of the {nbytes} bytes its header declares")
            got += n
    if f.read(1):
        raise bad("holds more data than its header declares")
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)
