"""The kinematic prior of segmentation: where the tool should be, as a mask, used to keep what the
colour model found there and to drop what it found elsewhere.

The caller renders the prior (the observed joints through the rectified camera: the tool's
silhouette, occluders ignored) and passes it as a (H, W) uint8 mask; these functions never render.
On a real rig it is off by the hand-eye error: mostly a shift of the silhouette (tens of px), plus
a little rotation and scale. So the prior is first moved to where it best matches the colour mask
(`align_prior`), then the tool lies within `dilate_px` of the moved prior.
"""

from __future__ import annotations

import cv2
import numpy as np

from dvrkds.errors import InputError

#: (S, V) histogram bins of the per-image colour models of tool and background
BINS = 16
#: share of the background's pixels below which an (S, V) bin is not a background colour
MIN_BG_SHARE = 0.005
#: the prior is aligned at 1 / ALIGN_SCALE of the image's resolution
ALIGN_SCALE = 4
#: image width (px) at which `max_shift_px` is given; it scales with the width
REF_WIDTH = 640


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


def align_prior(mask: np.ndarray, prior: np.ndarray, max_shift_px: float, ring_px: tuple[float, float]) -> tuple[int, int]:
    """The shift (dx, dy) px, each within `max_shift_px`, that best matches the prior to the colour
    mask; both (H, W) uint8 0/255. The score of a shift is the share of the moved prior that the
    mask covers minus the share of a ring around it (`ring_px`: from, to px off the prior's edge)
    that the mask covers: the tool fills its silhouette and not the ring, while a blob larger than
    the tool (a drape, the tissue) fills both and scores nothing. Computed at 1 / ALIGN_SCALE
    resolution (so to ALIGN_SCALE px); (0, 0) when the prior is empty."""
    f = ALIGN_SCALE
    H, W = mask.shape
    small = (max(1, W // f), max(1, H // f))
    m = cv2.resize(mask, small, interpolation=cv2.INTER_AREA).astype(np.float32) * (1.0 / 255.0)
    p = cv2.resize(prior, small, interpolation=cv2.INTER_AREA).astype(np.float32) * (1.0 / 255.0)
    dist = cv2.distanceTransform(cv2.compare(p, 0.5, cv2.CMP_LT), cv2.DIST_L2, 3)
    ring = ((dist > ring_px[0] / f) & (dist <= ring_px[1] / f)).astype(np.float32)
    pts = cv2.findNonZero(cv2.compare(p + ring, 0, cv2.CMP_GT))
    if pts is None or p.sum() == 0 or ring.sum() == 0:
        return 0, 0
    x, y, w, h = cv2.boundingRect(pts)
    template = p[y:y + h, x:x + w] / p.sum() - ring[y:y + h, x:x + w] / ring.sum()
    s = max(0, int(round(max_shift_px / f)))
    padded = cv2.copyMakeBorder(m, s, s, s, s, cv2.BORDER_CONSTANT, value=0)[y:y + h + 2 * s, x:x + w + 2 * s]
    _, _, _, (bx, by) = cv2.minMaxLoc(cv2.matchTemplate(padded, template, cv2.TM_CCORR))
    return (bx - s) * f, (by - s) * f


def shift_prior(prior: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """(H, W) uint8 prior moved by (dx, dy) px. Where it cut the image border (the shaft enters the
    view) the border's row or column is repeated into the uncovered band: the shaft goes on there."""
    if dx == 0 and dy == 0:
        return prior
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(prior, M, (prior.shape[1], prior.shape[0]), flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_REPLICATE)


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


def apply_prior(hsv: np.ndarray, mask: np.ndarray, prior: np.ndarray, dilate_px: int, max_shift_px: float,
                min_overlap: float, bg_ratio: float, min_area: int, k_open: np.ndarray | None,
                k_close: np.ndarray | None) -> np.ndarray:
    """The colour mask made consistent with the prior. hsv (H, W, 3), mask (H, W) uint8 0/255 (the
    colour model's), prior (H, W) bool, the raw rendered silhouette. The prior is moved to the
    colour evidence (`align_prior` within `max_shift_px` at REF_WIDTH px, scaled with the width;
    ring: dilate_px / 2 to 2 dilate_px). Within the moved prior dilated by `dilate_px` (the rest
    of its error: rotation, scale, the alignment's step), the colour veto (`bg_ratio`, 0: off)
    drops background colours, then the blobs (outer contours) that have less than `min_overlap`
    of their area inside the moved prior (another instrument passing by), or fewer than
    `min_area` px, go; a closing with `k_close` fills the veto's pinholes (`k_open`: see
    colour_veto). Returns (H, W) uint8 0/255; empty when the prior is."""
    out = np.zeros_like(mask)
    p8 = prior.astype(np.uint8) * 255
    if cv2.countNonZero(p8) == 0:
        return out
    shift = max_shift_px * mask.shape[1] / REF_WIDTH
    dx, dy = align_prior(mask, p8, shift, (0.5 * dilate_px, 2.0 * dilate_px))
    p8 = shift_prior(p8, dx, dy)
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
    keep = [c for c in contours if cv2.contourArea(c) >= min_area and _inside(c, cand, pr, min_overlap)]
    # filled: over a white drape the colour model finds the light metal's outline only
    cand = cv2.drawContours(np.zeros_like(cand), keep, -1, 255, thickness=cv2.FILLED)
    out[roi] = cv2.bitwise_and(cand, region)
    return out


def _inside(contour: np.ndarray, mask: np.ndarray, prior: np.ndarray, min_overlap: float) -> bool:
    """Whether the blob of `mask` within `contour` lies at least `min_overlap` (and some) inside `prior`."""
    x, y, w, h = cv2.boundingRect(contour)
    blob = np.zeros((h, w), np.uint8)
    cv2.drawContours(blob, [contour], -1, 255, thickness=cv2.FILLED, offset=(-x, -y))
    blob = cv2.bitwise_and(blob, mask[y:y + h, x:x + w])
    inside = cv2.countNonZero(cv2.bitwise_and(blob, prior[y:y + h, x:x + w]))
    return inside > 0 and inside >= min_overlap * cv2.countNonZero(blob)
