"""`gcs px4 check / setup / restore` against a real `mockpx4` process with PX4's default
parameters (`--profile fresh`): a vehicle out of the box is refused naming what is wrong,
setup fixes it (with the reboot PX4 needs for EKF2_HGT_REF and EKF2_MAG_TYPE), the campaign
then flies, and restore puts the old values back. Slow (about 2 minutes)."""

from __future__ import annotations

import json
import re

import pytest
from fly_helpers import read_summary, run_gcs_async, standalone_mock, table_row

pytestmark = pytest.mark.integration


@pytest.mark.timeout(420)
async def test_fresh_vehicle_check_setup_fly_restore(tmp_path):
    backup = tmp_path / "backup.json"
    async with standalone_mock(tmp_path, profile="fresh") as cfg:
        cfg_args = ("--config", str(cfg))
        # out of the box: not ready, and the table says why
        rc, out, err = await run_gcs_async("px4", "check", *cfg_args)
        assert rc == 4, (rc, out, err)
        assert table_row(out, "EKF2_EV_CTRL")[3] == "wrong", out
        assert table_row(out, "EKF2_HGT_REF")[3] == "wrong", out
        assert "NOT READY" in out and "EKF2_EV_CTRL" in out.splitlines()[-1]
        # the GCS set the EKF origin the vehicle lacked (no GPS)
        assert table_row(out, "EKF origin")[3] == "ok", out
        # gcs fly refuses before arming, with the same table
        rc, out, err = await run_gcs_async("fly", *cfg_args, "--trials", "1")
        assert rc == 1 and "refusing to arm" in err, (rc, out, err)
        assert table_row(err.split("refusing to arm", 1)[1], "EKF2_EV_CTRL")[3] == "wrong", err
        # setup shows, then writes (backup first, reboot included)
        rc, out, err = await run_gcs_async("px4", "setup", *cfg_args)
        assert rc == 0 and "EKF2_EV_CTRL: 0 -> 11" in out and "--apply" in out, (out, err)
        rc, out, err = await run_gcs_async(
            "px4", "setup", *cfg_args, "--apply", "--yes", "--backup", str(backup), timeout=180
        )
        assert rc == 0, (rc, out, err)
        assert "rebooting the autopilot" in out and "the autopilot is back" in out, out
        saved = json.loads(backup.read_text())["params"]
        assert saved["EKF2_EV_CTRL"]["value"] == 0 and saved["EKF2_HGT_REF"]["value"] == 1
        # ready now
        rc, out, err = await run_gcs_async("px4", "check", *cfg_args)
        assert rc == 0, (rc, out, err)
        assert out.splitlines()[-1] == "ready"
        assert table_row(out, "EKF2_EV_CTRL")[1] == "11"
        # measured at the vehicle: vehicle_visual_odometry in `uorb top` (its MAVLink shell)
        rate = table_row(out, "mocap rate at the vehicle")
        assert rate[3] == "ok" and re.fullmatch(r"\d+ Hz", rate[1]), rate
        assert abs(int(rate[1].split()[0]) - 50) <= 2, rate  # mocap.forward_rate
        # and a campaign flies
        rc, out, err = await run_gcs_async("fly", *cfg_args, "--trials", "2", timeout=200)
        assert rc == 0, (rc, out, err)
        session = max(p for p in (tmp_path / "sessions").iterdir() if p.is_dir())  # the last
        assert [t["status"] for t in read_summary(session)["trials"]] == ["ok", "ok"]
        # restore: the old values are back, the vehicle is not ready again
        rc, out, err = await run_gcs_async("px4", "restore", str(backup), *cfg_args, timeout=180)
        assert rc == 0, (rc, out, err)
        rc, out, err = await run_gcs_async("px4", "check", *cfg_args)
        assert rc == 4 and table_row(out, "EKF2_EV_CTRL")[1] == "0", out
        assert table_row(out, "EKF2_HGT_REF")[1] == "1", out


async def test_restore_refuses_a_bad_backup_before_connecting(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    rc, out, err = await run_gcs_async("px4", "restore", str(bad), "--config", "/nonexistent")
    assert rc == 2 and "not a parameter backup" in err, (rc, out, err)
