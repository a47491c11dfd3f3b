"""Feed-forward and yaw following as the vehicle receives them: a transparent UDP relay in front
of a real `mockpx4` decodes every SET_POSITION_TARGET_LOCAL_NED the GCS sends during one trial
of the short figure-eight, in each feed-forward mode. About 40 s per mode."""

from __future__ import annotations

import numpy as np
import pytest
from fly_helpers import SHORT, MavlinkRelay

from gcs.engine.campaign import Campaign
from gcs.simproc import SimProcess, free_udp_port
from mission.config import config_to_dict, load_config
from mission.plan import build_plan

pytestmark = pytest.mark.integration

# SET_POSITION_TARGET_LOCAL_NED type_mask bits: set = ignore (MAVLink POSITION_TARGET_TYPEMASK)
VEL_IGNORED, ACC_IGNORED, YAW_IGNORED = 0x38, 0x1C0, 0x400


class SetpointRelay(MavlinkRelay):
    """The relay, also keeping each setpoint: (t, type_mask, pos, vel, acc, yaw)."""

    def __init__(self, *args):
        super().__init__(*args)
        self.setpoints: list[tuple] = []

    def _on(self, data: bytes, addr) -> None:
        if addr == self.gcs:
            import time

            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append((
                        time.monotonic(), msg.type_mask, (msg.x, msg.y, msg.z),
                        (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz), msg.yaw,
                    ))  # fmt: skip
            if self.mock_addr is not None:
                self.transport.sendto(data, self.mock_addr)
        else:
            self.mock_addr = addr
            self.transport.sendto(data, self.gcs)


async def fly_one_trial(tmp_path, **overrides):
    cfg0 = load_config(None, {**SHORT, **overrides})
    async with SimProcess(config_to_dict(cfg0)["sim"], log_path=tmp_path / "mock.log") as ep:
        gcs_port = free_udp_port()
        relay = SetpointRelay(int(ep.mavlink_url.rsplit(":", 1)[1]), gcs_port)
        await relay.start()
        cfg = load_config(None, {
            **SHORT, **overrides, "vehicle.url": f"udpin://127.0.0.1:{gcs_port}",
            "mocap.endpoints": [ep.zenoh_endpoint], "mocap.key": ep.mocap_key,
        })  # fmt: skip
        c = Campaign(build_plan(cfg), n_trials=1)
        try:
            await c.connect()
            await c.takeoff()
            series = c.series  # the trial's (the campaign moves on to U_1's after learning)
            result = await c.run_trial()
        finally:
            await c.shutdown()
            relay.close()
    return c, result, relay, series


def trial_setpoints(relay, series):
    """The received setpoints that are samples of the trial's series, in order: for each, the
    index of the series sample whose position it carries (float32 on the wire)."""
    pos = np.asarray(series.pos, dtype=np.float32).astype(float)
    out = []
    for sp in relay.setpoints:
        p = np.asarray(sp[2], dtype=float)
        k = int(np.argmin(np.linalg.norm(pos - p, axis=1)))
        if np.linalg.norm(pos[k] - p) < 1e-6:
            out.append((k, sp))
    # the trial's stretch: strictly increasing sample indices from the series' first (the hold
    # after the trial repeats its last position: those are not samples of the series)
    ks = [k for k, _ in out]
    start = max(i for i in range(len(ks)) if ks[i] == 0)
    stretch = [out[start]]
    for x in out[start + 1 :]:
        if x[0] > stretch[-1][0]:
            stretch.append(x)
    return stretch


@pytest.mark.timeout(180)
@pytest.mark.parametrize(
    ("mode", "interp"),
    [("none", "linear"), ("velocity", "bspline"), ("velocity+acceleration", "bspline")],
)
async def test_setpoints_carry_the_derivatives_and_the_prediction_holds(tmp_path, mode, interp):
    extra = {"trajectory.feedforward": mode, "trajectory.interpolation": interp}
    if mode == "velocity+acceleration":
        extra["trajectory.yaw"] = "follow"
    c, result, relay, s = await fly_one_trial(tmp_path, **extra)
    # a clean trial: no abort, and the deviation monitor's prediction (the model of the mode
    # flown) stayed well within its bound; a position-only model flying feed-forward deviates
    # by about half a metre on this path
    assert result.status == "ok", result.status
    assert result.max_deviation < 0.5 * c.cfg.safety.max_deviation, result.max_deviation
    got = trial_setpoints(relay, s)
    assert len(got) > 0.9 * len(s), (len(got), len(s))
    ks = np.array([k for k, _ in got])
    masks = np.array([sp[1] for _, sp in got])
    vel = np.array([sp[3] for _, sp in got])
    acc = np.array([sp[4] for _, sp in got])
    yaw = np.array([sp[5] for _, sp in got])
    if mode == "none":
        assert np.all(masks & VEL_IGNORED == VEL_IGNORED)
        assert np.all(masks & ACC_IGNORED == ACC_IGNORED)
        return
    # the velocity (and acceleration) sent with each setpoint are the series' exact ones
    assert np.all(masks & VEL_IGNORED == 0)
    np.testing.assert_allclose(vel, s.vel[ks], atol=1e-5)
    if mode == "velocity":
        assert np.all(masks & ACC_IGNORED == ACC_IGNORED)
        return
    assert np.all(masks & ACC_IGNORED == 0)
    np.testing.assert_allclose(acc, s.acc[ks], atol=1e-4)
    # yaw following: the heading sent is the tangent heading of the series (lab profile:
    # mocap and PX4 share north), turning at most trajectory.max_yaw_rate
    assert np.all(masks & YAW_IGNORED == 0)
    gap = (yaw - (s.yaw[ks] + np.radians(c.flight.yaw_offset)) + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(gap).max() < 1e-5
    dyaw = np.abs((np.diff(s.yaw) + np.pi) % (2 * np.pi) - np.pi) * s.rate_hz
    assert dyaw.max() <= np.radians(c.cfg.trajectory.max_yaw_rate) + 1e-9
    assert np.ptp(np.unwrap(yaw)) > np.pi / 2  # it really turned along the eight
