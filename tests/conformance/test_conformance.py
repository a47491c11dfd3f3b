"""Conformance scenarios: the GCS behaves the same on the simulated PX4 and on PX4 SITL (the
`vehicle` fixture, tests/conformance/conftest.py), from PX4's default parameters: arming
refused with the autopilot's reason; `gcs px4 check`, `setup` (shown, then applied with a
backup), the reboot or power cycle, `check` again, `restore`."""

from __future__ import annotations

import asyncio
import json
import re

import pytest

from gcs.link.status import CommandRefused
from gcs.link.vehicle import Vehicle as Link

NEEDS_SETUP = ("EKF2_HGT_REF", "EKF2_GPS_CTRL", "NAV_DLL_ACT")
"""Parameters PX4's defaults leave wrong for mocap flight (`gcs.px4.checks`)."""


def row(table: str, item: str) -> list[str]:
    """The cells of the row of `item` in `gcs px4 check`'s table."""
    for line in table.splitlines():
        if line.startswith(item + " "):
            return re.split(r"\s{2,}", line.strip())
    raise AssertionError(f"no row {item!r} in:\n{table}")


async def test_arming_from_defaults_is_refused_with_the_autopilots_reason(vehicle) -> None:
    """No vision reaches PX4: it refuses to arm and says why (STATUSTEXT or its events; the
    events' report comes once MAVSDK has PX4's event metadata, which a GCS waits for as it
    waits for PX4's readiness)."""
    link = Link(vehicle.endpoints.mavlink_url)
    try:
        await link.connect(30.0)
        for _ in range(100):  # PX4's first health report (events protocol), up to 10 s
            if link.readiness is not None or link.status_texts:
                break
            await asyncio.sleep(0.1)
        with pytest.raises(CommandRefused) as refused:
            await link.arm()
    finally:
        await link.close()
    assert refused.value.result == "COMMAND_DENIED", (vehicle.name, str(refused.value))
    assert refused.value.reason, (vehicle.name, str(refused.value))  # the autopilot's words


async def test_px4_check_on_defaults_is_not_ready_and_names_the_parameters(
    vehicle, tmp_path
) -> None:
    done = await vehicle.gcs("px4", "check")
    assert done.returncode == 4, (vehicle.name, done.stdout, done.stderr)
    last = done.stdout.strip().splitlines()[-1]
    assert last.startswith("NOT READY:"), last
    for name in NEEDS_SETUP:
        assert name in last, (vehicle.name, name, last)
        assert row(done.stdout, name)[3] == "wrong", (vehicle.name, name)
    assert "Traceback" not in done.stderr
    flown = await vehicle.gcs("fly", "--trials", "1", "--out", str(tmp_path / "s"))
    assert flown.returncode == 1 and "refusing to arm" in flown.stderr, flown.stderr
    assert row(flown.stderr.split("refusing to arm", 1)[1], "EKF2_HGT_REF")[3] == "wrong"


async def test_px4_setup_reboot_or_power_cycle_check_and_restore(vehicle, tmp_path) -> None:
    backup = tmp_path / "backup.json"
    shown = await vehicle.gcs("px4", "setup")
    assert shown.returncode == 0 and "EKF2_HGT_REF: 1 -> 3" in shown.stdout, shown.stdout
    assert "--apply" in shown.stdout
    done = await vehicle.gcs(
        "px4", "setup", "--apply", "--yes", "--wait", "2", "--backup", str(backup)
    )
    assert done.returncode == 0, (vehicle.name, done.stdout, done.stderr)
    if vehicle.name == "px4sitl":  # PX4 on POSIX denies the reboot: the lab power-cycles it
        assert "refused to reboot" in done.stdout and "restart PX4" in done.stdout, done.stdout
    else:
        assert "the autopilot is back" in done.stdout, done.stdout
    assert json.loads(backup.read_text())["params"]["EKF2_HGT_REF"]["value"] == 1
    await vehicle.restart()
    done = await vehicle.gcs("px4", "check")
    assert done.returncode == 0, (vehicle.name, done.stdout, done.stderr)
    assert done.stdout.strip().splitlines()[-1] == "ready"
    rate = row(done.stdout, "mocap rate at the vehicle")
    assert rate[3] == "ok" and abs(int(rate[1].split()[0]) - 50) <= 3, rate  # forward_rate
    restored = await vehicle.gcs("px4", "restore", str(backup), "--wait", "2")
    assert restored.returncode == 0, (vehicle.name, restored.stdout, restored.stderr)
    await vehicle.restart()
    again = await vehicle.gcs("px4", "check")
    assert again.returncode == 4 and row(again.stdout, "EKF2_HGT_REF")[1] == "1", again.stdout
    assert "Traceback" not in done.stderr + restored.stderr + again.stderr
