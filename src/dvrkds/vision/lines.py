"""Shaft edge lines from a binary tool mask: Canny + Hough (OpenCV), then the two shaft edges.

`shaft_lines(mask)` -> `ShaftLines(lines (2, 2) as (theta, rho), valid)`.

Convention: OpenCV's HoughLines: x cos(theta) + y sin(theta) = rho, theta in [0, pi), rectified
pixels (same as `dvrkds.tool.line_from_points`). The two edges are returned in increasing rho.

How the shaft is told from the rest of the instrument: the clevis and the jaws have straight
edges too, nearly parallel to the shaft, and are often longer in the image than the visible
shaft. The shaft, though, always runs out of the image (it is 40 cm long). So:

1. Canny on the mask, cv2.HoughLines (1 px, 1 degree cells) for candidates; a candidate must cross
   the image frame where the mask touches it.
2. For each, the contiguous run of edge pixels along it that starts at the image border, cut where
   the edge steps off its line (the shaft end, where the clevis begins; `_grow_fit`), refined by
   least squares (cv2.fitLine), which removes the Hough quantisation. The longest run is edge 1.
3. Edge 2: the nearly parallel candidate on the other side of the mask (the mask filled between),
   fitted to the edge pixels along the same stretch of shaft as edge 1 (so a partly occluded edge
   still counts), the one with most such pixels.
4. A strict step tolerance first; if no pair is found, a looser one (ragged segmented edges).
5. If still none, the close-up pass: edges converging by up to 16 degrees (a shaft close to the
   camera; 8 before), each with at least 100 edge pixels, since the angle between short edges is
   too uncertain to tell perspective from a wrong pair.
6. If still none, all of the above once more on the mask smoothed (a Gaussian, thresholded at
   half): a blurred tool's ragged edge breaks its run from the border into pieces.
Frames without two such edges are reported not valid (lines NaN).

Pixel thresholds are given for a 640x480 image and scaled by the mask's diagonal / 800 (lengths and
separations one for one; tolerances of pixel noise never below their 640x480 value), so the same
call works on SD and HD masks.

With `expected`, the two edges projected from the kinematics (`dvrkds.tool.shaft_lines`), the
edges may converge by the expected edges' angle plus a margin (instead of the bounds of 3 and 5), and
each found edge must lie near its own expected one, on the same side (the hand-eye error's reach).
The Hough transform then votes only in the angle cells such edges can have (a sixth of them or so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dvrkds.vision.line_prior import (PRIOR_OFFSET_WIDTHS, ExpectedEdges, line_offset, project_point, rescale_lines, same_branch,
                                      separation)
from dvrkds.vision.mask_edges import border_pixels, canny_box, canny_near_mask, hough_lines, meets_exits
from dvrkds.vision.scale import reduced_mask, reduction


@dataclass(frozen=True)
class ShaftLines:
    lines: np.ndarray  # (2, 2) float64 (theta, rho); NaN when not valid
    valid: bool
    run_px: tuple[int, int] = (0, 0)  # supporting edge pixels of each line


INVALID = ShaftLines(np.full((2, 2), np.nan), False)

#: the image diagonal (px) the pixel thresholds are given for (640x480)
REFERENCE_DIAGONAL = 800.0


@dataclass(frozen=True)
class _Px:
    """The pixel thresholds at one mask's size (see the module docstring)."""

    length: float  # scale of lengths: diagonal / REFERENCE_DIAGONAL
    noise: float  # scale of pixel-noise tolerances: max(1, length)
    min_run: int
    min_separation: float

    @classmethod
    def of(cls, shape: tuple[int, ...], min_run_px: int, min_separation_px: float) -> "_Px":
        s = math.hypot(shape[0], shape[1]) / REFERENCE_DIAGONAL
        return cls(s, max(1.0, s), max(2, int(round(min_run_px * s))), min_separation_px * s)


def _runs_from_border(pts: np.ndarray, dist: np.ndarray, theta: np.ndarray, on_border: np.ndarray, max_dist: float,
                      gap: float) -> list[np.ndarray | None]:
    """Per candidate line c (column c of dist (N, C), the N edge points' distances to the lines;
    theta (C,)): its edge points within `max_dist`, the contiguous run of them (no step along the line
    over `gap`) that reaches the image border (`on_border` (N,): per point, whether it lies on it),
    ordered from the border inwards; the longest such run, the first along the line of equals; None
    when there is none. Every line at once: sorted by (line, position along it), ties in point order."""
    runs: list[np.ndarray | None] = [None] * dist.shape[1]
    line, point = np.nonzero((dist < max_dist).T)
    if len(line) == 0:
        return runs
    t = -pts[point, 0] * np.sin(theta)[line] + pts[point, 1] * np.cos(theta)[line]  # position along the line
    order = np.lexsort((t, line))
    line, point, t = line[order], point[order], t[order]
    starts = np.flatnonzero(np.concatenate(([True], (np.diff(t) > gap) | (line[1:] != line[:-1]))))
    ends = np.concatenate((starts[1:], [len(t)])) - 1  # last point of each run
    edge = on_border[point]
    at_start = edge[starts]
    length = np.where(at_start | edge[ends], ends + 1 - starts, 0)
    run_line = line[starts]
    pick = np.lexsort((starts, -length, run_line))  # per line: the longest run first, then the earliest
    best = pick[np.concatenate(([True], run_line[pick][1:] != run_line[pick][:-1]))]
    points_per_line = np.bincount(line, minlength=dist.shape[1])
    for j in best:
        k = int(run_line[j])
        if length[j] == 0 or points_per_line[k] < 2:
            continue
        run = pts[point[starts[j]:ends[j] + 1]]
        runs[k] = run if at_start[j] else run[::-1]  # from the border inwards
    return runs


def _fit(points: np.ndarray) -> tuple[float, float]:
    """Least-squares line through Canny edge pixels of a binary mask, as (theta, rho).

    On a binary step, cv2.Canny marks the pixel on the LOWER-coordinate side of the boundary along
    the gradient's dominant axis (the background pixel of a rising edge, the foreground pixel of a
    falling one), so the pixels sit half a pixel before the true boundary along x (near-vertical
    edges) or y (near-horizontal ones): the fitted line is moved back by that half pixel."""
    vx, vy, x0, y0 = cv2.fitLine(points.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
    theta = math.atan2(float(vx), -float(vy)) % math.pi
    c, s = math.cos(theta), math.sin(theta)
    half = 0.5 * (c if abs(c) >= abs(s) else s)
    return theta, float(x0) * c + float(y0) * s + half


def _grow_fit(run: np.ndarray, min_points: int, step_px: float, look: int,
              trim: float = 0.1) -> tuple[np.ndarray, float, float]:
    """The part of the run (ordered from the image border inwards) that is the straight shaft edge,
    and its line (least squares). The shaft edge ends where the clevis begins, a step of a few px:
    the first prefix whose fitted line the next `look` points leave by more than `step_px` (their
    median; a pixelated straight edge stays within about 0.7 px, a segmented one within 1-1.5 px). All prefixes are fitted at once
    from cumulative sums."""
    m = len(run)
    if m <= min_points + look:
        th, rh = _fit(run)
        return run, th, rh
    x, y = run[:, 0] - run[0, 0], run[:, 1] - run[0, 1]
    n = np.arange(1, m + 1, dtype=np.float64)
    mx, my = np.cumsum(x) / n, np.cumsum(y) / n
    cxx = np.cumsum(x * x) / n - mx * mx
    cyy = np.cumsum(y * y) / n - my * my
    cxy = np.cumsum(x * y) / n - mx * my
    phi = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # direction of each prefix's line
    nx, ny = -np.sin(phi), np.cos(phi)
    off = nx * mx + ny * my
    ks = np.arange(min_points, m - look + 1)  # prefix lengths
    idx = ks[:, None] + np.arange(look)[None, :]  # the next points
    res = np.abs(x[idx] * nx[ks - 1, None] + y[idx] * ny[ks - 1, None] - off[ks - 1, None])
    res.sort(axis=1)  # the row medians (cheaper than np.median on many short rows)
    res = res[:, (look - 1) // 2] if look % 2 else 0.5 * (res[:, look // 2 - 1] + res[:, look // 2])
    bad = np.flatnonzero(res > step_px)
    k = int(ks[bad[0]]) if len(bad) else m
    if len(bad):  # the edge bends into the step over a few px before the detector fires: trim them
        k = max(min_points, k - max(look, int(trim * k)))
    th, rh = _fit(run[:k])
    return run[:k], th, rh


def _candidates(mask: np.ndarray, canny_low: float, canny_high: float, hough_threshold: int, candidates: int, px: _Px,
                border_px: float, exit_band: int, cells: np.ndarray | None = None):
    """Edge pixels, Hough lines and, per distinct border-crossing line, its run from the border;
    border_px: how near the frame a run's end counts as on it; exit_band: how near the frame the mask
    must reach (`border_pixels`); cells: the Hough angle cells to vote in (`hough_lines`)."""
    box = canny_box(mask)
    if box is None:
        return None
    edges = canny_near_mask(mask, canny_low, canny_high, box)
    found = hough_lines(edges, max(1, int(round(hough_threshold * px.length))), cells)
    if found is None:
        return None
    H, W = mask.shape
    exits = border_pixels(mask, exit_band)
    if len(exits) == 0:
        return None  # the shaft always leaves the image; nothing does here
    x0, y0, x1, y1 = box
    nz = cv2.findNonZero(np.ascontiguousarray(edges[y0:y1, x0:x1]))  # every edge pixel lies in the box
    if nz is None:
        return None
    pts = nz.reshape(-1, 2).astype(np.float64) + (x0, y0)  # (x, y) in row-major order, as np.nonzero gives
    found = found[:candidates]
    # distinct lines only (HoughLines returns the same edge from neighbouring cells)
    near = (np.abs(found[:, None, 0] - found[None, :, 0]) < 3.0 * px.length) & (np.abs(found[:, None, 1] - found[None, :, 1]) < 0.03)
    keep: list[int] = []
    for i in range(len(found)):
        if not near[i, keep].any():
            keep.append(i)
    cand = found[keep]
    cand = cand[meets_exits(cand[:, 1], cand[:, 0], W, H, exits, max(12.0 * px.length, float(exit_band)))]
    return pts, found, _BorderRuns(pts, cand, (W, H), px, border_px)


class _BorderRuns:
    """The run from the border of each candidate line (all at once: cheaper than one by one, and
    most are needed) and their fits, kept for the further passes. `bound` is each run's length (0:
    none), which bounds the length of its fit; `order` lists the candidates by it, most first."""

    def __init__(self, pts: np.ndarray, cand: np.ndarray, size: tuple[int, int], px: _Px, border_px: float) -> None:
        self.pts, self.cand, self.size, self.px = pts, cand, size, px
        self._fits: dict[tuple, tuple[np.ndarray, float, float]] = {}
        self._near: dict[tuple, bool] = {}
        self._runs: list[np.ndarray | None] = []
        if len(cand):
            W, H = size
            b = border_px  # within this of the frame: on the border
            on_border = (pts[:, 0] < b) | (pts[:, 1] < b) | (pts[:, 0] > W - 1 - b) | (pts[:, 1] > H - 1 - b)
            dist = np.abs(pts @ np.stack((np.cos(cand[:, 1]), np.sin(cand[:, 1]))) - cand[:, 0])
            self._runs = _runs_from_border(pts, dist, cand[:, 1], on_border, 2.5 * px.noise, 4.0 * px.length)
        self.bound = np.array([0 if r is None else len(r) for r in self._runs], int)
        self.order = [int(k) for k in np.argsort(-self.bound, kind="stable")]

    def run(self, k: int) -> np.ndarray | None:
        return self._runs[k]

    def fit(self, k: int, min_points: int, step: float, look: int) -> tuple[np.ndarray, float, float]:
        """`_grow_fit` of candidate k's run (not None), kept for the prior's further first edges."""
        key = (k, min_points, step, look)
        if key not in self._fits:
            self._fits[key] = _grow_fit(self.run(k), min_points, step, look)
        return self._fits[key]

    def fit_is_near(self, k: int, min_points: int, step: float, look: int, prior: ExpectedEdges) -> bool:
        """Whether `fit(k, ...)` lies near an expected edge of the prior, kept likewise."""
        key = (k, min_points, step, look)
        if key not in self._near:
            run, th, rh = self.fit(*key)
            self._near[key] = any(prior.near(th, rh, run.mean(axis=0)))
        return self._near[key]


def _shaft_lines_once(step_px: float, mask: np.ndarray, pts: np.ndarray, found: np.ndarray, runs: _BorderRuns, px: _Px,
                      max_angle: float, min_support: int, prior: ExpectedEdges | None) -> ShaftLines:
    """One pass of `shaft_lines` with the given step tolerance (px at 640x480), on `_candidates`'
    output; max_angle (rad): how far from parallel the edges may be; min_support: the fewest edge
    pixels each edge needs (px at the mask's size)."""
    min_run, step = px.min_run, step_px * px.noise
    min_points, look = max(4, int(round(16 * px.length))), max(4, int(round(8 * px.length)))
    # edge 1: the longest straight run (the first candidate of equals). _grow_fit never lengthens a
    # run: so candidates are visited by their run's length and the search stops once no rest can
    # beat the best.
    # With a prior, when no second edge pairs with it, the next longest first edge near an expected
    # edge is tried (a close-up's jaws leave the image too, and their edge may be the longest run).
    tried: set[int] = set()
    for _ in range(PRIOR_FIRST_EDGES if prior is not None else 1):
        first_k = _first_edge(runs, min_run, min_points, step, look, prior, tried)
        if first_k is None:
            return INVALID
        first, k = first_k
        tried.add(k)
        if first[0] < min_support:
            return INVALID
        r = _second_edge(first, mask, pts, found, px, max_angle, min_support, prior)
        if r.valid:
            return r
    return INVALID


#: with a prior, how many first edges `_shaft_lines_once` tries
PRIOR_FIRST_EDGES = 3


def _first_edge(runs: "_BorderRuns", min_run: int, min_points: int, step: float, look: int, prior: ExpectedEdges | None,
                skip: set[int]) -> tuple[tuple[int, float, float, np.ndarray], int] | None:
    """((run length, theta, rho, run), candidate index) of the longest straight run from the border
    (the first candidate of equals) less the candidates in `skip`, near an expected edge when a
    prior is given; None when there is none."""
    first, first_k = None, -1
    for k in runs.order:
        if runs.bound[k] < min_run or (first is not None and runs.bound[k] < first[0]):
            break
        if k in skip:
            continue
        if prior is not None and not prior.may_be_near(float(runs.cand[k, 1])):
            continue
        if prior is not None and not runs.fit_is_near(k, min_points, step, look, prior):
            continue
        run, th, rh = runs.fit(k, min_points, step, look)
        if len(run) >= min_run and (first is None or len(run) > first[0] or (len(run) == first[0] and k < first_k)):
            first, first_k = (len(run), th, rh, run), k
    return None if first is None else (first, first_k)


def _second_edge(first: tuple[int, float, float, np.ndarray], mask: np.ndarray, pts: np.ndarray, found: np.ndarray,
                 px: _Px, max_angle: float, min_support: int, prior: ExpectedEdges | None) -> ShaftLines:
    """The shaft lines of a first edge (`_first_edge`) and the best second edge; INVALID when none."""
    n1, t1, r1, run1 = first
    min_run, sep = px.min_run, px.min_separation
    # the other edge: along the same stretch of shaft as the first edge's run (it may be partly
    # hidden, so it need not reach the border itself), nearly parallel, on the other side
    d1 = np.array([-math.sin(t1), math.cos(t1)])
    along = pts @ d1
    t_run = run1 @ d1
    lo, hi = float(t_run.min()), float(t_run.max())
    span = pts[(along >= lo - 2 * px.length) & (along <= hi + 2 * px.length)]
    c1 = run1.mean(axis=0)
    off1 = line_offset(c1, t1, r1)
    cands = [c for c in _distinct_near_parallel(found, t1, max_angle, 3.0 * px.length)
             if abs(line_offset(c1, c[2], c[3]) - off1) >= sep]
    if not cands:
        return INVALID
    need = max(min_run // 2, 0.3 * n1)
    # the first selection of every candidate at once: most have too few edge pixels along the run
    rho0, theta0 = np.array([c[0] for c in cands]), np.array([c[1] for c in cands])
    close0 = np.abs(span[:, :1] * np.cos(theta0) + span[:, 1:] * np.sin(theta0) - rho0) < 2.5 * px.noise
    best = None
    for j in np.flatnonzero(close0.sum(axis=0) >= need):
        sel = span[close0[:, j]]
        th, rh = _fit(sel)
        for dist in (1.5, 1.5):
            d = np.abs(span[:, 0] * math.cos(th) + span[:, 1] * math.sin(th) - rh)
            sel = span[d < dist * px.noise]
            if len(sel) < need:
                sel = None
                break
            th, rh = _fit(sel)
        if sel is None:
            continue
        tb2, rb2 = same_branch(th, rh, t1)
        if abs(tb2 - t1) > max_angle or abs(line_offset(c1, tb2, rb2) - off1) < sep:
            continue
        mid = (c1 + project_point(c1, tb2, rb2)) / 2
        if not _inside(mask, mid):
            continue
        if len(sel) < min_support:
            continue
        if prior is not None and not prior.pair_fits((t1, r1), (th, rh), sel.mean(axis=0)):
            continue
        if best is None or len(sel) > best[0]:
            best = (len(sel), th, rh)
    if best is None:
        return INVALID
    n2, t2, r2 = best
    lines = np.array([[t1, r1], [t2, r2]], dtype=np.float64)
    order = np.argsort(lines[:, 1])
    counts = (n1, n2)
    return ShaftLines(lines[order], True, (counts[order[0]], counts[order[1]]))


def _distinct_near_parallel(found: np.ndarray, t1: float, max_angle: float, rho_tol: float) -> list[tuple[float, ...]]:
    """(rho, theta, theta', rho') of the Hough lines (L, 2) (rho, theta) within max_angle of t1
    (theta', rho': on t1's branch, `same_branch`), in order, less each that lies within rho_tol
    and 0.03 rad of an earlier one kept."""
    rho, theta = found[:, 0], found[:, 1]
    up, down = theta - t1 > math.pi / 2, t1 - theta > math.pi / 2
    tb = np.where(up, theta - math.pi, np.where(down, theta + math.pi, theta))
    rb = np.where(up | down, -rho, rho)
    idx = np.flatnonzero(np.abs(tb - t1) <= max_angle)
    tb, rb = tb[idx], rb[idx]
    near = (np.abs(rb[:, None] - rb[None, :]) < rho_tol) & (np.abs(tb[:, None] - tb[None, :]) < 0.03)
    keep: list[int] = []
    for i in range(len(idx)):
        if not near[i, keep].any():
            keep.append(i)
    return [(float(rho[idx[i]]), float(theta[idx[i]]), float(tb[i]), float(rb[i])) for i in keep]


def _inside(mask: np.ndarray, p: np.ndarray) -> bool:
    x, y = int(round(p[0])), int(round(p[1]))
    return 0 <= x < mask.shape[1] and 0 <= y < mask.shape[0] and mask[y, x] > 0


def shaft_lines(mask: np.ndarray, canny_low: float = 50, canny_high: float = 150, hough_threshold: int = 20,
                min_run_px: int = 20, max_angle_deg: float = 8.0, min_separation_px: float = 6.0,
                candidates: int = 30, step_px: tuple[float, ...] = (1.5, 2.5), closeup_angle_deg: float = 16.0,
                closeup_min_run_px: int = 100, expected: np.ndarray | None = None, prior_margin_deg: float = 4.0,
                prior_angle_deg: float = 10.0, prior_offset_px: float = 100.0, max_width: int = 0) -> ShaftLines:
    """The two shaft edge lines of one (H, W) uint8 0/255 mask (see the module docstring).

    Pixel figures are for a 640x480 image; they scale with the mask's diagonal.

    Args:
        canny_low, canny_high: cv2.Canny thresholds.
        hough_threshold: cv2.HoughLines accumulator threshold (votes; 1 px x 1 deg cells).
        min_run_px: the fewest edge pixels the first edge needs.
        max_angle_deg: how far from parallel the two edges may be (perspective makes them converge).
        min_separation_px: the least distance between the two edges.
        step_px: where a shaft edge is taken to end (px off its line); tried in turn, strict first:
            a strict cut keeps the fit off the clevis, a looser one still finds ragged edges.
        closeup_angle_deg, closeup_min_run_px: without `expected`, when no pair is found within
            max_angle_deg, edges converging by up to closeup_angle_deg (a close-up's converge by 10-15
            degrees) are taken if each has that many edge pixels: a close-up's shaft is large, and
            short edges' angles are too uncertain to tell convergence from a wrong pair.
        expected: None, or (2, 2) (theta, rho): the two shaft edges projected from the kinematics
            (`dvrkds.tool.shaft_lines` at theta_obs, in this mask's pixels); non-finite: ignored.
            It replaces max_angle_deg and the close-up pass.
        prior_margin_deg: with `expected`, the edges may converge by the expected edges' angle
            plus this.
        prior_angle_deg, prior_offset_px: with `expected`, how far (angle; offset where the found
            edge has its pixels) each found edge may lie from its expected one: the reach of the
            hand-eye and joint errors (the offset at least PRIOR_OFFSET_WIDTHS expected shaft widths).
        max_width: a mask wider (0: no limit) is searched at 1/k of its size (k the least integer with
            W // k <= max_width; cv2.INTER_AREA, thresholded at half), the lines brought back to its
            pixels: a mask segmented at that size and enlarged holds no finer edges.

    Returns:
        ShaftLines; `valid` is False (lines NaN) when two such edges are not found.
    """
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
    k = reduction(mask.shape[1], max_width)
    if k > 1:
        H, W = mask.shape
        small = reduced_mask(mask, k)
        sx, sy = small.shape[1] / W, small.shape[0] / H
        e = None if expected is None else rescale_lines(np.asarray(expected, np.float64).reshape(-1, 2), sx, sy)
        r = shaft_lines(small, canny_low, canny_high, hough_threshold, min_run_px, max_angle_deg, min_separation_px,
                        candidates, step_px, closeup_angle_deg, closeup_min_run_px, e, prior_margin_deg, prior_angle_deg,
                        prior_offset_px)
        return enlarged(r, sx, sy)
    px = _Px.of(mask.shape, min_run_px, min_separation_px)
    prior = None
    bounds = [(math.radians(max_angle_deg), 0), (math.radians(closeup_angle_deg), int(round(closeup_min_run_px * px.length)))]
    if expected is not None:
        e = np.asarray(expected, np.float64)
        if e.shape != (2, 2):
            raise ValueError(f"expected must be (2, 2) (theta, rho) of two edges, got shape {e.shape}")
        if np.isfinite(e).all():
            reach = max(prior_offset_px * px.length, PRIOR_OFFSET_WIDTHS * separation(e, mask.shape))
            prior = ExpectedEdges(e, math.radians(prior_angle_deg), reach)
            tb, _ = same_branch(float(e[1, 0]), float(e[1, 1]), float(e[0, 0]))
            bounds = [(abs(tb - float(e[0, 0])) + math.radians(prior_margin_deg), 0)]
    cells = None
    if prior is not None:
        border, exit_band = PRIOR_BORDER_PX * px.length, max(1, int(round(PRIOR_BORDER_PX * px.length)))
        cells = prior.hough_cells()
    else:
        border, exit_band = 3.0 * px.noise, 1
    for m in _with_smoothed(mask, px):
        prep = _candidates(m, canny_low, canny_high, hough_threshold, candidates, px, border, exit_band, cells)
        if prep is None:
            continue
        for max_angle, min_support in bounds:
            for step in step_px:
                r = _shaft_lines_once(step, m, *prep, px, max_angle, min_support, prior)
                if r.valid:
                    return r
    return INVALID


def enlarged(r: ShaftLines, sx: float, sy: float) -> ShaftLines:
    """The lines found in a mask that is an image resized by (sx, sy), in the image's pixels (their
    order and run lengths as `shaft_lines` gives them for the image)."""
    if not r.valid:
        return INVALID
    lines = rescale_lines(r.lines, 1.0 / sx, 1.0 / sy)
    order = np.argsort(lines[:, 1])
    runs = (int(round(r.run_px[0] / sx)), int(round(r.run_px[1] / sx)))
    return ShaftLines(lines[order], True, (runs[order[0]], runs[order[1]]))


#: with a prior, a run from the border may start this far (px at 640x480) from the image frame: a
#: vignette darkens the shaft's last px before the frame, and its edge there is ragged
PRIOR_BORDER_PX = 40.0
#: the Gaussian (sigma, px at 640x480) that smooths a mask's ragged edges for the last pass
SMOOTH_SIGMA_PX = 2.5


def _with_smoothed(mask: np.ndarray, px: _Px):
    """The mask, then (only when asked for, and not for an empty mask) `_smoothed(mask)`."""
    yield mask
    if cv2.countNonZero(mask):
        yield _smoothed(mask, px)


def _smoothed(mask: np.ndarray, px: _Px) -> np.ndarray:
    """The mask blurred (SMOOTH_SIGMA_PX) and thresholded at half: a straight edge stays where it is,
    its notches and bumps of a few px (motion blur, a pale background beside the tool) are filled
    and cut, so that the edge's pixels form one run again."""
    sigma = SMOOTH_SIGMA_PX * px.noise
    blurred = cv2.GaussianBlur(mask, (0, 0), sigma)
    return cv2.compare(blurred, 127, cv2.CMP_GT)
