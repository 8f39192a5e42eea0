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


def colour_veto(sat: np.ndarray, val: np.ndarray, candidate: np.ndarray, tool: np.ndarray, background: np.ndarray,
                ratio: float, k_open: np.ndarray | None) -> np.ndarray:
    """Per-image colour models of tool and background: (S, V) histograms of the `candidate` pixels
    inside the prior (`tool`) and of the pixels outside the dilated prior (`background`). A
    candidate pixel goes when its colour is more than `ratio` times as frequent in the background
    as in the tool (a white drape, pale tissue, a highlight next to the tool), in patches that an
    opening with `k_open` keeps. All masks (h, w) uint8
    0/255 over the same ROI as the S and V planes sat, val; returns the kept candidate pixels."""
    fg = cv2.bitwise_and(candidate, tool)
    n_fg, n_bg = cv2.countNonZero(fg), cv2.countNonZero(background)
    if n_fg < 50 or n_bg < 50:
        return candidate
    rng = [0, 256, 0, 256]
    h_fg = cv2.calcHist([sat, val], [0, 1], fg, [BINS, BINS], rng) / n_fg
    h_bg = cv2.calcHist([sat, val], [0, 1], background, [BINS, BINS], rng) / n_bg
    # a bin holding a few background pixels (a tool edge's blend) says nothing: only common background colours go
    lut = np.where((h_bg > ratio * h_fg) & (h_bg > MIN_BG_SHARE), 0, 255).astype(np.float32)
    ok = cv2.calcBackProject([sat, val], [0, 1], lut, rng, 1.0)
    veto = cv2.bitwise_and(candidate, cv2.bitwise_not(ok))
    if k_open is not None:  # the blended rim of a tool's edge is not background: only wide patches go
        veto = cv2.morphologyEx(veto, cv2.MORPH_OPEN, k_open)
    if cv2.countNonZero(veto) == 0:
        return candidate
    return cv2.bitwise_and(candidate, cv2.bitwise_not(veto))


def apply_prior(sat: np.ndarray, val: np.ndarray, mask: np.ndarray, prior: np.ndarray, dilate_px: int, max_shift_px: float,
                min_overlap: float, bg_ratio: float, min_area: int, k_open: np.ndarray | None,
                k_close: np.ndarray | None) -> np.ndarray:
    """The colour mask made consistent with the prior. sat, val (H, W): the S and V planes; mask
    (H, W) uint8 0/255 (the colour model's), prior (H, W) bool, the raw rendered silhouette. The prior is moved to the
    colour evidence (`align_prior` within `max_shift_px` at REF_WIDTH px, scaled with the width;
    ring: dilate_px / 2 to 2 dilate_px); the region is the moved prior dilated by `dilate_px` (the
    rest of its error: rotation, scale, the jaws' angle, the alignment's step). Within it the colour
    veto (`bg_ratio`, 0: off) drops background colours; a closing with `k_close` fills the veto's
    pinholes (`k_open`: see colour_veto). Then each blob (outer contour, filled) of the mask:
    - goes when less than `min_overlap` of its part within the region lies inside the moved prior
      (another object) or it has fewer than `min_area` px;
    - is kept whole when at most MERGED_SHARE of it lies outside the region: the colour mask's
      outline is better than the prior's;
    - else it is the tool merged with another object (a second instrument crossing it, a drape):
      it is cut to the region, less the bands of the objects that cross it (`crossing_bands`).
    Returns (H, W) uint8 0/255; empty when the prior is."""
    out = np.zeros_like(mask)
    p8 = prior.astype(np.uint8) * 255
    if cv2.countNonZero(p8) == 0:
        return out
    shift = max_shift_px * mask.shape[1] / REF_WIDTH
    dx, dy = align_prior(mask, p8, shift, (0.5 * dilate_px, 2.0 * dilate_px))
    p8 = shift_prior(p8, dx, dy)
    reach = CROSSING_REACH * dilate_px
    wide_pad = int(dilate_px + reach) + 16  # the crossing reach, plus a margin
    roi = prior_roi(p8, int(dilate_px / 0.95) + 2)  # cv2's 3x3 distance is up to 5 % short of the Euclidean
    if roi is None:
        return out
    region = np.zeros_like(mask)  # within dilate_px of the moved prior (its distance transform on the ROI only)
    region[roi] = cv2.compare(cv2.distanceTransform(cv2.bitwise_not(p8[roi]), cv2.DIST_L2, 3), float(dilate_px), cv2.CMP_LE)
    near = None  # the distance to the moved prior up to the crossing reach: for the merged blobs only
    cand = mask
    if bg_ratio > 0:  # the background's colours are sampled out to the crossing reach
        cand, wide = mask.copy(), prior_roi(p8, wide_pad)
        m = cv2.bitwise_and(mask[wide], region[wide])
        kept = colour_veto(sat[wide], val[wide], m, p8[wide], cv2.bitwise_not(region[wide]), bg_ratio, k_open)
        if kept is not m and k_close is not None:
            kept = cv2.bitwise_and(cv2.morphologyEx(kept, cv2.MORPH_CLOSE, k_close), m)
        cand[wide] = cv2.bitwise_or(cv2.bitwise_and(mask[wide], cv2.bitwise_not(region[wide])), kept)
    contours, _ = cv2.findContours(cand, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    axis = None  # the prior's direction, for the merged blobs only
    for c in contours:
        if cv2.contourArea(c) < min_area:
            continue
        x, y, w, h = cv2.boundingRect(c)
        box = (slice(y, y + h), slice(x, x + w))
        blob = cv2.drawContours(np.zeros((h, w), np.uint8), [c], -1, 255, thickness=cv2.FILLED, offset=(-x, -y))
        inside = cv2.countNonZero(cv2.bitwise_and(blob, p8[box]))
        # the share inside the prior is of the blob's part within reach: a tool merged with a large
        # object (a drape, a crossing instrument) is mostly outside it
        if inside == 0 or inside < min_overlap * cv2.countNonZero(cv2.bitwise_and(blob, region[box])):
            continue
        outside = cv2.bitwise_and(blob, cv2.bitwise_not(region[box]))
        if cv2.countNonZero(outside) > MERGED_SHARE * cv2.countNonZero(blob):
            axis = _principal_axis(cv2.moments(p8, binaryImage=True))[0] if axis is None else axis
            near = _distance_within(p8, wide_pad) if near is None else near
            blob = cv2.bitwise_and(blob, region[box])
            blob = cv2.bitwise_and(blob, cv2.bitwise_not(crossing_bands(outside, near[box], reach, axis, min_area)))
            blob = _pieces_on(blob, p8[box], max(1, min_area // 4))
        out[box] = cv2.bitwise_or(out[box], blob)
    return out


#: a blob with more than this share of its area farther than dilate_px from the moved prior is the
#: tool merged with another object
MERGED_SHARE = 0.2
#: an object leaving such a blob at more than this angle (degrees) to the prior's axis crosses the
#: tool (at less it is the tool's own shaft beyond the region)
CROSSING_ANGLE_DEG = 20.0
#: the crossing object's band is measured on its pixels up to this many dilate_px beyond the region
CROSSING_REACH = 2.0
#: an outside piece is a straight crossing object only when its length is at least this many times
#: its width (the square root of the ratio of its second central moments' eigenvalues)
MIN_ELONGATION = 1.6


def _principal_axis(moments: dict) -> tuple[np.ndarray, float]:
    """((2,) unit direction of the largest spread, length / width) of a filled contour or a binary
    mask, from its central moments (cv2.moments)."""
    cov = np.array([[moments["mu20"], moments["mu11"]], [moments["mu11"], moments["mu02"]]]) / max(moments["m00"], 1e-9)
    values, vectors = np.linalg.eigh(cov + 1e-9 * np.eye(2))
    return vectors[:, 1], float(np.sqrt(max(values[1], 0.0) / max(values[0], 1e-9)))


def crossing_bands(outside: np.ndarray, near: np.ndarray, reach: float, axis: np.ndarray, min_area: int) -> np.ndarray:
    """The bands of the objects that cross the tool, (h, w) uint8 0/255 over a blob's box.

    outside: (h, w) the blob's pixels beyond the region; near: (h, w) their distance to the moved
    prior; axis: (2,) the prior's direction. Each piece of `outside` of `min_area` px or more,
    elongated (MIN_ELONGATION), whose direction lies more than CROSSING_ANGLE_DEG off the axis is a
    straight object passing by: its band runs along that direction through the mean of its pixels within
    `reach` of the region, as wide as those pixels reach from that line (95th percentile, + 2 px).
    A second instrument's shaft in front of the tool is such a band; so is a retractor."""
    bands = np.zeros_like(outside)
    contours, _ = cv2.findContours(outside, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cos_max = np.cos(np.radians(CROSSING_ANGLE_DEG))
    h, w = outside.shape
    for c in contours:
        moments = cv2.moments(c)
        if moments["m00"] < min_area:
            continue
        d, elongation = _principal_axis(moments)
        if elongation < MIN_ELONGATION or abs(float(d @ axis)) > cos_max:
            continue  # a compact blob has no direction to extend; the tool's own shaft runs along the axis
        x, y, bw, bh = cv2.boundingRect(c)
        piece = cv2.drawContours(np.zeros((bh, bw), np.uint8), [c], -1, 255, thickness=cv2.FILLED, offset=(-x, -y))
        close = cv2.findNonZero(cv2.bitwise_and(piece, cv2.compare(near[y:y + bh, x:x + bw], float(reach), cv2.CMP_LE)))
        if close is None or len(close) < 20:
            continue
        pts = close.reshape(-1, 2).astype(np.float64) + (x, y)
        centre = pts.mean(axis=0)
        half = float(np.percentile(np.abs((pts[:, 0] - centre[0]) * d[1] - (pts[:, 1] - centre[1]) * d[0]), 95)) + 2.0
        span = float(h + w)
        a, b = np.round(centre - span * d).astype(int), np.round(centre + span * d).astype(int)
        cv2.line(bands, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 255, thickness=max(1, int(round(2 * half))))
    return bands


def _distance_within(prior: np.ndarray, pad: int) -> np.ndarray:
    """(H, W) float32: each pixel's distance (px) to the (H, W) uint8 prior, within `pad` px of its
    box; inf beyond (the prior is not empty)."""
    roi = prior_roi(prior, pad)
    near = np.full(prior.shape, np.inf, np.float32)
    near[roi] = cv2.distanceTransform(cv2.bitwise_not(prior[roi]), cv2.DIST_L2, 3)
    return near


def _pieces_on(mask: np.ndarray, prior: np.ndarray, min_area: int) -> np.ndarray:
    """The pieces (outer contours) of a (h, w) uint8 mask that touch the prior and have at least `min_area` px."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros_like(mask)
    for c in contours:
        piece = cv2.drawContours(np.zeros_like(mask), [c], -1, 255, thickness=cv2.FILLED)
        piece = cv2.bitwise_and(piece, mask)
        if cv2.countNonZero(piece) >= min_area and cv2.countNonZero(cv2.bitwise_and(piece, prior)) > 0:
            out = cv2.bitwise_or(out, piece)
    return out
