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


#: with `expected`, a found edge may lie this many expected shaft widths from its expected one (at
#: least prior_offset_px): the hand-eye error in pixels grows as the tool nears the camera, as the
#: shaft's width does, and reaches about two widths (15 mm against an 8 mm shaft)
PRIOR_OFFSET_WIDTHS = 2.0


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

    def gaps(self, theta: float, rho: float, p: np.ndarray) -> np.ndarray:
        """(2, 2): per expected edge, |angle difference| (rad) and |offset| (px) at point p."""
        out = np.empty((2, 2))
        for i, (te, re) in enumerate(self.lines):
            tb, rb = same_branch(theta, rho, float(te))
            out[i] = abs(tb - te), abs(line_offset(p, tb, rb) - line_offset(p, float(te), float(re)))
        return out

    def may_be_near(self, theta: float) -> bool:
        """Whether a Hough candidate's angle lies within `angle` (and the 1-degree cell's margin and
        its least-squares refinement, 3 degrees) of an expected edge's: cheaper than its run."""
        margin = self.angle + math.radians(3.0)
        return any(abs(same_branch(theta, 0.0, float(te))[0] - te) <= margin for te in self.lines[:, 0])

    def near(self, theta: float, rho: float, p: np.ndarray) -> np.ndarray:
        """(2,) whether the line lies near each expected edge."""
        g = self.gaps(theta, rho, p)
        return (g[:, 0] <= self.angle) & (g[:, 1] <= self.offset)

    def pair_fits(self, l1: tuple[float, float], l2: tuple[float, float], p: np.ndarray) -> bool:
        """Whether edge 1 and edge 2 lie near the two expected edges, one each, edge 2 on the
        side of edge 1 that its expected edge is (a hand-eye error moves both edges together)."""
        n1, n2 = self.near(*l1, p), self.near(*l2, p)
        for a, b in ((0, 1), (1, 0)):
            ta, ra = float(self.lines[a, 0]), float(self.lines[a, 1])
            tb, rb = same_branch(float(self.lines[b, 0]), float(self.lines[b, 1]), ta)
            # both found edges on the expected edge's theta branch, so that the two sides compare
            side = line_offset(p, *same_branch(l2[0], l2[1], ta)) - line_offset(p, *same_branch(l1[0], l1[1], ta))
            if n1[a] and n2[b] and (line_offset(p, tb, rb) - line_offset(p, ta, ra)) * side > 0:
                return True
        return False
