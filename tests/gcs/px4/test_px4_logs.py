"""PX4's ULog of a flight: the mock logs it from arming to disarming and serves it over the
MAVLink log protocol; the GCS downloads it with MAVSDK's LogFiles plugin once landed (the hook
gcs fly installs) and again with `gcs px4 logs SESSION`; pyulog reads it and it spans the
flight. (The ULog against the mocap path and `gcs report`'s overlay: test_mocap_ros2_sim.)"""

from __future__ import annotations

import asyncio

import pytest
from fly_helpers import flying, run_gcs
from pyulog import ULog

from gcs.px4.logs import fetch_campaign_logs

pytestmark = pytest.mark.integration


@pytest.mark.timeout(150)
async def test_a_flights_ulog_is_downloaded_at_landing_and_by_gcs_px4_logs(tmp_path):
    async with flying(tmp_path, 1) as c:
        c.on_landed.append(fetch_campaign_logs)
        await c.takeoff()
        await c.shutdown()  # lands, disarms, then downloads (the simulator keeps running)
        px4 = c.session.path / "px4"
        files = sorted(px4.glob("*.ulg"))
        assert len(files) == 1 and files[0].name.startswith("log_"), files  # log_<id>.ulg
        name = files[0].name
        first = files[0].read_bytes()
        files[0].unlink()
        proc = await asyncio.to_thread(run_gcs, "px4", "logs", str(c.session.path), timeout=90)
        assert proc.returncode == 0, proc.stderr
        assert "1 PX4 log(s)" in proc.stdout
        assert (px4 / name).read_bytes() == first

    ulog = ULog(str(px4 / name))
    assert ulog.msg_info_dict["sys_name"] == "PX4"
    t = ulog.get_dataset("vehicle_local_position").data["timestamp"] * 1e-6
    events = c.session.events()
    armed = [e["t"] for e in events if e["message"] == "armed"]
    disarmed = [e["t"] for e in events if e["message"] == "disarmed"]
    assert len(armed) == len(disarmed) == 1
    assert t[-1] - t[0] == pytest.approx(disarmed[0] - armed[0], abs=0.3)
    lp = ulog.get_dataset("vehicle_local_position").data
    assert -lp["z"].min() == pytest.approx(c.cfg.trajectory.altitude, abs=0.1)  # the hover point
    status = ulog.get_dataset("vehicle_status").data
    assert status["arming_state"][0] == 2 and status["arming_state"][-1] == 1
