"""`gcs px4 setup` and `gcs px4 restore`: configure a vehicle for mocap flight, reversibly.

`plan_changes` compares the vehicle's values with `gcs.px4.params`; `apply_changes` first saves
every parameter it will touch to a JSON backup, writes the changes, reads them back, and when
one of them is `reboot_required` in PX4's parameter definitions (EKF2_HGT_REF, EKF2_MAG_TYPE,
EKF2_EV_DELAY) reboots the autopilot and waits for it to come back. `restore` writes a backup
back (rebooting likewise).
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

from gcs.px4 import params as px4params
from gcs.px4.checks import read_params

__all__ = ["apply_changes", "default_backup_path", "plan_changes", "read_backup", "restore"]

BACKUP_FORMAT = "kilc-gcs px4 parameter backup 1"


def default_backup_path(now: dt.datetime | None = None) -> Path:
    """`px4-params-<date-time>.json` in the current folder."""
    now = now or dt.datetime.now()
    return Path(f"px4-params-{now:%Y%m%d-%H%M%S}.json")


async def plan_changes(vehicle, latency_ms: float | None = None):
    """(current values, {name: new value}) for this vehicle."""
    values = await read_params(vehicle)
    return values, px4params.changes(values, latency_ms)


def write_backup(path: Path, values: dict) -> None:
    doc = {
        "format": BACKUP_FORMAT,
        "saved": dt.datetime.now().isoformat(timespec="seconds"),
        "params": {k: {"value": v, "type": px4params.kind_of(k).__name__}
                   for k, v in values.items() if v is not None},
    }  # fmt: skip
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


def read_backup(path: Path) -> dict[str, float | int]:
    """The parameters of a backup (ValueError naming what is wrong)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a parameter backup (bad JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != BACKUP_FORMAT:
        raise ValueError(f"{path}: not a parameter backup of this program")
    out: dict[str, float | int] = {}
    for name, entry in (doc.get("params") or {}).items():
        if not isinstance(entry, dict) or entry.get("type") not in ("int", "float"):
            raise ValueError(f"{path}: parameter {name}: expected a value and a type")
        value = entry.get("value")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path}: parameter {name}: {value!r} is not a number")
        out[name] = int(value) if entry["type"] == "int" else float(value)
    return out


async def write_params(vehicle, values: dict, log=print) -> bool:
    """Write `values`, read each back (VehicleError on a mismatch); reboot when one needs it.
    Returns whether the autopilot was rebooted."""
    from gcs.link.vehicle import VehicleError

    for name, value in values.items():
        value = px4params.kind_of(name)(value) if name in px4params.all_names() else value
        await vehicle.set_param(name, value)
        back = await vehicle.get_param(name, type(value))
        if abs(float(back) - float(value)) > 1e-4 * max(1.0, abs(float(value))):
            raise VehicleError(f"{name}: wrote {value}, the autopilot reports {back}")
        log(f"  {name} = {value}")
    if px4params.needs_reboot(values):
        log("rebooting the autopilot (a parameter takes effect after a reboot) ...")
        await vehicle.reboot()
        log("the autopilot is back")
        return True
    return False


async def apply_changes(vehicle, values: dict, changes: dict, backup: Path, log=print) -> bool:
    """Save `values` of the changed parameters to `backup`, then write `changes`."""
    write_backup(backup, {k: values.get(k) for k in changes})
    log(f"previous values saved to {backup}")
    return await write_params(vehicle, changes, log)


async def restore(vehicle, backup: Path, log=print) -> bool:
    """Write the values of `backup` back (rebooting when one needs it)."""
    values = read_backup(backup)
    log(f"restoring {len(values)} parameter(s) from {backup}")
    return await write_params(vehicle, values, log)
