"""A MicronTracker-like optical tracker: marker poses at about 50 Hz in the tracker's frame, with
noise (about 0.2 mm and 0.2 degrees) and occlusion dropouts."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _rotvec_matrices(v: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 3, 3)."""
    theta = np.linalg.norm(v, axis=-1, keepdims=True)
    k = v / np.maximum(theta, 1e-12)
    K = np.zeros((len(v), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K -= K.transpose(0, 2, 1)
    th = theta[..., None]
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


@dataclass(frozen=True)
class TrackerNoise:
    """Per-axis noise: 0.115 mm and 0.115 deg per axis make about 0.2 mm / 0.2 deg in norm."""

    position_m: float = 0.000115
    rotation_rad: float = math.radians(0.115)
    dropout_per_s: float = 0.15
    dropout_s: tuple[float, float] = (0.05, 0.4)


def noisy_poses(T: np.ndarray, rng: np.random.Generator, noise: TrackerNoise) -> np.ndarray:
    """(N, 4, 4) true poses -> measured poses with translation and rotation noise."""
    out = T.copy()
    R = _rotvec_matrices(rng.normal(0.0, noise.rotation_rad, (len(T), 3)))
    out[:, :3, :3] = R @ T[:, :3, :3]
    out[:, :3, 3] += rng.normal(0.0, noise.position_m, (len(T), 3))
    return out


def visibility(times_s: np.ndarray, rng: np.random.Generator, noise: TrackerNoise, rate_scale: float = 1.0) -> np.ndarray:
    """(N,) sample times -> (N,) bool, False during random occlusion dropouts."""
    valid = np.ones(len(times_s), bool)
    duration = float(times_s[-1] - times_s[0]) if len(times_s) else 0.0
    n = rng.poisson(noise.dropout_per_s * rate_scale * duration)
    for start in rng.uniform(times_s[0], times_s[-1], n) if len(times_s) else []:
        length = rng.uniform(*noise.dropout_s)
        valid[(times_s >= start) & (times_s < start + length)] = False
    return valid
