"""`gcs px4 restore` refuses a bad backup before it connects. The whole check, setup, reboot or
power cycle, check and restore from PX4's defaults is a conformance scenario, run on the
simulated PX4 and on PX4 SITL (`tests/conformance/test_conformance.py`)."""

from __future__ import annotations

import pytest
from fly_helpers import run_gcs_async

pytestmark = pytest.mark.integration


async def test_restore_refuses_a_bad_backup_before_connecting(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    rc, out, err = await run_gcs_async("px4", "restore", str(bad), "--config", "/nonexistent")
    assert rc == 2 and "not a parameter backup" in err, (rc, out, err)
