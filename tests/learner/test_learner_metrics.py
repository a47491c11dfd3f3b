import math

import numpy as np
import pytest

from learner.metrics import learning_table, per_axis, position_error

Y = np.array([[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]])
YD = np.zeros((3, 2))


def test_position_error_is_the_mean_per_sample_distance():
    # per-sample distances 0, 5, sqrt(2): eq. 3.2 as corrected (not ||E||_2 / N)
    assert position_error(Y + 1.0, YD + 1.0) == pytest.approx((0 + 5 + math.sqrt(2)) / 3)
    assert position_error(Y, YD, window=np.array([False, True, True])) == pytest.approx(
        (5 + math.sqrt(2)) / 2
    )
    assert position_error(Y, YD, window=slice(1, 2)) == pytest.approx(5.0)
    assert position_error(Y, YD) != pytest.approx(np.linalg.norm(Y) / 3)


def test_per_axis_rms_and_max():
    m = per_axis(Y, YD)
    np.testing.assert_allclose(m["rms"], [math.sqrt(10 / 3), math.sqrt(17 / 3)])
    np.testing.assert_allclose(m["max"], [3.0, 4.0])
    m = per_axis(-Y, YD, window=slice(2, 3))
    np.testing.assert_allclose(m["max"], [1.0, 1.0])


def test_learning_table():
    rows = learning_table([2.0, 1.0, 0.5, 0.6])
    assert [r["j"] for r in rows] == [0, 1, 2, 3]
    assert [r["ratio"] for r in rows] == pytest.approx([1.0, 0.5, 0.25, 0.3])
    assert rows[0]["change"] is None
    assert [r["change"] for r in rows[1:]] == pytest.approx([-0.5, -0.5, 0.2])


def test_bad_metric_arguments():
    with pytest.raises(ValueError, match="y"):
        position_error(Y[:2], YD)
    with pytest.raises(ValueError, match="y"):
        position_error(np.full((3, 2), np.nan), YD)
    with pytest.raises(ValueError, match="window"):
        position_error(Y, YD, window=np.array([True, False]))
    with pytest.raises(ValueError, match="window"):
        position_error(Y, YD, window=np.zeros(3, dtype=bool))
    with pytest.raises(ValueError, match="e_pos"):
        learning_table([])
