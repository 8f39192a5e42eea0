"""The causal correction filter (dvrkds.correction.temporal) against values computed by hand."""

import math

import numpy as np
import pytest

from dvrkds.correction.temporal import CorrectionFilter, filter_corrections, wrap_angles

FRAME_NS = 33_333_333  # 30 Hz


def _theta(t=(0.0, 0.0, 0.1), angles=(0.0, 0.0, 0.0), rest=(0.0, 0.0, 0.0, 0.3)):
    return np.array([*t, *angles, *rest], dtype=np.float64)


def test_gains_are_the_running_mean_then_the_exponential_average():
    f = CorrectionFilter(time_constant_s=1.0)
    obs = _theta()
    corrections = [0.003, 0.009, 0.0, 0.006]  # added to t_x
    out = []
    for i, c in enumerate(corrections):
        hat = obs.copy()
        hat[0] += c
        out.append(f.update(obs, hat, i * FRAME_NS)[0] - obs[0])
    # gains 1, 1/2, 1/3, 1/4: 1 - exp(-1/30) = 0.0328 is smaller than all of them
    assert out == pytest.approx([0.003, 0.006, 0.004, 0.0045])
    for n in range(5, 40):  # until 1/n drops under the exponential gain
        hat = obs.copy()
        f.update(obs, hat, (n - 1) * FRAME_NS)
    before = f._delta[0]
    hat = obs.copy()
    hat[0] += 0.010
    after = f.update(obs, hat, 39 * FRAME_NS)[0] - obs[0]
    gain = 1 - math.exp(-FRAME_NS * 1e-9 / 1.0)
    assert gain > 1 / 40
    assert after == pytest.approx(before + gain * (0.010 - before))


def test_a_constant_correction_passes_through_and_noise_is_averaged_away():
    rng = np.random.default_rng(0)
    n = 300
    obs = np.tile(_theta(), (n, 1))
    obs[:, 0] += np.linspace(0, 0.05, n)  # the robot moves; its error stays
    truth_delta = np.array([0.003, 0.011, -0.011, 0.01, -0.02, 0.005, 0.0, 0.0, 0.0, 0.0])
    stamps = np.arange(n) * FRAME_NS
    traj = np.array(["a"] * n)
    clean = filter_corrections(obs, obs + truth_delta, traj, stamps, 1.0)
    np.testing.assert_allclose(clean - obs, np.tile(truth_delta, (n, 1)), atol=1e-12)
    noisy_hat = obs + truth_delta + rng.normal(0, 0.003, (n, 10))
    smoothed = filter_corrections(obs, noisy_hat, traj, stamps, 1.0)
    raw_err = np.sqrt(np.mean((noisy_hat[60:] - obs[60:] - truth_delta) ** 2))
    smooth_err = np.sqrt(np.mean((smoothed[60:] - obs[60:] - truth_delta) ** 2))
    # the steady-state exponential average of white noise: variance gain / (2 - gain)
    gain = 1 - math.exp(-1 / 30)
    assert smooth_err == pytest.approx(raw_err * math.sqrt(gain / (2 - gain)), rel=0.35)
    assert smooth_err < raw_err / 4


def test_zero_time_constant_leaves_every_frame_as_it_is():
    rng = np.random.default_rng(1)
    obs, hat = rng.normal(size=(20, 10)), rng.normal(size=(20, 10))
    hat[:, 3:6] = obs[:, 3:6] + rng.uniform(-1, 1, (20, 3))
    out = filter_corrections(obs, hat, np.array(["a"] * 20), np.arange(20) * FRAME_NS, 0.0)
    np.testing.assert_allclose(out, hat, atol=1e-12)


def test_angle_differences_wrap_across_pi():
    assert wrap_angles(np.array([0, 0, 0, 2 * math.pi - 0.1, -2 * math.pi + 0.2, math.pi, 0, 0, 0, 0]))[3:6] == \
        pytest.approx([-0.1, 0.2, math.pi])
    f = CorrectionFilter(time_constant_s=1.0)
    obs = _theta(angles=(math.pi - 0.01, 0, 0))
    hat = _theta(angles=(-math.pi + 0.01, 0, 0))  # a correction of +0.02 rad, written across the wrap
    f.update(obs, hat, 0)
    out = f.update(obs, hat, FRAME_NS)
    assert wrap_angles(out - obs)[3] == pytest.approx(0.02)


def test_trajectories_are_filtered_apart_in_stamp_order_and_a_gap_restarts():
    obs = np.zeros((5, 10))
    hat = np.zeros((5, 10))
    hat[:, 0] = [0.002, 0.004, 0.010, 0.020, 0.006]
    traj = np.array(["b", "a", "b", "a", "b"])
    stamps = np.array([2, 0, 0, 1, 1]) * FRAME_NS
    out = filter_corrections(obs, hat, traj, stamps, 1.0)
    # a: 0.004 then mean(0.004, 0.020); b in stamp order: 0.010, 0.006, 0.002 -> running means
    assert out[:, 0] == pytest.approx([0.006, 0.004, 0.010, 0.012, 0.008])
    gap = filter_corrections(obs[:2], hat[:2], np.array(["a", "a"]), np.array([0, 3_000_000_000]), 1.0, max_gap_s=1.0)
    assert gap[1, 0] == pytest.approx(0.004)  # restarted: not the mean 0.003


def test_bad_shapes_and_time_constants_are_refused():
    with pytest.raises(ValueError, match="time constant"):
        CorrectionFilter(-1.0)
    with pytest.raises(ValueError, match=r"\(N, 10\)"):
        filter_corrections(np.zeros((3, 10)), np.zeros((2, 10)), np.array(["a"] * 3), np.arange(3), 1.0)
