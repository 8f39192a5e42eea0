"""The colour model of the hsv back-end: pure functions on the saturation and value planes (s, v:
(H, W) uint8, OpenCV's HSV) of rectified images; the hue is never needed.

The instrument is grey (dark shaft, light metal), low in saturation. On real frames the
low-saturation pixels also hold things that are not the tool: specular highlights and pale tissue,
suture thread, and, on a bench, a white or grey drape that fills most of the image. Each function
below removes one of them; `dvrkds.vision.segmentation.HsvSegmenter` chains them.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

#: width (px) of the image border band that tells a grey background (the tool crosses it only where it enters)
BORDER_PX = 4


def disk(size: int) -> np.ndarray | None:
    """Elliptic structuring element of `size` px (None when size <= 1: no morphology)."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)) if size > 1 else None


def saturation_mask(s: np.ndarray, v: np.ndarray, sat_min: int, sat_max: int) -> tuple[np.ndarray, int]:
    """(H, W) S and V planes -> ((H, W) uint8 0/255, threshold): pixels whose saturation is at most
    a per-image threshold.

    The threshold is Otsu's on the saturation histogram (tool vs background), clamped to
    [sat_min, sat_max] (fixed when they are equal): drape and tissue are strongly saturated (a high
    threshold keeps the tool's blurred edge), a pegboard much less (a high one would take the board).
    V >= 1 leaves out the black rectification border.
    """
    thr = sat_min
    if sat_max > sat_min:
        otsu, _ = cv2.threshold(s, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        thr = int(np.clip(otsu, sat_min, sat_max))
    lit = cv2.compare(v, 0, cv2.CMP_GT)
    mask = cv2.bitwise_and(cv2.compare(s, thr, cv2.CMP_LE), lit)
    if thr > sat_min and cv2.countNonZero(mask) > 0.5 * mask.size:
        # Otsu split the saturated occluders (rings, pegs) from a moderately saturated background
        # and took the background for the tool: split the low-saturation class again.
        low = s[mask > 0]
        otsu2, _ = cv2.threshold(low.reshape(1, -1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        thr = int(np.clip(otsu2, sat_min, thr - 1))
        mask = cv2.bitwise_and(cv2.compare(s, thr, cv2.CMP_LE), lit)
    return mask, thr


def chroma_cap(s: np.ndarray, v: np.ndarray, mask: np.ndarray, chroma_max: float) -> np.ndarray:
    """The (H, W) uint8 mask less its pixels of chroma (max - min of B, G, R = S * V / 255) above
    `chroma_max` (0: off). Saturation alone takes pale tissue (S 35-45 at V 220: chroma 30-40)
    with the tool, whose pixels stay below chroma 13 (a dark shaft's noisy saturation included);
    the blended rim that this cuts off is grown back by `refine_edges`."""
    if chroma_max <= 0:
        return mask
    sv = cv2.multiply(s, v, dtype=cv2.CV_16U)  # 255 x chroma, exact in integers
    return cv2.bitwise_and(mask, cv2.compare(sv, float(math.floor(chroma_max * 255.0 + 1e-9)), cv2.CMP_LE))


def border_fraction(v: np.ndarray, mask: np.ndarray) -> float:
    """Share of the lit pixels (V >= 1) of the image's border band that the mask holds."""
    b = BORDER_PX
    bands = [(mask[:b], v[:b]), (mask[-b:], v[-b:]), (mask[b:-b, :b], v[b:-b, :b]), (mask[b:-b, -b:], v[b:-b, -b:])]
    lit = sum(cv2.countNonZero(v) for _, v in bands)
    return sum(cv2.countNonZero(m) for m, _ in bands) / max(lit, 1)


def _smooth_background(v: np.ndarray, weight: np.ndarray, contrast: float) -> np.ndarray:
    """Brightness of a grey background, (h, w) float32 from (h, w) float32 brightness and weights
    (0..1, the low-saturation share of each cell): a quadratic surface in x, y (the endoscope's
    light falloff) fitted to the weighted cells, refitted twice without the cells that differ by more
    than `contrast` (the tool), then a local mean of the background cells (drape folds)."""
    h, w = v.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    xx, yy = xx / max(w, 1) - 0.5, yy / max(h, 1) - 0.5
    A = np.stack([np.ones_like(xx), xx, yy, xx * xx, xx * yy, yy * yy], axis=-1).reshape(-1, 6)
    b, wt = v.reshape(-1), weight.reshape(-1).copy()
    fit = np.full_like(b, float(np.average(b, weights=wt)) if wt.sum() > 0 else 128.0)
    for _ in range(3):
        if wt.sum() < 12:
            break
        Aw = A * wt[:, None]  # weighted normal equations (6 x 6): cheaper than a least-squares solver
        coef = np.linalg.solve(Aw.T @ A + 1e-6 * np.eye(6, dtype=np.float32), Aw.T @ b)
        fit = np.maximum(A @ coef, 1.0)
        wt = weight.reshape(-1) * (np.abs(b - fit) <= contrast * fit)
    fit, wt = fit.reshape(h, w).astype(np.float32), wt.reshape(h, w).astype(np.float32)
    den = cv2.blur(wt, (9, 9))
    local = cv2.blur(v * wt, (9, 9)) / np.maximum(den, 1e-3)
    return np.where(den > 0.3, local, fit)


def radial_median(v: np.ndarray) -> np.ndarray:
    """(h, w) float32 -> (h, w) float32: each pixel gets the median of its ring (1 px wide) about
    the image centre. An endoscope's vignette and field stop darken the image with the distance
    from the centre, and the tool covers a small share of each ring, so this is the background's
    brightness at that distance."""
    h, w = v.shape
    r = _ring_index(h, w)
    values = v.ravel()
    order = np.lexsort((values, r))  # by ring, then by brightness within the ring
    counts = np.bincount(r)
    starts = np.cumsum(counts) - counts
    sorted_values = values[order]
    lower, upper = sorted_values[starts + (counts - 1) // 2], sorted_values[starts + counts // 2]
    profile = np.where(counts > 0, 0.5 * (lower + upper), 0.0).astype(np.float32)
    return profile[r].reshape(h, w)


@functools.lru_cache(maxsize=8)
def _ring_index(h: int, w: int) -> np.ndarray:
    """(h * w,) int64, read-only: each pixel's distance from the image centre, rounded down."""
    yy, xx = np.mgrid[0:h, 0:w]
    r = np.hypot(xx - (w - 1) / 2.0, yy - (h - 1) / 2.0).astype(np.int64).ravel()
    r.setflags(write=False)
    return r


def _small_v(v: np.ndarray) -> np.ndarray:
    H, W = v.shape
    return cv2.resize(v, (max(1, W // 8), max(1, H // 8)), interpolation=cv2.INTER_AREA).astype(np.float32)


def unlit_periphery(v: np.ndarray, ratio: float) -> np.ndarray | None:
    """(H, W) uint8 0/255: where the endoscope's vignette leaves the image dark (its rings'
    median brightness, `radial_median` at 1/8 resolution, below `ratio` x the central quarter's);
    None when nothing is (or ratio <= 0). The dark, unsaturated corners pass the saturation test."""
    if ratio <= 0:
        return None
    small = _small_v(v)
    h, w = small.shape
    central = _ring_index(h, w).reshape(h, w) <= 0.25 * min(h, w)
    dark = radial_median(small) < ratio * float(np.median(small[central]))
    if not dark.any():
        return None
    return cv2.resize(dark.astype(np.uint8) * 255, (v.shape[1], v.shape[0]), interpolation=cv2.INTER_NEAREST)


#: grey levels below which a brightness difference from a grey background is sensor and JPEG noise
#: (in a dark vignetted corner 12 % of the brightness is a few levels)
GREY_NOISE = 12.0
#: a hole of the tool's mask over a grey background is filled up to this share of the image
MAX_HOLE_SHARE = 0.02


def fill_holes(mask: np.ndarray, close_px: int) -> np.ndarray:
    """(H, W) uint8 0/255: a closing with a `close_px` disk, then the holes (regions not reaching
    the image border, smaller than MAX_HOLE_SHARE of it) filled. Over a white drape the light metal
    matches the background and only its outline differs from it."""
    k = disk(close_px)
    if k is None:
        return mask
    m = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    contours, hierarchy = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return m
    limit = MAX_HOLE_SHARE * m.size
    holes = [c for c, (_, _, _, parent) in zip(contours, hierarchy[0]) if parent >= 0 and cv2.contourArea(c) < limit]
    return cv2.drawContours(m, holes, -1, 255, thickness=cv2.FILLED) if holes else m


def grey_background(s: np.ndarray, v: np.ndarray, mask: np.ndarray, border: float, contrast: float, sat: int,
                    fill_px: int = 0) -> np.ndarray:
    """Separate the tool from a white or grey background that the saturation mask took with it.

    When the mask holds more than `border` of the image's border band, the background itself is
    unsaturated. The tool is then what differs in brightness from the background around it by more
    than `contrast` (relative; the background's brightness: `_smooth_background` at 1/8
    resolution) and is grey: chroma (max - min of B, G, R) at most `sat` / 255 of max(V, 96), the
    saturation test with a floor under V, since a dark grey's saturation is mostly sensor noise.
    Where the rings' median (`radial_median`: the vignette) is darker than that and nearer the
    1/8-resolution cell's own brightness, it is the background. Differences below GREY_NOISE levels
    are noise. Last the holes the light metal leaves are filled (`fill_holes` with `fill_px`, 0: off).
    (H, W) uint8 in and out; the mask unchanged when the background is saturated or border <= 0.
    """
    if border <= 0 or border_fraction(v, mask) <= border:
        return mask
    H, W = mask.shape
    small = _small_v(v)
    low = cv2.resize(mask, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_AREA).astype(np.float32) * (1.0 / 255.0)
    bg = _smooth_background(small, low, contrast)
    ring = radial_median(small)
    # the field stop's falloff is steeper than a quadratic: where the rings' brightness is darker
    # and nearer the cell's own, it is the background's
    bg = np.where((ring < bg) & (np.abs(small - ring) < np.abs(small - bg)), ring, bg)
    bgf = cv2.resize(bg, (W, H), interpolation=cv2.INTER_LINEAR)
    vf = v.astype(np.float32)
    differs = cv2.compare(cv2.absdiff(vf, bgf), np.maximum(bgf * contrast, GREY_NOISE), cv2.CMP_GT)
    chroma = cv2.multiply(s, v, dtype=cv2.CV_32F, scale=1.0 / 255.0)
    grey = cv2.compare(chroma, np.maximum(vf, 96.0) * (sat / 255.0), cv2.CMP_LE)
    lit = cv2.compare(v, 0, cv2.CMP_GT)
    return fill_holes(cv2.bitwise_and(cv2.bitwise_and(differs, grey), lit), fill_px)


def filter_components(mask: np.ndarray, s: np.ndarray, v: np.ndarray, min_area: int, min_width: int, specular_v: int,
                      chroma_max: float, unlit: np.ndarray | None = None) -> np.ndarray:
    """Drop the blobs (outer contours, filled: cheaper than labelling every pixel) of a (H, W) uint8
    mask that are not tool: smaller than `min_area` px; nowhere `min_width` px wide (suture
    thread, a thin wire: the centres of the `min_width` disks that fit inside cover less than
    min_width**2 px); mostly specular (half their pixels at V >= `specular_v`: highlights on wet
    tissue, not the grey metal); or tinted (mean chroma, max - min of B, G, R, above `chroma_max`:
    pale tissue); or half in the `unlit` (H, W) zone (`unlit_periphery`: the vignette's dark corners,
    None: off). A criterion at 0 is off. Returns the mask, the dropped blobs cleared in place."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    drop = [c for c in contours if cv2.contourArea(c) < min_area]
    if min_width > 1 or specular_v > 0 or chroma_max > 0 or unlit is not None:
        k = disk(min_width) if min_width > 1 else None
        for c in contours:
            if cv2.contourArea(c) >= min_area and not _looks_like_tool(c, mask, s, v, k, min_width, specular_v, chroma_max,
                                                                        unlit):
                drop.append(c)
    if drop:
        cv2.drawContours(mask, drop, -1, 0, thickness=cv2.FILLED)
    return mask


def _looks_like_tool(contour: np.ndarray, mask: np.ndarray, s: np.ndarray, v: np.ndarray, k_width: np.ndarray | None, min_width: int,
                     specular_v: int, chroma_max: float, unlit: np.ndarray | None) -> bool:
    """filter_components' shape and colour tests on one blob, computed on its bounding box."""
    x, y, w, h = cv2.boundingRect(contour)
    blob = np.zeros((h, w), np.uint8)
    cv2.drawContours(blob, [contour], -1, 255, thickness=cv2.FILLED, offset=(-x, -y))
    blob = cv2.bitwise_and(blob, mask[y:y + h, x:x + w])  # without its holes
    n = cv2.countNonZero(blob)
    if unlit is not None and cv2.countNonZero(cv2.bitwise_and(blob, unlit[y:y + h, x:x + w])) >= 0.5 * n:
        return False
    if k_width is not None:
        core = cv2.erode(blob, k_width, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        if cv2.countNonZero(core) < min_width * min_width:
            return False
    bs, bv = s[y:y + h, x:x + w], v[y:y + h, x:x + w]
    if specular_v > 0 and cv2.countNonZero(cv2.bitwise_and(cv2.compare(bv, specular_v, cv2.CMP_GE), blob)) >= 0.5 * n:
        return False
    if chroma_max > 0:
        chroma = cv2.multiply(bs, bv, dtype=cv2.CV_32F, scale=1.0 / 255.0)
        if cv2.mean(chroma, mask=blob)[0] > chroma_max:
            return False
    return True


#: margin (px, a multiple of 4) kept around the mask when refining its edges: the band grown
#: (edge_px / 2) plus the local background window (9 cells of 4 px) plus the upsampling's cell
ROI_MARGIN = 64


def refine_edges(s: np.ndarray, v: np.ndarray, mask: np.ndarray, edge_chroma: float, k_edge: np.ndarray) -> np.ndarray:
    """Grow the mask to the 50 % chroma edge. Saturation is biased at a dark tool's edge (a blend of
    a dark grey and a bright colour is nearly as saturated as the colour), so the mask is 1-1.5 px
    too narrow; chroma (max - min of B, G, R) blends linearly, so the mask grows, within the kernel
    `k_edge`, into pixels whose chroma is below `edge_chroma` x the local background's (mean chroma
    of the non-tool pixels around, at 1/4 resolution). Computed on the mask's bounding box plus
    ROI_MARGIN (aligned to the 1/4-resolution grid): only the band next to the mask can change."""
    H, W = mask.shape
    pts = cv2.findNonZero(mask)
    if pts is None:
        return mask
    x, y, w, h = cv2.boundingRect(pts)
    m = ROI_MARGIN
    x0, y0 = max(0, (x - m) // 4 * 4), max(0, (y - m) // 4 * 4)
    x1, y1 = min(W, -(-(x + w + m) // 4) * 4), min(H, -(-(y + h + m) // 4) * 4)
    if (x1 - x0) * (y1 - y0) >= 0.8 * W * H:
        return _refine_edges_full(s, v, mask, edge_chroma, k_edge)
    out = mask.copy()
    out[y0:y1, x0:x1] = _refine_edges_full(s[y0:y1, x0:x1], v[y0:y1, x0:x1], mask[y0:y1, x0:x1], edge_chroma, k_edge)
    return out


def _refine_edges_full(s: np.ndarray, v: np.ndarray, mask: np.ndarray, edge_chroma: float, k_edge: np.ndarray) -> np.ndarray:
    # chroma = max - min of B, G, R = S * V / 255 (one multiply instead of four max/min of B, G, R)
    chroma = cv2.multiply(s, v, scale=1.0 / 255.0)
    H, W = mask.shape
    small = (max(1, W // 4), max(1, H // 4))
    bg = cv2.compare(cv2.resize(mask, small, interpolation=cv2.INTER_AREA), 128, cv2.CMP_LT)
    bgf = bg.astype(np.float32) * (1.0 / 255.0)
    c = cv2.resize(chroma, small, interpolation=cv2.INTER_AREA).astype(np.float32) * bgf
    local = cv2.blur(c, (9, 9)) / np.maximum(cv2.blur(bgf, (9, 9)), 1e-3)
    thr = cv2.resize(local * edge_chroma, (W, H), interpolation=cv2.INTER_LINEAR)
    grow = cv2.compare(chroma.astype(np.float32), thr, cv2.CMP_LT)
    grow = cv2.bitwise_and(grow, cv2.dilate(mask, k_edge))
    return cv2.bitwise_or(mask, grow)
