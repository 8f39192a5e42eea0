"""Time series: values sampled at one set of stamps, read at another (joints at the frame stamps).

Pure numpy; stamps are int64 nanoseconds. Nothing is extrapolated: a stamp outside the samples, or
between two samples farther apart than the allowed gap, gets NaN and is flagged invalid.
"""

from __future__ import annotations

import numpy as np


def resample(stamps: np.ndarray, values: np.ndarray, at: np.ndarray, max_gap_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of (N, D) `values` sampled at sorted `stamps` onto `at` (M,).

    Returns ((M, D) values, (M,) valid): invalid (NaN) where `at` is outside [stamps[0],
    stamps[-1]] or the bracketing samples are more than max_gap_ns apart.
    """
    stamps = np.asarray(stamps, np.int64)
    values = np.asarray(values, np.float64).reshape(len(stamps), -1)
    at = np.asarray(at, np.int64)
    out = np.full((len(at), values.shape[1]), np.nan)
    if len(stamps) == 0:
        return out, np.zeros(len(at), bool)
    hi = np.searchsorted(stamps, at, side="left")
    exact = (hi < len(stamps)) & (stamps[np.minimum(hi, len(stamps) - 1)] == at)
    lo = np.clip(hi - 1, 0, len(stamps) - 1)
    hic = np.clip(hi, 0, len(stamps) - 1)
    inside = (hi > 0) & (hi < len(stamps))
    gap = stamps[hic] - stamps[lo]
    valid = exact | (inside & (gap <= max_gap_ns))
    # interpolate relative to the lower sample (int64 differences keep ns precision)
    w = np.where(gap > 0, (at - stamps[lo]) / np.where(gap > 0, gap, 1), 0.0)
    interp = values[lo] + (values[hic] - values[lo]) * w[:, None]
    interp[exact] = values[np.minimum(hi, len(stamps) - 1)[exact]]
    out[valid] = interp[valid]
    return out, valid


class StampedRows:
    """The newest `span_ns` of a stream of (stamp, (D,) row) readings pushed in time order, held in
    numpy arrays (amortised O(1) per push, no copy per read)."""

    def __init__(self, width: int, span_ns: int, capacity: int = 256) -> None:
        self.span_ns = int(span_ns)
        capacity = max(1, int(capacity))
        self._stamps = np.empty(capacity, np.int64)
        self._rows = np.empty((capacity, int(width)), np.float64)
        self._lo = self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    def push(self, stamp_ns: int, row: np.ndarray) -> None:
        """Appends one reading and drops those older than span_ns before it."""
        if self._hi == len(self._stamps):  # full at the end: move the held rows to the front, growing if half full
            n, cap = len(self), len(self._stamps)
            stamps, rows = self._stamps, self._rows
            if n > cap // 2:
                self._stamps, self._rows = np.empty(2 * cap, np.int64), np.empty((2 * cap, rows.shape[1]), np.float64)
            self._stamps[:n], self._rows[:n] = stamps[self._lo:self._hi], rows[self._lo:self._hi]
            self._lo, self._hi = 0, n
        self._stamps[self._hi], self._rows[self._hi] = int(stamp_ns), row
        self._hi += 1
        self._lo += int(np.searchsorted(self._stamps[self._lo:self._hi], int(stamp_ns) - self.span_ns, side="left"))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """((N,) int64 stamps, (N, D) rows), oldest first (views: read, do not keep)."""
        return self._stamps[self._lo:self._hi], self._rows[self._lo:self._hi]
