"""The working size of an image too wide for a step: one rule for the segmentation
(`segment.max_width`), the line search (`features.max_width`) and the live Corrector."""

from __future__ import annotations


def reduction(width: int, max_width: int) -> int:
    """k, the least whole number with width // k <= max_width (1 when max_width <= 0: no limit)."""
    return int(width) // (int(max_width) + 1) + 1 if max_width > 0 else 1
