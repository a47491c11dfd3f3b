"""`gcs px4 setup` and `gcs px4 restore`: configure a vehicle for mocap flight, reversibly.

`plan_changes` compares the vehicle's values with `gcs.px4.params`; `apply_changes` first saves
every parameter it will touch to a JSON backup, then `write_params` writes the changes;
`restore` writes a backup back the same way.

`write_params`: each value goes out with PX4's own type (`gcs.px4.params`; PX4 ignores a
PARAM_SET of the other type and sends no echo, `src/modules/mavlink/mavlink_parameters.cpp`).
After `SETTLE_S` (PX4 saves its parameters 0.3-2 s after a change, at most every 2 s:
`param_autosave` in `src/lib/parameters/parameters.cpp` on 1.14, `autosave.cpp` on main; a
reboot right after a write can lose it) every value is read back with a fresh
PARAM_REQUEST_READ; one the autopilot does not report (its write unechoed, or echoed by a
forger that dropped it) is "not written", and nothing is restarted. When one is
`reboot_required` (EKF2_HGT_REF, SYS_HAS_MAG, EKF2_EV_DELAY, ...) the autopilot is rebooted; when
it refuses (PX4 on POSIX, SITL, has no board reset: COMMAND_DENIED) the operator is asked to
power-cycle it and the GCS waits for it to go silent and come back (`wait_s`, or until `stop`
is set). After the restart every value is read back once more. Whatever differs is named.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import errno
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from gcs.link.status import CommandRefused, VehicleError
from gcs.px4 import params as px4params
from gcs.px4.checks import read_params

__all__ = [
    "DEFAULT_WAIT_S",
    "SETTLE_S",
    "BackupError",
    "WriteReport",
    "apply_changes",
    "default_backup_path",
    "plan_changes",
    "read_backup",
    "restore",
    "write_params",
]

BACKUP_FORMAT = "kilc-gcs px4 parameter backup 1"
SETTLE_S = 2.5
"""Seconds between the last write and the read-back (and the reboot): PX4 saves its
parameters at most every 2 s."""
DEFAULT_WAIT_S = 120.0
"""How long to wait for a power cycle when the autopilot refuses to reboot [s]."""
CHECK_HINT = "power-cycle the vehicle, then run `gcs px4 check`"
STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS})

Log = Callable[[str], None]


class BackupError(RuntimeError):
    """The backup could not be written (nothing was written to the vehicle); `storage` tells a
    failing disk (full, read-only, I/O) from a path that cannot be used."""

    def __init__(self, message: str, storage: bool) -> None:
        super().__init__(message)
        self.storage = storage


@dataclass
class WriteReport:
    """What `write_params` did. `failed`: {name: why} of every value not written or not kept;
    `restart`: "" (none needed or not reached), "rebooted", "power-cycled", "not back" (the
    autopilot refused to reboot and did not restart within the wait), "interrupted" (the wait
    or the writes stopped by `stop`) or "failed" (`restart_error` says why)."""

    failed: dict[str, str] = field(default_factory=dict)
    restart: str = ""
    restart_error: str = ""

    @property
    def ok(self) -> bool:
        """Every value written and kept, and no restart failed or was interrupted."""
        return not self.failed and self.restart not in ("interrupted", "failed")


def default_backup_path(now: dt.datetime | None = None) -> Path:
    """`px4-params-<date-time>.json` in the current folder."""
    now = now or dt.datetime.now()
    return Path(f"px4-params-{now:%Y%m%d-%H%M%S}.json")


async def plan_changes(vehicle, latency_ms: float | None = None, timestamp: str = "arrival"):
    """(current values, {name: new value}) for this vehicle; `latency_ms` the measured
    latency, `timestamp` `mocap.timestamp` (both for EKF2_EV_DELAY, `gcs.px4.params`)."""
    values = await read_params(vehicle)
    return values, px4params.changes(values, latency_ms, timestamp=timestamp)


def write_backup(path: Path, values: dict) -> None:
    """Save `values` to `path` (atomically); BackupError naming the file and why."""
    doc = {
        "format": BACKUP_FORMAT,
        "saved": dt.datetime.now().isoformat(timespec="seconds"),
        "params": {k: {"value": v, "type": px4params.kind_of(k).__name__}
                   for k, v in values.items() if v is not None},
    }  # fmt: skip
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = exc.strerror or type(exc).__name__
        raise BackupError(
            f"cannot write the backup {path}: {why}; nothing was written to the vehicle",
            storage=exc.errno in STORAGE_ERRNOS,
        ) from None


def read_backup(path: Path) -> dict[str, float | int]:
    """The parameters of a backup (ValueError naming what is wrong)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a parameter backup (bad JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != BACKUP_FORMAT:
        raise ValueError(f"{path}: not a parameter backup of this program")
    params = doc.get("params") or {}
    if not isinstance(params, dict):
        raise ValueError(f"{path}: not a parameter backup (params is not a table)")
    out: dict[str, float | int] = {}
    for name, entry in params.items():
        if not isinstance(entry, dict) or entry.get("type") not in ("int", "float"):
            raise ValueError(f"{path}: parameter {name}: expected a value and a type")
        value = entry.get("value")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path}: parameter {name}: {value!r} is not a number")
        out[name] = int(value) if entry["type"] == "int" else float(value)
    return out


def px4_typed(name: str, value: float | int) -> float | int:
    """`value` as PX4 declares `name` (int: INT32, float: REAL32); a name outside the table
    keeps the type it came with (a backup records it)."""
    if name in px4params.all_names():
        return px4params.kind_of(name)(value)
    return value


def _same(back: float | int, value: float | int) -> bool:
    return abs(float(back) - float(value)) <= 1e-4 * max(1.0, abs(float(value)))


async def _read_back(
    vehicle, values: Mapping[str, float | int], what: str, unechoed: frozenset[str] = frozenset()
) -> dict[str, str]:
    """{name: why} of every value of `values` the autopilot does not report (a fresh read);
    `unechoed`: the writes it did not echo (said so)."""
    out: dict[str, str] = {}
    for name, value in values.items():
        why = "the autopilot did not echo the write and reports" if name in unechoed else (
            f"wrote {value}, the autopilot reports")  # fmt: skip
        try:
            back = await vehicle.get_param(name, type(value))
        except VehicleError as exc:
            out[name] = f"{what}: it cannot be read back ({exc})"
            continue
        if not _same(back, value):
            out[name] = f"{what}: {why} {back}"
    return out


async def _wait_power_cycle(vehicle, wait_s: float, stop: asyncio.Event | None) -> str:
    """The end of the wait: "power-cycled", "not back" (nothing within `wait_s`) or
    "interrupted" (`stop` set)."""
    waiter = asyncio.ensure_future(vehicle.wait_restart(wait_s))
    tasks = {waiter}
    if stop is not None:
        tasks.add(asyncio.ensure_future(stop.wait()))
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
    if waiter in done and not waiter.cancelled() and waiter.exception() is None:
        return "power-cycled" if waiter.result() else "not back"
    return "interrupted" if stop is not None and stop.is_set() else "not back"


async def _restart(vehicle, names: list[str], report: WriteReport, log: Log, wait_s: float,
                   stop: asyncio.Event | None) -> None:  # fmt: skip
    """Reboot the autopilot, or have it power-cycled when it refuses (sets `report.restart`)."""
    log("rebooting the autopilot (a parameter takes effect after a reboot) ...")
    try:
        await vehicle.reboot()
    except CommandRefused as exc:
        reason = exc.result + (f"; autopilot: {exc.reason}" if exc.reason else "")
        log(f"the autopilot refused to reboot ({reason}): the values are written, but "
            f"{', '.join(names)} take effect only after a restart: power-cycle the vehicle (in "
            f"SITL: restart PX4). Waiting up to {wait_s:g} s for the autopilot to go silent and "
            "come back (Ctrl-C ends the wait) ...")  # fmt: skip
        report.restart = await _wait_power_cycle(vehicle, wait_s, stop)
        if report.restart == "power-cycled":
            log("the autopilot is back")
        elif report.restart == "not back":
            log(f"the autopilot did not restart within {wait_s:g} s: {CHECK_HINT}")
        else:
            log(f"interrupted: the values are written; {CHECK_HINT}")
        return
    except VehicleError as exc:
        report.restart, report.restart_error = "failed", f"the reboot failed: {exc}"
        return
    report.restart = "rebooted"
    log("the autopilot is back")


async def write_params(
    vehicle, values: Mapping[str, float | int], log: Log = print, *,
    wait_s: float = DEFAULT_WAIT_S, settle_s: float = SETTLE_S, stop: asyncio.Event | None = None,
) -> WriteReport:  # fmt: skip
    """Write `values`, read them back, restart the autopilot when one needs it and read them
    back again (see the module docstring). `stop` ends the writes or the wait for a power
    cycle early ("interrupted")."""
    typed = {name: px4_typed(name, value) for name, value in values.items()}
    report = WriteReport()
    unechoed: set[str] = set()
    for i, (name, value) in enumerate(typed.items()):
        if stop is not None and stop.is_set():
            report.restart = "interrupted"
            log(f"interrupted: {i} of {len(typed)} value(s) written, nothing restarted")
            return report
        try:
            await vehicle.set_param(name, value)
        except VehicleError:
            unechoed.add(name)  # PX4 ignores a write of the wrong type: no echo (or it was lost)
            log(f"  {name} = {value}: no echo from the autopilot")
            continue
        log(f"  {name} = {value}")
    log(f"reading every value back from the autopilot (after {settle_s:g} s: PX4 saves its "
        "parameters at most every 2 s) ...")  # fmt: skip
    await asyncio.sleep(settle_s)
    report.failed.update(await _read_back(vehicle, typed, "not written", frozenset(unechoed)))
    if report.failed or not px4params.needs_reboot(typed):
        return report
    names = [n for n in typed if px4params.needs_reboot([n])]
    await _restart(vehicle, names, report, log, wait_s, stop)
    if report.restart in ("rebooted", "power-cycled"):
        report.failed.update(await _read_back(vehicle, typed, "did not stick after the restart"))
        if not report.failed:
            log(f"every value read back after the restart ({len(typed)})")
    return report


async def apply_changes(vehicle, values: dict, changes: dict, backup: Path, log: Log = print,
                        **kw) -> WriteReport:  # fmt: skip
    """Save `values` of the changed parameters to `backup` (BackupError), then write `changes`
    (`write_params`, keywords `kw`)."""
    write_backup(backup, {k: values.get(k) for k in changes})
    log(f"previous values saved to {backup}")
    return await write_params(vehicle, changes, log, **kw)


async def restore(vehicle, backup: Path, log: Log = print, **kw) -> WriteReport:
    """Write the values of `backup` back (`write_params`, keywords `kw`)."""
    values = read_backup(backup)
    log(f"restoring {len(values)} parameter(s) from {backup}")
    return await write_params(vehicle, values, log, **kw)
