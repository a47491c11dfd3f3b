"""PX4's ULog of a flight: the mock logs it from arming to disarming and serves it over the
MAVLink log protocol; the GCS downloads it with MAVSDK's LogFiles plugin at the end of the
campaign (the hook gcs fly installs) and again with `gcs px4 logs SESSION`; pyulog reads it and
it matches the session (flight duration, the path mocap recorded)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from fly_helpers import flying, run_gcs
from pyulog import ULog

from gcs.px4_logs import fetch_campaign_logs

pytestmark = pytest.mark.integration


@pytest.mark.timeout(180)
async def test_flight_ulog_is_downloaded_and_matches_the_session(tmp_path):
    async with flying(tmp_path, 1) as c:
        c.on_landed.append(fetch_campaign_logs)
        results = await c.run()
        assert [r.status for r in results] == ["ok"]
        await c.shutdown()  # lands, disarms, then downloads (the sim keeps running)
        session = c.session.path
        px4 = session / "px4"
        files = sorted(px4.glob("*.ulg"))
        assert [f.name for f in files] == ["log_001.ulg"]
        first = files[0].read_bytes()
        # `gcs px4 logs` reconnects to the session's vehicle and fetches the same file
        files[0].unlink()
        proc = await asyncio.to_thread(run_gcs, "px4", "logs", str(session), timeout=90)
        assert proc.returncode == 0, proc.stderr
        assert "1 PX4 log(s)" in proc.stdout
        assert (px4 / "log_001.ulg").read_bytes() == first

    ulog = ULog(str(px4 / "log_001.ulg"))
    assert ulog.msg_info_dict["sys_name"] == "PX4"
    lp = ulog.get_dataset("vehicle_local_position").data
    t = lp["timestamp"] * 1e-6
    events = c.session.events()
    armed = [e["t"] for e in events if e["message"] == "armed"]
    disarmed = [e["t"] for e in events if e["message"] == "disarmed"]
    assert len(armed) == 1 and len(disarmed) == 1
    # the log spans the flight as the GCS saw it (arm and disarm seen within a few telemetry
    # periods of the autopilot's own)
    assert t[-1] - t[0] == pytest.approx(disarmed[0] - armed[0], abs=0.3)
    status = ulog.get_dataset("vehicle_status").data
    assert status["arming_state"][0] == 2 and status["arming_state"][-1] == 1
    # PX4's estimate along the path mocap recorded: the two clocks aligned at arming
    m = c.session.load_arrays(0, "mocap")
    t_log = m["t"] - (armed[0] - t[0])
    est = np.column_stack([np.interp(t_log, t, lp[k]) for k in ("x", "y", "z")])
    err = np.linalg.norm(est - m["pos"], axis=1)
    assert np.median(err) < 0.03 and err.max() < 0.15, (np.median(err), err.max())

    # gcs report overlays PX4's estimate from the ULog on the mocap path
    proc = run_gcs("report", str(session), "--out", str(tmp_path / "report"), timeout=120)
    assert proc.returncode == 0, proc.stderr
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## PX4 estimate" in md and (tmp_path / "report" / "px4_estimate.png").is_file()
    row = next(line for line in md.splitlines() if line.startswith("| 0 |"))
    median_cm = float(row.split("|")[2])
    assert median_cm == pytest.approx(np.median(err) * 100, abs=0.1)
