"""Label-free augmentation of the shard frames: a perturbed robot estimate.

A lab's registration error is one fixed transform per set-up, so on the shards of one set-up the
camera-to-PSM part of (theta_true - theta_obs) is nearly the same on every frame: a network
fine-tuned there can lower its loss by adding that constant, whatever the images say, and then
applies it unchanged to a recalibrated set-up. Adding a random hand-eye offset to theta_obs of some
training frames (the reference masks, keypoints and lines stay those of the images) makes the
needed correction vary from frame to frame, so it can only be read from the images. The loss still
compares the rendering of theta_hat with the image features only: no ground truth is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Iterator

import numpy as np
import torch

from dvrkds.correction.training import FrameBatch


@dataclass(frozen=True)
class Jitter:
    """params.yaml train.jitter: uniform +/- offsets added to theta_obs (camera-to-PSM part) of a
    `fraction` of the shard training frames; translation_mm = (0, 0, 0) and rotation_deg = 0 turn
    it off."""

    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: float = 0.0
    fraction: float = 0.5

    @classmethod
    def from_dict(cls, d: dict, base: "Jitter | None" = None, where: str = "params.yaml train.jitter") -> "Jitter":
        """The settings of `d`, the others from `base` (default: off)."""
        from dvrkds.errors import InputError

        base = base or cls()
        if not isinstance(d, dict):
            raise InputError(f"{where}: expected a mapping {{translation_mm, rotation_deg, fraction}}, got {d!r}; "
                             f"to turn it off set fraction: 0")
        unknown = set(d) - {"translation_mm", "rotation_deg", "fraction"}
        if unknown:
            raise InputError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} (translation_mm, rotation_deg, fraction)")
        d = {**base.to_dict(), **d}
        if not isinstance(d["translation_mm"], (list, tuple)):
            raise InputError(f"{where}.translation_mm: expected a list of three numbers (mm), got {d['translation_mm']!r}")
        try:
            t = tuple(float(x) for x in d["translation_mm"])
            out = cls(translation_mm=t, rotation_deg=float(d["rotation_deg"]), fraction=float(d["fraction"]))
        except (TypeError, ValueError):
            raise InputError(f"{where}: translation_mm must be three numbers, rotation_deg and fraction numbers; got {d!r}") from None
        if len(t) != 3 or min(t) < 0 or out.rotation_deg < 0 or not 0.0 <= out.fraction <= 1.0:
            raise InputError(f"{where}: translation_mm needs three values >= 0, rotation_deg >= 0 and fraction in [0, 1]; got {d!r}")
        return out

    def to_dict(self) -> dict:
        return {"translation_mm": list(self.translation_mm), "rotation_deg": self.rotation_deg, "fraction": self.fraction}

    @property
    def active(self) -> bool:
        return self.fraction > 0 and (max(self.translation_mm) > 0 or self.rotation_deg > 0)


def hand_eye_offsets(n: int, jitter: Jitter, rng: np.random.Generator) -> np.ndarray:
    """(n, 10) offsets: uniform +/- translation (m) and Euler angles (rad) on theta[0:6] of about
    `fraction` of the rows (the others zero); the joints and the jaw are left alone."""
    out = np.zeros((n, 10))
    u = rng.uniform(-1.0, 1.0, (n, 6))
    chosen = rng.uniform(size=n) < jitter.fraction
    out[:, 0:3] = u[:, 0:3] * np.asarray(jitter.translation_mm) * 1e-3
    out[:, 3:6] = u[:, 3:6] * math.radians(jitter.rotation_deg)
    out[~chosen] = 0.0
    return out


def jittered(batches: Callable[[int], Iterator[FrameBatch]], jitter: Jitter, seed: int) -> Callable[[int], Iterator[FrameBatch]]:
    """epoch -> the same batches with theta_obs perturbed (seeded by seed and epoch, so that a
    resumed run, and every torchrun process, draws the same offsets)."""
    if not jitter.active:
        return batches

    def epoch_batches(epoch: int) -> Iterator[FrameBatch]:
        rng = np.random.default_rng([seed, epoch, 0x6A])
        for b in batches(epoch):
            offsets = torch.as_tensor(hand_eye_offsets(len(b.theta_obs), jitter, rng), dtype=b.theta_obs.dtype)
            yield replace(b, theta_obs=b.theta_obs + offsets)
    return epoch_batches
