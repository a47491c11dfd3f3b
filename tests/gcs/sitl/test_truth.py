"""SIH's ground truth -> mocap pose (gcs.sitl.truth): projection, frames, impairments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.mocap.formats import enu_to_ned
from gcs.sitl.truth import EARTH_RADIUS_M, Impairment, Pose, Truth, ned_to_enu, project

REF = (47.397742, 8.545594, 488.0)  # SIH's default SIH_LOC_LAT0 / LON0 [deg], an altitude [m]


def _yaw_q(yaw_deg: float) -> tuple[float, float, float, float]:
    h = math.radians(yaw_deg) / 2
    return (math.cos(h), 0.0, 0.0, math.sin(h))


def test_a_known_offset_projects_to_metres_as_px4_does() -> None:
    # 1e-4 deg of latitude is R * 1e-4 * pi / 180 north; of longitude that times cos(lat) east
    n, e = project(REF[0] + 1e-4, REF[1], REF[0], REF[1])
    assert n == pytest.approx(EARTH_RADIUS_M * math.radians(1e-4), abs=1e-6)
    assert e == pytest.approx(0.0, abs=1e-9)
    n, e = project(REF[0], REF[1] + 1e-4, REF[0], REF[1])
    assert e == pytest.approx(EARTH_RADIUS_M * math.radians(1e-4) * math.cos(math.radians(REF[0])),
                              rel=1e-6)  # fmt: skip
    assert abs(n) < 1e-3  # the projection's small northing of a pure longitude offset


def test_truth_gives_ned_from_the_first_sample_and_altitude_up() -> None:
    truth = Truth(frame="ned")
    lat0, lon0, alt0 = round(REF[0] * 1e7), round(REF[1] * 1e7), round(REF[2] * 1e3)
    p0 = truth.pose(0.0, lat0, lon0, alt0, (1, 0, 0, 0))
    assert p0.pos == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    p = truth.pose(0.01, lat0 + 90, lon0 - 130, alt0 + 1500, _yaw_q(30))
    # 90e-7 deg north = 1.0008 m, -130e-7 deg east = -0.9785 m at this latitude, 1.5 m up
    assert p.pos[0] == pytest.approx(1.0008, abs=2e-4)
    assert p.pos[1] == pytest.approx(-0.9785, abs=2e-4)
    assert p.pos[2] == pytest.approx(-1.5, abs=1e-9)
    assert p.q == pytest.approx(_yaw_q(30))


@pytest.mark.parametrize("q", [_yaw_q(0), _yaw_q(90), _yaw_q(-135),
                               (0.9, 0.1, -0.3, 0.2), (-0.5, 0.5, 0.5, -0.5)])  # fmt: skip
def test_enu_published_poses_come_back_as_the_ned_truth(q) -> None:
    q = tuple(np.asarray(q) / np.linalg.norm(q))
    pos = (1.0, -2.0, -0.5)
    p_enu, q_enu = ned_to_enu(pos, q)
    assert p_enu == pytest.approx((-2.0, 1.0, 0.5))
    back_p, back_q = enu_to_ned(p_enu, q_enu)
    assert back_p == pytest.approx(pos)
    sign = 1.0 if q[0] >= 0 else -1.0
    assert back_q == pytest.approx(tuple(sign * v for v in q), abs=1e-12)


def test_nose_north_ned_is_enu_yaw_plus_90() -> None:
    _, q = ned_to_enu((0, 0, 0), (1.0, 0.0, 0.0, 0.0))
    assert q == pytest.approx(_yaw_q(90))  # ENU yaw of a vehicle facing north


def test_noise_is_seeded_and_of_the_asked_std() -> None:
    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        imp = Impairment(noise_m=0.01, noise_deg=2.0, seed=seed)
        for k in range(4000):
            imp.push(Pose(k * 0.01, (1.0, 2.0, -3.0), (1.0, 0.0, 0.0, 0.0)))
        out = imp.pop_due(1e9)
        pos = np.array([p.pos for p in out]) - (1.0, 2.0, -3.0)
        ang = np.array([2 * np.asarray(p.q[1:]) for p in out])  # small angles [rad]
        return pos, ang

    pos, ang = run(7)
    assert pos.std(axis=0) == pytest.approx([0.01] * 3, rel=0.06)
    assert np.degrees(ang.std(axis=0)) == pytest.approx([2.0] * 3, rel=0.06)
    assert np.abs(pos.mean(axis=0)).max() < 0.001
    again, _ = run(7)
    other, _ = run(8)
    assert np.array_equal(pos, again) and not np.array_equal(pos, other)


@pytest.mark.parametrize("burst", [1.0, 5.0])
def test_dropouts_at_the_asked_rate(burst: float) -> None:
    imp = Impairment(dropout=0.2, burst=burst, seed=1)
    n = 20000
    for k in range(n):
        imp.push(Pose(k * 0.01, (0, 0, 0), (1, 0, 0, 0)))
    kept = imp.pop_due(1e9)
    assert 1 - len(kept) / n == pytest.approx(0.2, abs=0.02)
    t = np.array([p.t for p in kept])
    gaps = np.round(np.diff(t) / 0.01).astype(int) - 1  # lost samples between kept ones
    runs = gaps[gaps > 0]
    assert runs.mean() == pytest.approx(1 / 0.8 if burst == 1.0 else burst, rel=0.15)


def test_latency_releases_each_pose_delay_after_its_arrival() -> None:
    imp = Impairment(delay_s=0.05)
    for k in range(10):
        imp.push(Pose(k * 0.01, (k, 0, 0), (1, 0, 0, 0)))
    assert imp.pop_due(0.049) == []
    assert imp.next_due() == pytest.approx(0.05)
    due = imp.pop_due(0.075)
    assert [p.pos[0] for p in due] == [0, 1, 2]  # arrived at 0, 0.01, 0.02 (<= 0.025)
    assert [p.t for p in due] == pytest.approx([0.0, 0.01, 0.02])  # stamps stay the arrival
    assert len(imp.pop_due(1.0)) == 7 and imp.next_due() is None


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError):
        Impairment(dropout=1.0)
    with pytest.raises(ValueError):
        Impairment(noise_m=-1)
    with pytest.raises(ValueError):
        Truth(frame="flu")
