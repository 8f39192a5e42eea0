"""Causal smoothing of a per-frame correction along a trajectory (not in the paper).

The network corrects each frame on its own, so every frame's estimate carries that frame's image
noise (the keypoints' disparity, which states the depth, is noisy by a few px a frame). The
correction itself, delta = theta_hat - theta_obs, changes slowly: theta's first six parameters are
the camera-to-roll-base transform, whose error is the registration's (one transform per set-up)
composed with the first joints' errors. A first-order causal filter of delta, with a time constant
of about a second, keeps that slow part and averages the per-frame noise away. It needs no
rendering: the evaluate stage times it with the network (0.3 ms a frame more, in the full benchmark).

The gain of frame n after a (re)start is max(1 / n, 1 - exp(-dt / tau)): the running mean at
first (the steady state of a random-walk Kalman filter is this exponential average, and a wide
initial covariance makes its first gains 1 / n), then the exponential average, dt from the frames'
stamps so that a dropped frame counts as the time it took. A stamp that goes back or jumps by more
than `max_gap_s` restarts the filter.
"""

from __future__ import annotations

import math

import numpy as np

ANGLES = slice(3, 6)  # theta's Euler angles, whose differences are wrapped to (-pi, pi]


def wrap_angles(delta: np.ndarray) -> np.ndarray:
    """(..., 10) theta differences with their Euler-angle components wrapped to (-pi, pi]."""
    out = np.array(delta, dtype=np.float64, copy=True)
    out[..., ANGLES] = -np.remainder(-out[..., ANGLES] + np.pi, 2 * np.pi) + np.pi
    return out


class CorrectionFilter:
    """Online smoothing of one trajectory's correction (batch 1, frame after frame, as a robot runs it).

    Args:
        time_constant_s: tau of the exponential average (s); 0 leaves every frame's estimate as it is.
        max_gap_s: a step in time longer than this (or a stamp that goes back) restarts the filter.
    """

    def __init__(self, time_constant_s: float, max_gap_s: float = 1.0):
        if not time_constant_s >= 0:
            raise ValueError(f"time constant must be >= 0 s, not {time_constant_s!r}")
        self.time_constant_s, self.max_gap_s = float(time_constant_s), float(max_gap_s)
        self.reset()

    def reset(self) -> None:
        self._delta: np.ndarray | None = None
        self._stamp_ns: int | None = None
        self._count = 0

    def update(self, theta_obs: np.ndarray, theta_hat: np.ndarray, stamp_ns: int) -> np.ndarray:
        """(10,) this frame's robot estimate and per-frame correction -> (10,) the filtered estimate."""
        theta_obs = np.asarray(theta_obs, dtype=np.float64)
        delta = wrap_angles(np.asarray(theta_hat, dtype=np.float64) - theta_obs)
        if self._stamp_ns is not None:
            dt = (int(stamp_ns) - self._stamp_ns) * 1e-9
            if dt < 0 or dt > self.max_gap_s:
                self.reset()
        if self._delta is None or self.time_constant_s == 0:
            self._delta, self._count = delta, 1
        else:
            self._count += 1
            gain = max(1.0 / self._count, 1.0 - math.exp(-dt / self.time_constant_s))
            self._delta = self._delta + gain * wrap_angles(delta - self._delta)
        self._stamp_ns = int(stamp_ns)
        return theta_obs + self._delta


def filter_corrections(theta_obs: np.ndarray, theta_hat: np.ndarray, trajectory: np.ndarray, stamp_ns: np.ndarray,
                       time_constant_s: float, max_gap_s: float = 1.0) -> np.ndarray:
    """The causal filter over every trajectory of a frame set, each in stamp order.

    Args:
        theta_obs, theta_hat: (N, 10) robot estimates and per-frame corrected estimates.
        trajectory: (N,) trajectory names; each is filtered on its own.
        stamp_ns: (N,) frame stamps.

    Returns:
        (N, 10) filtered estimates, in the input's order.
    """
    theta_obs, theta_hat = np.asarray(theta_obs, np.float64), np.asarray(theta_hat, np.float64)
    if theta_obs.shape != theta_hat.shape or theta_obs.ndim != 2:
        raise ValueError(f"theta_obs {theta_obs.shape} and theta_hat {theta_hat.shape} must both be (N, 10)")
    trajectory, stamp_ns = np.asarray(trajectory), np.asarray(stamp_ns, np.int64)
    out = np.empty_like(theta_hat)
    for name in dict.fromkeys(trajectory.tolist()):
        rows = np.flatnonzero(trajectory == name)
        rows = rows[np.argsort(stamp_ns[rows], kind="stable")]
        f = CorrectionFilter(time_constant_s, max_gap_s)
        for k in rows:
            out[k] = f.update(theta_obs[k], theta_hat[k], int(stamp_ns[k]))
    return out
