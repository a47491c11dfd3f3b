"""The JSON of a session folder read back, type-checked in one place for every reader:
``session.json``, ``summary.json``, ``trial.json`` and the rows of ``events.jsonl``. Each file
is read bounded (:func:`gcs.session.files.read_bytes`) and every field a reader uses is
checked; an error is a SessionFormatError naming the file and the field, never the value."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NoReturn

from gcs.session.errors import SessionError, SessionFormatError
from gcs.session.files import read_bytes, read_jsonl

JSON_MAX_BYTES = 16 << 20
"""The largest ``session.json``, ``summary.json`` or ``trial.json`` read [bytes]."""
EVENTS_MAX_BYTES = 256 << 20
"""The largest ``events.jsonl`` read [bytes]."""
STATUS_RE = re.compile(r"^(ok|aborted: .+)$", re.S)
_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")
_NUMBERS = ("e_pos", "ratio", "change", "update_ms")
_META_NUMBERS = ("e_pos_window", "ratio_window", "change_window", "gate_wait_s",
                 "max_deviation", "t0")  # fmt: skip
_META_COUNTS = ("n_mocap", "n_setpoints", "late_ticks")
PROVENANCE_HASHES = ("config_sha256", "model_sha256", "trajectory_sha256")


def read_json(path: Path) -> Any:
    """The JSON value of ``path`` (bounded, UTF-8): SessionFormatError naming it when it does
    not parse, SessionError when it cannot be read."""
    data = read_bytes(path, JSON_MAX_BYTES)
    try:
        return json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError, digits
        raise SessionFormatError(
            f"{path}: not valid JSON ({type(exc).__name__})", path=path
        ) from None


def fail(path: Path, field: str, expected: str, value: Any) -> NoReturn:
    """Raise the SessionFormatError of ``field`` of ``path``: expected this, got that kind."""
    raise SessionFormatError(
        f"{path}: {field}: expected {expected}, got {kind(value)}", path=path, field=field
    )


def kind(value: Any) -> str:
    """What a JSON value is, in words (never the value itself)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number" if math.isfinite(value) else "a non-finite number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


def is_number(v: Any) -> bool:
    """A finite JSON number (a boolean is not one)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def is_count(v: Any) -> bool:
    """A JSON integer >= 0 (a boolean is not one)."""
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def obj(path: Path, field: str, value: Any) -> dict[str, Any]:
    """``value`` when it is a JSON object, else the error naming ``field``."""
    if not isinstance(value, dict):
        fail(path, field, "an object", value)
    return value


def _check(path: Path, d: Mapping[str, Any], prefix: str, key: str, ok, expected: str,
           required: bool = False) -> None:  # fmt: skip
    if key not in d:
        if required:
            raise SessionFormatError(f"{path}: {prefix}{key}: missing", path=path,
                                     field=prefix + key)  # fmt: skip
        return
    if not ok(d[key]):
        fail(path, prefix + key, expected, d[key])


def check_session_meta(path: Path, meta: Any, kind_name: str) -> dict[str, Any]:
    """``session.json``: an object of ``kind`` ``kind_name``, ``format_version`` an integer
    >= 1, ``created`` a string when present (SessionError naming the file)."""
    if not isinstance(meta, dict) or meta.get("kind") != kind_name:
        raise SessionError(f"path: {path} does not describe a {kind_name}")
    version = meta.get("format_version")
    if not is_count(version) or version < 1:
        raise SessionFormatError(f"path: {path} has no valid format_version ({kind(version)})",
                                 path=path, field="format_version")  # fmt: skip
    _check(path, meta, "", "created", lambda v: isinstance(v, str), "a string")
    return meta


def check_summary(path: Path, summary: Any) -> dict[str, Any]:
    """``summary.json``: an object; ``format_version`` an integer, ``trials`` a list of
    objects and ``final`` an object (or null) where present."""
    summary = obj(path, "(top level)", summary)
    _check(path, summary, "", "format_version", is_count, "an integer >= 0")
    _check(path, summary, "", "trials", lambda v: isinstance(v, list), "a list")
    for i, row in enumerate(summary.get("trials") or ()):
        obj(path, f"trials[{i}]", row)
    _check(path, summary, "", "final", lambda v: v is None or isinstance(v, dict), "an object")
    return summary


def check_trial_info(path: Path, info: Any, j: int) -> dict[str, Any]:
    """``trial.json`` of trial ``j``: an object whose ``j`` is ``j`` (the folder's number: a
    swapped, copied or renamed folder is refused), the summary numbers finite or null,
    ``status`` "ok" or "aborted: <why>", ``axes`` distinct letters of "ned" (or null), ``meta``
    an object with the keys the readers use typed, ``provenance`` included."""
    info = obj(path, "(top level)", info)
    _check(path, info, "", "j", is_count, "an integer >= 0", required=True)
    if info["j"] != j:
        raise SessionFormatError(
            f"{path}: j: is {info['j']} in the folder of trial {j} (trial folders swapped, "
            "copied or renamed)", path=path, field="j",
        )  # fmt: skip
    for key in _NUMBERS:
        _check(path, info, "", key, lambda v: v is None or is_number(v),
               "a finite number or null", required=True)  # fmt: skip
    _check(path, info, "", "status", lambda v: isinstance(v, str) and bool(STATUS_RE.match(v)),
           "'ok' or 'aborted: <why>'", required=True)  # fmt: skip
    _check(path, info, "", "axes", _is_axes, "null or distinct letters of 'ned'")
    _check(path, info, "", "n_samples", is_count, "an integer >= 0")
    _check(path, info, "", "files", lambda v: isinstance(v, list) and
           all(isinstance(x, str) for x in v), "a list of file names")  # fmt: skip
    meta = info.get("meta")
    if meta is None:
        return info
    meta = obj(path, "meta", meta)
    for key in _META_NUMBERS:
        _check(path, meta, "meta.", key, lambda v: v is None or is_number(v),
               "a finite number or null")  # fmt: skip
    for key in _META_COUNTS:
        _check(path, meta, "meta.", key, lambda v: v is None or is_count(v),
               "an integer >= 0 or null")  # fmt: skip
    _check(path, meta, "meta.", "learner_note", lambda v: v is None or isinstance(v, str),
           "a string or null")  # fmt: skip
    if "mocap_counters" in meta:
        for k, v in obj(path, "meta.mocap_counters", meta["mocap_counters"]).items():
            if not is_count(v):
                fail(path, f"meta.mocap_counters.{k}", "an integer >= 0", v)
    if meta.get("provenance") is not None:
        prov = obj(path, "meta.provenance", meta["provenance"])
        for key in PROVENANCE_HASHES:
            _check(path, prov, "meta.provenance.", key,
                   lambda v: v is None or (isinstance(v, str) and bool(_SHA256_RE.match(v))),
                   "a SHA-256 in hex or null")  # fmt: skip
        _check(path, prov, "meta.provenance.", "learner_iteration",
               lambda v: v is None or is_count(v), "an integer >= 0 or null")  # fmt: skip
    return info


def _is_axes(v: Any) -> bool:
    return v is None or (
        isinstance(v, list)
        and all(isinstance(a, str) and a in ("n", "e", "d") for a in v)
        and len(set(v)) == len(v)
    )


def read_events(path: Path) -> list[dict[str, Any]]:
    """The rows of an ``events.jsonl`` (none when absent; a line cut short by a crash is
    skipped): objects whose ``kind``, ``message`` and ``level`` are strings, ``t`` a finite
    number or null, ``wall`` a number, an ISO-8601 string or null, ``j`` an integer or null
    and ``data`` an object, where present. SessionFormatError naming the file, the line and
    the field."""
    rows = []
    for n, row in read_jsonl(path, EVENTS_MAX_BYTES):
        at = f"line {n}"
        row = obj(path, at, row)
        for key in ("kind", "message", "level"):
            _check(path, row, f"{at}: ", key, lambda v: isinstance(v, str), "a string")
        _check(path, row, f"{at}: ", "t", lambda v: v is None or is_number(v),
               "a finite number or null")  # fmt: skip
        _check(path, row, f"{at}: ", "wall", lambda v: v is None or is_number(v) or
               isinstance(v, str), "a number or a string")  # fmt: skip
        _check(path, row, f"{at}: ", "j", lambda v: v is None or is_count(v),
               "an integer >= 0 or null")  # fmt: skip
        _check(path, row, f"{at}: ", "data", lambda v: isinstance(v, dict), "an object")
        rows.append(row)
    return rows
