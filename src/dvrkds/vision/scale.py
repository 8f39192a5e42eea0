"""The working size of an image too wide for a step: one rule for the segmentation
(`segment.max_width`), the line search (`features.max_width`) and the live Corrector, and a mask
brought to that size."""

from __future__ import annotations

import cv2
import numpy as np


def reduction(width: int, max_width: int) -> int:
    """k, the least whole number with width // k <= max_width (1 when max_width <= 0: no limit)."""
    return int(width) // (int(max_width) + 1) + 1 if max_width > 0 else 1


def reduced_mask(mask: np.ndarray, k: int) -> np.ndarray:
    """(H, W) mask (bool, or uint8 0/255) -> (max(1, H // k), max(1, W // k)) uint8 0/255: area-resized,
    in where at least half of it was."""
    m = mask.astype(np.uint8) * 255 if mask.dtype == bool else mask
    H, W = mask.shape
    return cv2.compare(cv2.resize(m, (max(1, W // k), max(1, H // k)), interpolation=cv2.INTER_AREA), 127, cv2.CMP_GT)
