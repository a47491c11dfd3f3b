"""`gcs.px4.setup.write_params` against a scripted autopilot (no flight, no network): each
value written with PX4's own type, a missing echo or a value the autopilot does not report
named, nothing rebooted then; a refused reboot becomes a wait for a power cycle that ends
back (values read again), not back, or interrupted; the backup on a full disk."""

from __future__ import annotations

import asyncio
import errno
import json

import pytest

from gcs.link.status import CommandRefused, VehicleError
from gcs.px4 import setup
from tools.mockpx4.faults import FaultError, parse_fault


class ScriptedVehicle:
    """Parameters in a dict. `drop_sets` are names whose PARAM_SET gets no echo (MAVSDK's
    TIMEOUT); `forged` are names whose echo says yes while nothing is stored (a relay in the
    middle); `deny_reboot` refuses MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN; `restarts` tells
    whether the vehicle comes back in a wait; `after_restart` values replace the stored ones
    at a restart (a write that did not stick)."""

    def __init__(self, values: dict, **script) -> None:
        self.values = dict(values)
        self.sets: list[tuple[str, float | int]] = []
        self.reads: list[str] = []
        self.drop_sets: set[str] = set(script.get("drop_sets", ()))
        self.forged: set[str] = set(script.get("forged", ()))
        self.deny_reboot = script.get("deny_reboot", False)
        self.restarts = script.get("restarts", True)
        self.after_restart: dict = dict(script.get("after_restart", {}))
        self.reboots = 0

    async def set_param(self, name: str, value: float | int) -> None:
        self.sets.append((name, value))
        if name in self.drop_sets:
            raise VehicleError(f"setting parameter {name}={value} failed: TIMEOUT")
        if name not in self.forged:
            self.values[name] = value

    async def get_param(self, name: str, kind: type = float) -> float | int:
        self.reads.append(name)
        return kind(self.values[name])

    async def reboot(self) -> None:
        if self.deny_reboot:
            raise CommandRefused("reboot refused: COMMAND_DENIED", "COMMAND_DENIED")
        self._restart()

    async def wait_restart(self, timeout_s: float, silent: bool = False) -> bool:
        if not self.restarts:
            await asyncio.sleep(timeout_s)
            return False
        await asyncio.sleep(0.05)
        self._restart()
        return True

    def _restart(self) -> None:
        self.reboots += 1
        self.values.update(self.after_restart)


FRESH = {"EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 1, "COM_OF_LOSS_T": 1.0, "EKF2_EV_DELAY": 0.0}
CHANGES = {"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "COM_OF_LOSS_T": 1, "EKF2_EV_DELAY": 12}


def write(vehicle, values=CHANGES, **kw) -> tuple[setup.WriteReport, list[str]]:
    lines: list[str] = []
    kw.setdefault("settle_s", 0.0)
    report = asyncio.run(setup.write_params(vehicle, values, lines.append, **kw))
    return report, lines


def test_each_value_goes_out_with_px4s_type_and_is_read_back_after_the_settle() -> None:
    v = ScriptedVehicle(FRESH)
    report, lines = write(v)
    assert report.ok and report.restart == "rebooted", (report, lines)
    types = {name: type(value) for name, value in v.sets}
    assert types == {"EKF2_EV_CTRL": int, "EKF2_HGT_REF": int, "COM_OF_LOSS_T": float,
                     "EKF2_EV_DELAY": float}  # fmt: skip
    # read back once after the writes, once after the reboot
    assert v.reads == list(CHANGES) * 2
    assert any("after 0 s: PX4 saves its parameters at most every 2 s" in x for x in lines)
    assert setup.SETTLE_S >= 2.5


def test_a_missing_echo_is_not_written_and_nothing_reboots() -> None:
    v = ScriptedVehicle(FRESH, drop_sets={"EKF2_EV_CTRL"})
    report, lines = write(v)
    assert not report.ok and v.reboots == 0 and report.restart == ""
    assert report.failed == {
        "EKF2_EV_CTRL": "not written: the autopilot did not echo the write and reports 0"
    }
    assert "  EKF2_EV_CTRL = 11: no echo from the autopilot" in lines


def test_a_lost_echo_of_a_value_the_autopilot_reports_is_written() -> None:
    v = ScriptedVehicle(FRESH, drop_sets={"EKF2_EV_CTRL"})
    v.values["EKF2_EV_CTRL"] = 11  # stored; only the echo was lost
    report, _ = write(v)
    assert report.ok and report.restart == "rebooted"


def test_a_forged_echo_is_caught_by_the_fresh_read() -> None:
    v = ScriptedVehicle(FRESH, forged={"EKF2_EV_CTRL"})
    report, _ = write(v)
    assert report.failed == {"EKF2_EV_CTRL": "not written: wrote 11, the autopilot reports 0"}
    assert v.reboots == 0


def test_a_value_that_does_not_stick_after_the_reboot_is_named() -> None:
    v = ScriptedVehicle(FRESH, after_restart={"EKF2_HGT_REF": 1})
    report, _ = write(v)
    assert report.restart == "rebooted"
    assert report.failed == {
        "EKF2_HGT_REF": "did not stick after the restart: wrote 3, the autopilot reports 1"
    }


def test_a_refused_reboot_waits_for_a_power_cycle_and_reads_back() -> None:
    v = ScriptedVehicle(FRESH, deny_reboot=True)
    report, lines = write(v, wait_s=5.0)
    assert report.ok and report.restart == "power-cycled", (report, lines)
    text = "\n".join(lines)
    assert "the autopilot refused to reboot (COMMAND_DENIED)" in text
    assert "EKF2_HGT_REF, EKF2_EV_DELAY take effect only after a restart" in text
    assert "power-cycle the vehicle (in SITL: restart PX4)" in text
    assert lines[-2:] == ["the autopilot is back", "every value read back after the restart (4)"]
    assert v.reads == list(CHANGES) * 2


def test_a_refused_reboot_without_a_power_cycle_ends_with_the_hint() -> None:
    v = ScriptedVehicle(FRESH, deny_reboot=True, restarts=False)
    report, lines = write(v, wait_s=0.2)
    assert report.ok and report.restart == "not back"
    assert lines[-1] == (
        "the autopilot did not restart within 0.2 s: power-cycle the vehicle, then run "
        "`gcs px4 check`"
    )


def test_the_wait_for_a_power_cycle_ends_on_stop() -> None:
    async def run() -> tuple[setup.WriteReport, list[str]]:
        v = ScriptedVehicle(FRESH, deny_reboot=True, restarts=False)
        stop, lines = asyncio.Event(), []
        asyncio.get_running_loop().call_later(0.3, stop.set)
        report = await setup.write_params(v, CHANGES, lines.append, wait_s=60, settle_s=0.0,
                                          stop=stop)  # fmt: skip
        return report, lines

    report, lines = asyncio.run(asyncio.wait_for(run(), 10))
    assert report.restart == "interrupted" and not report.ok
    assert lines[-1].startswith("interrupted: the values are written; power-cycle the vehicle")


def test_restore_writes_a_backups_types(tmp_path) -> None:
    backup = tmp_path / "b.json"
    setup.write_backup(backup, {"EKF2_EV_CTRL": 0, "COM_OF_LOSS_T": 0.5})
    doc = json.loads(backup.read_text())
    assert doc["params"]["EKF2_EV_CTRL"] == {"value": 0, "type": "int"}
    v = ScriptedVehicle({"EKF2_EV_CTRL": 11, "COM_OF_LOSS_T": 1.0})
    report = asyncio.run(setup.restore(v, backup, lambda _: None, settle_s=0.0))
    assert report.ok and report.restart == "" and v.values == {"EKF2_EV_CTRL": 0,
                                                               "COM_OF_LOSS_T": 0.5}  # fmt: skip
    assert [type(x) for _, x in v.sets] == [int, float]


@pytest.mark.parametrize(("err", "storage"), [(errno.ENOSPC, True), (errno.ENOENT, False)])
def test_a_backup_that_cannot_be_written_is_one_error(tmp_path, monkeypatch, err, storage):
    def fail(*_a, **_k):
        raise OSError(err, "No space left on device" if storage else "No such file")

    monkeypatch.setattr(type(tmp_path), "write_text", fail)
    with pytest.raises(setup.BackupError) as info:
        setup.write_backup(tmp_path / "b.json", {"EKF2_EV_CTRL": 0})
    assert info.value.storage is storage
    assert "nothing was written to the vehicle" in str(info.value)


def test_the_mocks_reboot_faults() -> None:
    assert parse_fault("deny_reboot").values == {"restart_after": 0.0}  # never power-cycled
    assert parse_fault("deny_reboot:restart_after=2").values == {"restart_after": 2.0}
    assert parse_fault("param_save_fail").name == "param_save_fail"
    with pytest.raises(FaultError, match="restart_after"):
        parse_fault("deny_reboot:restart_after=-1")


def test_writes_stop_between_values_when_asked() -> None:
    async def run() -> tuple[ScriptedVehicle, setup.WriteReport, list[str]]:
        v, stop, lines = ScriptedVehicle(FRESH), asyncio.Event(), []
        stop.set()
        report = await setup.write_params(v, CHANGES, lines.append, settle_s=0.0, stop=stop)
        return v, report, lines

    v, report, lines = asyncio.run(run())
    assert report.restart == "interrupted" and v.sets == [] and v.reboots == 0
    assert lines == ["interrupted: 0 of 4 value(s) written, nothing restarted"]
