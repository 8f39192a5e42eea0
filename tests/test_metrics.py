"""Evaluation metrics against values computed by hand."""

import math

import numpy as np
import pytest

from dvrkds.evaluation import summarize, trajectory_metrics, with_reduction


def _poses(positions_mm, yaw_deg=None):
    T = np.tile(np.eye(4), (len(positions_mm), 1, 1))
    T[:, :3, 3] = np.asarray(positions_mm, dtype=float) / 1000.0
    if yaw_deg is not None:
        for i, a in enumerate(np.radians(yaw_deg)):
            T[i, :2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return T


def test_translation_rmse_norm_and_nrmse_by_hand():
    true = _poses([[0, 0, 100], [10, 0, 100], [20, 0, 100]])
    hat = _poses([[3, 4, 100], [10, 0, 100], [20, 0, 112]])
    m = trajectory_metrics(hat, true)
    assert m["rmse_x"] == pytest.approx(math.sqrt(9 / 3))
    assert m["rmse_y"] == pytest.approx(math.sqrt(16 / 3))
    assert m["rmse_z"] == pytest.approx(math.sqrt(144 / 3))
    assert m["rmse_euclidean"] == pytest.approx(math.sqrt((25 + 0 + 144) / 3))
    # norms: |(3,4,100)| - 100, 0, |(20,0,112)| - |(20,0,100)|
    d = [math.sqrt(9 + 16 + 100**2) - 100, 0.0, math.sqrt(400 + 112**2) - math.sqrt(400 + 100**2)]
    assert m["rmse_norm"] == pytest.approx(math.sqrt(sum(x * x for x in d) / 3))
    assert m["nrmse_x"] == pytest.approx(100 * math.sqrt(3) / 20)
    assert math.isnan(m["nrmse_y"])  # no range in y


def test_rotation_rmse_by_hand():
    true = _poses([[0, 0, 100]] * 2, yaw_deg=[0, 30])
    hat = _poses([[0, 0, 100]] * 2, yaw_deg=[10, 30])
    m = trajectory_metrics(hat, true)
    assert m["rot_rmse_yaw"] == pytest.approx(math.sqrt(100 / 2))
    assert m["rot_rmse_geodesic"] == pytest.approx(math.sqrt(100 / 2))
    assert m["rot_rmse_roll"] == pytest.approx(0.0, abs=1e-9)


def test_reduction_and_summary():
    true = _poses([[0, 0, 100], [0, 0, 110]])
    unc = trajectory_metrics(_poses([[4, 0, 100], [4, 0, 110]]), true)
    cor = trajectory_metrics(_poses([[1, 0, 100], [1, 0, 110]]), true)
    r = with_reduction(cor, unc)
    assert r["reduction_rmse_x"] == pytest.approx(75.0)
    s = summarize([{"a": 1.0}, {"a": 3.0}])
    assert s["a"] == (2.0, 1.0)
