"""The kinematic prior of segmentation: where the tool should be, as a mask, used to keep what the
colour model found there and to drop what it found elsewhere.

The caller renders the prior (the observed joints through the rectified camera: the tool's
silhouette, occluders ignored) and passes it as a (H, W) uint8 mask; these functions never render.
Its error is the hand-eye error in pixels: the tool lies within `dilate_px` of it.
"""

from __future__ import annotations

import cv2
import numpy as np

from dvrkds.errors import InputError

#: (S, V) histogram bins of the per-image colour models of tool and background
BINS = 16
#: share of the background's pixels below which an (S, V) bin is not a background colour
MIN_BG_SHARE = 0.005


def check_prior(prior: np.ndarray, image: np.ndarray) -> np.ndarray:
    """The prior as a (H, W) bool array; InputError when it is not a mask of the image's size."""
    p = np.asarray(prior)
    if p.shape != image.shape[:2]:
        raise InputError(f"segment prior: a {image.shape[1]}x{image.shape[0]} mask is needed, got shape {p.shape}; "
                         "render the prior in the rectified image's pixels")
    return p > 0


def prior_roi(prior: np.ndarray, pad: int) -> tuple[slice, slice] | None:
    """(rows, cols) slices of the prior's bounding box grown by `pad` px (clipped); None when empty."""
    pts = cv2.findNonZero(prior)
    if pts is None:
        return None
    x, y, w, h = cv2.boundingRect(pts)
    H, W = prior.shape
    return slice(max(0, y - pad), min(H, y + h + pad)), slice(max(0, x - pad), min(W, x + w + pad))


def colour_veto(hsv: np.ndarray, candidate: np.ndarray, tool: np.ndarray, background: np.ndarray,
                ratio: float, k_open: np.ndarray | None) -> np.ndarray:
    """Per-image colour models of tool and background: (S, V) histograms of the `candidate` pixels
    inside the prior (`tool`) and of the pixels outside the dilated prior (`background`). A
    candidate pixel goes when its colour is more than `ratio` times as frequent in the background
    as in the tool (a white drape, pale tissue, a highlight next to the tool), in patches that an
    opening with `k_open` keeps. All masks (h, w) uint8
    0/255 over the same ROI as hsv; returns the kept candidate pixels."""
    fg = cv2.bitwise_and(candidate, tool)
    n_fg, n_bg = cv2.countNonZero(fg), cv2.countNonZero(background)
    if n_fg < 50 or n_bg < 50:
        return candidate
    rng = [0, 256, 0, 256]
    h_fg = cv2.calcHist([hsv], [1, 2], fg, [BINS, BINS], rng) / n_fg
    h_bg = cv2.calcHist([hsv], [1, 2], background, [BINS, BINS], rng) / n_bg
    # a bin holding a few background pixels (a tool edge's blend) says nothing: only common background colours go
    lut = np.where((h_bg > ratio * h_fg) & (h_bg > MIN_BG_SHARE), 0, 255).astype(np.float32)
    ok = cv2.calcBackProject([hsv], [1, 2], lut, rng, 1.0)
    veto = cv2.bitwise_and(candidate, cv2.bitwise_not(ok))
    if k_open is not None:  # the blended rim of a tool's edge is not background: only wide patches go
        veto = cv2.morphologyEx(veto, cv2.MORPH_OPEN, k_open)
    if cv2.countNonZero(veto) == 0:
        return candidate
    return cv2.bitwise_and(candidate, cv2.bitwise_not(veto))


def apply_prior(hsv: np.ndarray, mask: np.ndarray, prior: np.ndarray, dilate_px: int, min_overlap: float,
                bg_ratio: float, min_area: int, k_open: np.ndarray | None, k_close: np.ndarray | None) -> np.ndarray:
    """The colour mask made consistent with the prior. hsv (H, W, 3), mask (H, W) uint8 0/255 (the
    colour model's), prior (H, W) bool. Within the prior dilated by `dilate_px` (pixels farther from
    the prior are not tool), the colour veto (`bg_ratio`, 0: off) drops background colours, then
    the blobs (outer contours) that have less than `min_overlap` of their area inside the prior
    itself (another instrument passing by), or fewer than `min_area` px, go; a closing with
    `k_close` fills the veto's pinholes (`k_open`: see colour_veto). Returns (H, W) uint8 0/255; empty when the prior is."""
    out = np.zeros_like(mask)
    p8 = prior.astype(np.uint8) * 255
    roi = prior_roi(p8, 2 * dilate_px + 16)
    if roi is None:
        return out
    pr, m, hs = p8[roi], mask[roi], hsv[roi]
    near = cv2.distanceTransform(cv2.bitwise_not(pr), cv2.DIST_L2, 3)
    region = cv2.compare(near, float(dilate_px), cv2.CMP_LE)
    cand = cv2.bitwise_and(m, region)
    if bg_ratio > 0:
        kept = colour_veto(hs, cand, pr, cv2.bitwise_not(region), bg_ratio, k_open)
        changed, cand = kept is not cand, kept
        if changed and k_close is not None:
            cand = cv2.bitwise_and(cv2.morphologyEx(cand, cv2.MORPH_CLOSE, k_close), m)
    contours, _ = cv2.findContours(cand, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    drop = [c for c in contours if cv2.contourArea(c) < min_area or not _inside(c, cand, pr, min_overlap)]
    if drop:
        cv2.drawContours(cand, drop, -1, 0, thickness=cv2.FILLED)
    out[roi] = cand
    return out


def _inside(contour: np.ndarray, mask: np.ndarray, prior: np.ndarray, min_overlap: float) -> bool:
    """Whether the blob of `mask` within `contour` lies at least `min_overlap` (and some) inside `prior`."""
    x, y, w, h = cv2.boundingRect(contour)
    blob = np.zeros((h, w), np.uint8)
    cv2.drawContours(blob, [contour], -1, 255, thickness=cv2.FILLED, offset=(-x, -y))
    blob = cv2.bitwise_and(blob, mask[y:y + h, x:x + w])
    inside = cv2.countNonZero(cv2.bitwise_and(blob, prior[y:y + h, x:x + w]))
    return inside > 0 and inside >= min_overlap * cv2.countNonZero(blob)
