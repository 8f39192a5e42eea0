"""The kinematic prior of the shaft lines: the two shaft edges projected from theta_obs, and how far
a found edge may lie from its own; with the line helpers (HoughLines convention: x cos(theta) +
y sin(theta) = rho, rectified pixels) that `dvrkds.vision.lines` shares."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def same_branch(theta: float, rho: float, ref_theta: float) -> tuple[float, float]:
    """(theta, rho) expressed with the theta branch nearest ref_theta (may leave [0, pi))."""
    if theta - ref_theta > math.pi / 2:
        return theta - math.pi, -rho
    if ref_theta - theta > math.pi / 2:
        return theta + math.pi, -rho
    return theta, rho


def line_offset(p: np.ndarray, theta: float, rho: float) -> float:
    return float(p[0] * math.cos(theta) + p[1] * math.sin(theta) - rho)


def project_point(p: np.ndarray, theta: float, rho: float) -> np.ndarray:
    n = np.array([math.cos(theta), math.sin(theta)])
    return p - (p @ n - rho) * n


def rescale_lines(lines: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """(L, 2) (theta, rho) in an image's pixels -> the same lines in the pixels of that image resized
    by (sx, sy) (x' + 0.5 = sx (x + 0.5), as cv2.resize maps pixel centres); theta in [0, pi)."""
    out = np.full((len(lines), 2), np.nan)
    for i, (theta, rho) in enumerate(np.asarray(lines, np.float64)):
        if not (np.isfinite(theta) and np.isfinite(rho)):
            continue
        c, s = math.cos(theta), math.sin(theta)
        # x' cos/sx + y' sin/sy = rho + 0.5 (cos + sin) - 0.5 (cos/sx + sin/sy), normalised
        a, b = c / sx, s / sy
        r = rho + 0.5 * (c + s) - 0.5 * (a + b)
        n = math.hypot(a, b)
        t, r = math.atan2(b, a), r / n
        if t < 0:
            t, r = t + math.pi, -r
        if t >= math.pi:
            t, r = t - math.pi, -r
        out[i] = t, r
    return out


#: with `expected`, a found edge may lie this many expected shaft widths from its expected one (at
#: least prior_offset_px): the hand-eye error in pixels grows as the tool nears the camera, as the
#: shaft's width does, and reaches about two widths (15 mm against an 8 mm shaft)
PRIOR_OFFSET_WIDTHS = 2.0
#: how far (rad) a Hough candidate may lie beyond the prior's angle: its 1-degree cell and the least-squares
#: refinement of its run
HOUGH_MARGIN = math.radians(3.0)


def separation(lines: np.ndarray, shape: tuple[int, ...]) -> float:
    """The distance (px) between two lines (2, 2) (theta, rho), measured from the point of the first
    nearest the image centre."""
    centre = np.array([shape[1] / 2.0, shape[0] / 2.0])
    p = project_point(centre, float(lines[0, 0]), float(lines[0, 1]))
    return abs(line_offset(p, float(lines[1, 0]), float(lines[1, 1])))


@dataclass(frozen=True)
class ExpectedEdges:
    """The expected edges (2, 2) (theta, rho) and how far a found edge may lie from its own:
    `angle` (rad) and `offset` (px, measured where the found edge has its edge pixels)."""

    lines: np.ndarray
    angle: float
    offset: float

    def __post_init__(self) -> None:
        # plain floats: these tests run for every candidate line, and numpy scalars cost more than the math
        object.__setattr__(self, "_edges", tuple((float(t), float(r)) for t, r in np.asarray(self.lines)))

    def gaps(self, theta: float, rho: float, p: np.ndarray) -> tuple[tuple[float, float], ...]:
        """Per expected edge, (|angle difference| (rad), |offset| (px) at point p)."""
        x, y = float(p[0]), float(p[1])
        out = []
        for te, re in self._edges:
            tb, rb = same_branch(theta, rho, te)
            found = x * math.cos(tb) + y * math.sin(tb) - rb
            out.append((abs(tb - te), abs(found - (x * math.cos(te) + y * math.sin(te) - re))))
        return tuple(out)

    def may_be_near(self, theta: float) -> bool:
        """Whether a Hough candidate's angle lies within `angle` (and the 1-degree cell's margin and
        its least-squares refinement, HOUGH_MARGIN) of an expected edge's: cheaper than its run."""
        margin = self.angle + HOUGH_MARGIN
        return any(abs(same_branch(theta, 0.0, te)[0] - te) <= margin for te, _ in self._edges)

    def hough_cells(self, cells: int = 180) -> np.ndarray:
        """(cells,) bool: the Hough angle cells (k * pi / cells, k = 0..cells-1) that `may_be_near`
        can accept, plus one cell either side; HoughLines need not vote in the others."""
        k = np.arange(cells) * (math.pi / cells)
        ok = np.zeros(cells, bool)
        margin = self.angle + HOUGH_MARGIN + math.pi / cells
        for te, _ in self._edges:
            d = np.abs(k - te % math.pi)
            ok |= np.minimum(d, math.pi - d) <= margin
        return ok

    def near(self, theta: float, rho: float, p: np.ndarray) -> tuple[bool, bool]:
        """Whether the line lies near each expected edge."""
        return tuple(a <= self.angle and o <= self.offset for a, o in self.gaps(theta, rho, p))  # type: ignore[return-value]

    def pair_fits(self, l1: tuple[float, float], l2: tuple[float, float], p: np.ndarray) -> bool:
        """Whether edge 1 and edge 2 lie near the two expected edges, one each, edge 2 on the
        side of edge 1 that its expected edge is (a hand-eye error moves both edges together)."""
        n1, n2 = self.near(*l1, p), self.near(*l2, p)
        for a, b in ((0, 1), (1, 0)):
            if not (n1[a] and n2[b]):
                continue
            ta, ra = self._edges[a]
            tb, rb = same_branch(*self._edges[b], ta)
            # both found edges on the expected edge's theta branch, so that the two sides compare
            side = line_offset(p, *same_branch(l2[0], l2[1], ta)) - line_offset(p, *same_branch(l1[0], l1[1], ta))
            if (line_offset(p, tb, rb) - line_offset(p, ta, ra)) * side > 0:
                return True
        return False
