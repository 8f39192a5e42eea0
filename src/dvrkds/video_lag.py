"""Estimating the lag of a recording's video behind its joints, from the data alone.

Real rigs record video and joints through separate pipelines, so an image's header stamp is the instant
it shows plus a constant lag (often hundreds of ms, up to seconds). The tool's motion in the images is
compared with its motion predicted by the joints:

- the observed signal, per camera ("view"): features of the colour-only tool mask of each sampled
  rectified image (its centroid), at the images' stamps t_i;
- the reference: features of the tool's pose on a uniform grid of the joints' clock (projected points of
  the tracked end-effector, or the tool's keypoints projected from the measured joints).

For a candidate lag L the reference is interpolated at t_i - L and an affine map (plus offset: it absorbs
the hand-eye error's offset and the difference between a mask's centroid and projected points) is fitted
from it to each view's features by least squares; L's score is the share of the observed motion the fits
explain (R^2). A coarse scan over the search range is refined on a 1 ms grid
around its best lag (every candidate fitted on the same frames); the estimate is the peak of a parabola
fitted to those scores, re-centred once. The
confidence compares the best fit with the best one farther than `exclusion_ms` from it (a second,
similar peak: periodic motion, no motion, a wrong tool):

    confidence = (R^2_best - R^2_other) / (1 - R^2_other), in [0, 1].

`video_lag_ms` is the video stamp minus the joints' stamp of the same instant: the joints of the
frame stamped t are those at t - lag.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: the fewest frames a fit needs (and three per unknown of the affine map)
MIN_FRAMES = 30
#: a candidate lag is scored only where the reference covers this share of a view's frames with a mask
#: (a large lag on a short recording would leave a few frames that any motion fits)
MIN_OVERLAP = 0.6
#: the fine search spans this many coarse steps either side of the coarse best
FINE_STEPS = 4


@dataclass(frozen=True)
class LagEstimate:
    """The result of `estimate_lag`."""

    lag_ms: float  # video stamp minus joints' stamp of the same instant
    confidence: float  # in [0, 1] (module docstring)
    r2: float  # the best fit's R^2
    r2_other: float  # the best fit's R^2 farther than exclusion_ms from the best lag
    frames: int  # observed frames the best fit used
    curve_ms: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # (C,) coarse candidate lags
    curve_r2: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # (C,) their R^2 (NaN: too few frames)


def _interp(grid_ns: np.ndarray, values: np.ndarray, at_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(G,), (G, 2), (N,) -> values linearly interpolated at at_ns (N, 2), and inside (N,) bool (within the
    grid's span and between two valid grid values)."""
    inside = (at_ns >= grid_ns[0]) & (at_ns <= grid_ns[-1])
    x = (at_ns - grid_ns[0]).astype(np.float64)
    g = (grid_ns - grid_ns[0]).astype(np.float64)
    out = np.stack([np.interp(x, g, values[:, k]) for k in range(values.shape[1])], 1)
    ok = np.isfinite(values).all(1)
    j = np.clip(np.searchsorted(g, x, side="right") - 1, 0, len(g) - 2)
    inside &= ok[j] & ok[j + 1]
    return out, inside


def fit_sums(observed: np.ndarray, predicted: np.ndarray) -> tuple[float, float]:
    """The least-squares affine fit of predicted (N, F) to observed (N, D): (SSR, SST) over all of
    observed's axes, each per degree of freedom (N - F - 1 and N - 1), so that fits over different
    numbers of frames compare (adjusted R^2)."""
    n, f = predicted.shape
    A = np.concatenate((predicted, np.ones((n, 1))), 1)
    coef, *_ = np.linalg.lstsq(A, observed, rcond=None)
    return (float(((observed - A @ coef) ** 2).sum()) / max(n - f - 1, 1),
            float(((observed - observed.mean(0)) ** 2).sum()) / max(n - 1, 1))


View = tuple[np.ndarray, np.ndarray]  # (N,) image stamps (ns), (N, D) observed features (NaN: none)


def lag_scores(views: list[View], grid_ns: np.ndarray, kinematic: np.ndarray, lags_ms: np.ndarray,
               min_frames: int = MIN_FRAMES, min_overlap: float = MIN_OVERLAP,
               common: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """R^2 and frames used per candidate lag.

    views: per camera, the image stamps (N,) and observed features (N, D) (each view its own affine fit);
    grid_ns: (G,) increasing stamps of the joints' clock; kinematic: (G, F) reference features there
    (NaN: none); lags_ms: (C,). Returns (C,) adjusted R^2 = 1 - sum SSR / sum SST over the views (NaN
    where a view has fewer than min_frames frames, or less than min_overlap of its frames with a mask,
    overlapping the reference) and (C,) frame counts. common: every candidate is fitted on the same frames
    (those every candidate can use), so that the scores of nearby lags differ by the lag alone, not by
    frames entering or leaving (the fine search)."""
    r2 = np.full(len(lags_ms), np.nan)
    used = np.zeros(len(lags_ms), np.int64)
    shared = []
    for frame_ns, observed in views:
        ok = np.isfinite(observed).all(1)
        if common:
            for lag in lags_ms:
                pred, inside = _interp(grid_ns, kinematic, np.asarray(frame_ns, np.int64) - int(round(lag * 1e6)))
                ok &= inside & np.isfinite(pred).all(1)
        shared.append(ok)
    for c, lag in enumerate(lags_ms):
        ssr = sst = 0.0
        enough = True
        for (frame_ns, observed), ok in zip(views, shared):
            pred, inside = _interp(grid_ns, kinematic, np.asarray(frame_ns, np.int64) - int(round(lag * 1e6)))
            seen = np.isfinite(observed).all(1)
            keep = ok & inside & np.isfinite(pred).all(1)
            used[c] += int(keep.sum())
            if keep.sum() < max(min_frames, min_overlap * seen.sum(), 3 * (kinematic.shape[1] + 1)):
                enough = False
                break
            a, b = fit_sums(observed[keep], pred[keep])
            ssr, sst = ssr + a, sst + b
        if enough and sst > 0:
            r2[c] = 1.0 - ssr / sst
    return r2, used


def estimate_lag(views: list[View], grid_ns: np.ndarray, kinematic: np.ndarray, search_ms: tuple[float, float],
                 coarse_step_ms: float = 10.0, exclusion_ms: float = 200.0, min_frames: int = MIN_FRAMES) -> LagEstimate:
    """The lag that best explains the observed motion by the reference's (module docstring).

    Shapes as `lag_scores`; search_ms: (low, high) candidate lags; coarse_step_ms: the scan's step."""
    lo, hi = float(search_ms[0]), float(search_ms[1])
    coarse = np.arange(lo, hi + coarse_step_ms / 2, coarse_step_ms)
    r2, used = lag_scores(views, grid_ns, kinematic, coarse, min_frames)
    if not np.isfinite(r2).any():
        return LagEstimate(0.0, 0.0, float("nan"), float("nan"), 0, coarse, r2)
    best = int(np.nanargmax(r2))
    # the fine search: every ms within FINE_STEPS coarse steps of the coarse best, on frames common to all
    # of them; the lag is the peak of a parabola fitted to all those scores (a slow motion's peak is broad
    # and bumpy: its centre is the estimate), re-centred once on that peak
    lag = float(coarse[best])
    half = FINE_STEPS * coarse_step_ms
    for _ in range(2):
        fine = np.arange(lag - half, lag + half + 0.5, 1.0)
        fr2, fused = lag_scores(views, grid_ns, kinematic, fine, min_frames, common=True)
        ok = np.isfinite(fr2)
        if ok.sum() < 5:
            break
        a2, a1, _ = np.polyfit(fine[ok] - lag, fr2[ok], 2)
        step = -a1 / (2 * a2) if a2 < 0 else float(fine[ok][np.argmax(fr2[ok])] - lag)
        lag += float(np.clip(step, -half, half))
    k = int(np.argmin(np.abs(fine - lag)))
    far = np.abs(coarse - lag) > exclusion_ms
    r2_other = float(np.nanmax(r2[far])) if np.isfinite(r2[far]).any() else 0.0
    r2_best = float(np.nanmax(fr2)) if np.isfinite(fr2).any() else float(r2[best])
    floor = max(r2_other, 0.0)
    conf = (r2_best - floor) / (1.0 - floor) if r2_best < 1 else 1.0
    return LagEstimate(lag, float(np.clip(conf, 0.0, 1.0)), r2_best, r2_other, int(fused[k]), coarse, r2)


def mask_centroid(mask: np.ndarray, min_area_px: int = 1) -> tuple[float, float]:
    """(H, W) mask (non-zero: tool) -> (u, v) centroid in its pixels; NaN, NaN when smaller than min_area_px."""
    ys, xs = np.nonzero(mask)
    if len(xs) < max(1, min_area_px):
        return float("nan"), float("nan")
    return float(xs.mean()), float(ys.mean())


def split_half_spread(views: list[View], grid_ns: np.ndarray, kinematic: np.ndarray, lag_ms: float,
                      window_ms: float = 200.0, coarse_step_ms: float = 10.0) -> float:
    """How far apart (ms) the lags estimated on the first and the second half of the recording are, each
    searched within window_ms of lag_ms: a direct measure of the estimate's precision (a short or slow
    recording gives halves that disagree). NaN when a half has too few frames."""
    stamps = np.concatenate([np.asarray(t, np.int64) for t, _ in views])
    middle = np.median(stamps)
    halves = []
    for first in (True, False):
        part = []
        for t, o in views:
            t = np.asarray(t, np.int64)
            keep = (t < middle) if first else (t >= middle)
            part.append((t[keep], o[keep]))
        est = estimate_lag(part, grid_ns, kinematic, (lag_ms - window_ms, lag_ms + window_ms), coarse_step_ms,
                           exclusion_ms=window_ms / 2)
        if not np.isfinite(est.r2):
            return float("nan")
        halves.append(est.lag_ms)
    return abs(halves[0] - halves[1])
