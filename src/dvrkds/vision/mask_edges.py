"""Edges and straight lines of a binary mask: cv2.Canny on the mask's box only, cv2.HoughLines in
chosen angle cells only, where the mask meets the image frame and which lines cross the frame there
(`dvrkds.vision.lines` finds the shaft edges with them)."""

from __future__ import annotations

import math

import cv2
import numpy as np


#: margin (px) kept around the mask's box for Canny: its 3x3 Sobel and non-maximum suppression look
#: one pixel further, so from two px on the edges equal those of the whole image
CANNY_MARGIN = 2


def canny_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1): the mask's bounding box plus CANNY_MARGIN, the whole image when that box
    is most of it; None for an empty mask."""
    x, y, w, h = cv2.boundingRect(mask)  # of the non-zero pixels
    if w == 0:
        return None
    H, W = mask.shape
    m = CANNY_MARGIN
    x0, y0, x1, y1 = max(0, x - m), max(0, y - m), min(W, x + w + m), min(H, y + h + m)
    return (0, 0, W, H) if (x1 - x0) * (y1 - y0) > 0.8 * W * H else (x0, y0, x1, y1)


def canny_near_mask(mask: np.ndarray, low: float, high: float,
                    box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """cv2.Canny of the whole mask, computed on its bounding box (plus CANNY_MARGIN) only: the edges
    of a binary mask lie on its boundary, and the rest of the image is blank. box: `canny_box(mask)`."""
    box = canny_box(mask) if box is None else box
    if box is None:
        return np.zeros_like(mask)
    x0, y0, x1, y1 = box
    if (x1 - x0, y1 - y0) == (mask.shape[1], mask.shape[0]):
        return cv2.Canny(mask, low, high)
    edges = np.zeros_like(mask)
    edges[y0:y1, x0:x1] = cv2.Canny(np.ascontiguousarray(mask[y0:y1, x0:x1]), low, high)
    return edges


def hough_lines(edges: np.ndarray, threshold: int, cells: np.ndarray | None) -> np.ndarray | None:
    """cv2.HoughLines (1 px, 1 degree cells) as (L, 2) (rho, theta), most votes first; with `cells`
    ((180,) bool, `ExpectedEdges.hough_cells`) voting in those angle cells only (one call per run of
    them), which costs in proportion to their number. A run's end cells are left out (but cells 0
    and 179, the transform's own ends): their neighbour outside the run has no votes, so any cell
    there would pass as a local maximum. None when no line has `threshold` votes."""
    step = math.pi / 180
    if cells is None or cells.all():
        found = cv2.HoughLines(edges, 1, step, threshold)
        return None if found is None else found[:, 0, :].astype(np.float64)
    k = np.flatnonzero(np.diff(np.concatenate(([0], cells.astype(np.int8), [0]))))
    parts = []
    for k0, k1 in zip(k[::2], k[1::2] - 1):  # each run of cells k0..k1
        got = cv2.HoughLinesWithAccumulator(edges, 1, step, threshold, min_theta=k0 * step, max_theta=k1 * step)
        if got is None:
            continue
        got = got.reshape(-1, 3).astype(np.float64)
        cell = np.round(got[:, 1] / step).astype(int)
        parts.append(got[((cell != k0) | (k0 == 0)) & ((cell != k1) | (k1 == 179))])
    lines = np.concatenate(parts) if parts else np.zeros((0, 3))
    if len(lines) == 0:
        return None
    # HoughLines' order: votes, then the lower angle cell, then the lower rho
    return lines[np.lexsort((lines[:, 0], lines[:, 1], -lines[:, 2])), :2]


def border_pixels(mask: np.ndarray, band: int = 1) -> np.ndarray:
    """(N, 2) x, y of the mask's pixels on the image frame (where the shaft leaves the image): the
    top row, the bottom row, the left column, the right column, each in increasing coordinate; with
    band > 1, the places on the frame that the mask reaches within `band` px of it (a vignette may
    leave the shaft's last px before the frame unsegmented)."""
    H, W = mask.shape
    b = max(1, min(int(band), H // 2, W // 2))
    out = []
    for edge, fixed, horizontal in ((mask[:b].any(axis=0), 0, True), (mask[H - b:].any(axis=0), H - 1, True),
                                    (mask[:, :b].any(axis=1), 0, False), (mask[:, W - b:].any(axis=1), W - 1, False)):
        at = np.flatnonzero(edge)
        other = np.full(len(at), fixed)
        out.append(np.stack((at, other) if horizontal else (other, at), axis=1))
    return np.concatenate(out).astype(np.float64)


def meets_exits(theta: np.ndarray, rho: np.ndarray, W: int, H: int, exits: np.ndarray, tol: float) -> np.ndarray:
    """(L,) whether each line crosses the image frame within tol px of a mask pixel on the frame."""
    c, s = np.cos(theta), np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = [(rho - y * s) / c for y in (0.0, H - 1.0)]
        ys = [(rho - x * c) / s for x in (0.0, W - 1.0)]
    hits = [(xs[0], np.zeros_like(rho)), (xs[1], np.full_like(rho, H - 1.0)),
            (np.zeros_like(rho), ys[0]), (np.full_like(rho, W - 1.0), ys[1])]
    ok = np.zeros(len(rho), bool)
    for hx, hy in hits:
        inside = np.isfinite(hx) & np.isfinite(hy) & (hx >= -tol) & (hx <= W - 1 + tol) & (hy >= -tol) & (hy <= H - 1 + tol)
        if inside.any():
            d = np.abs(exits[None, :, 0] - hx[inside, None]) + np.abs(exits[None, :, 1] - hy[inside, None])
            ok[np.flatnonzero(inside)[d.min(axis=1) <= tol]] = True
    return ok
