"""The shaft-line search's cheaper parts against plain references: the Hough transform restricted to
the prior's angle cells, and every candidate's run from the border computed at once."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dvrkds.vision.lines import _runs_from_border
from dvrkds.vision.mask_edges import hough_lines

STEP = math.pi / 180


def _edges() -> np.ndarray:
    m = np.zeros((240, 320), np.uint8)
    cv2.fillPoly(m, [np.array([[150, 0], [175, 0], [180, 239], [150, 239]])], 255)  # near-vertical: theta near 0 / pi
    cv2.line(m, (0, 40), (319, 150), 255, 12)  # theta near 110 degrees
    cv2.line(m, (20, 230), (300, 60), 255, 9)  # theta near 60 degrees
    return cv2.Canny(m, 50, 150)


def _run_ends(chosen: np.ndarray) -> np.ndarray:
    """(180,) bool: the first and last cell of each run of chosen cells, but cells 0 and 179."""
    k = np.flatnonzero(np.diff(np.concatenate(([0], chosen.astype(np.int8), [0]))))
    ends = np.zeros(180, bool)
    ends[k[::2]] = ends[k[1::2] - 1] = True
    ends[[0, 179]] = False
    return ends


@pytest.mark.parametrize("cells", [list(range(50, 71)), [0, 1, 2, 3, 176, 177, 178, 179], list(range(100, 121)) + list(range(55, 66)),
                                   list(range(2, 12))])
def test_hough_in_chosen_cells_finds_the_full_transforms_lines_there(cells):
    """Each strong line of the full transform in a chosen cell (not a run's end) is found, at the same
    (rho, theta); nothing outside the chosen cells is; the order is by votes (near 0 and pi the
    chosen cells form two runs, one call each). Every line found is one of the full transform's: a
    run's end cell, whose neighbour outside the run has no votes, passes any cell as a local maximum
    (cells 2-11: a near-vertical edge's side-lobes at cell 2 hid its line at cell 3)."""
    edges = _edges()
    chosen = np.zeros(180, bool)
    chosen[cells] = True
    full = cv2.HoughLinesWithAccumulator(edges, 1, STEP, 20).reshape(-1, 3)
    got = hough_lines(edges, 20, chosen)
    assert got is not None
    got_cells = np.round(got[:, 1] / STEP).astype(int) % 180
    assert chosen[got_cells].all()
    low = cv2.HoughLines(edges, 1, STEP, 18)[:, 0, :]  # the windowed votes may differ by 1
    for rho, theta in got:
        assert np.any((np.abs(low[:, 0] - rho) < 1e-4) & (np.abs(low[:, 1] - theta) < 1e-5)), (rho, theta)
    full_cells = np.round(full[:, 1] / STEP).astype(int) % 180
    strong = full[chosen[full_cells] & ~_run_ends(chosen)[full_cells] & (full[:, 2] >= 24)]
    assert len(strong) > 0
    for rho, theta, _ in strong:
        assert np.any((np.abs(got[:, 0] - rho) < 1e-6) & (np.abs(got[:, 1] - theta) < 1e-6)), (rho, theta)
    votes = {(round(r, 3), round(t, 5)): v for r, t, v in full}
    seen = [votes.get((round(r, 3), round(t, 5))) for r, t in got[:10]]
    known = [v for v in seen if v is not None]
    assert all(a >= b - 1 for a, b in zip(known, known[1:]))  # most votes first (+-1: the cells' sines)


def _run_reference(pts, d, theta, on_border, dist, gap):
    """One line's run from the border, written plainly: the points within dist sorted along the
    line (ties in point order), cut where consecutive ones are more than gap apart, the longest
    piece that has an end on the border (the first of equals), from the border inwards."""
    c, s = math.cos(theta), math.sin(theta)
    idx = [i for i in range(len(pts)) if d[i] < dist]
    if len(idx) < 2:
        return None
    idx.sort(key=lambda i: (-pts[i, 0] * s + pts[i, 1] * c, i))
    t = [-pts[i, 0] * s + pts[i, 1] * c for i in idx]
    pieces, start = [], 0
    for j in range(1, len(idx) + 1):
        if j == len(idx) or t[j] - t[j - 1] > gap:
            pieces.append(idx[start:j])
            start = j
    best = None
    for piece in pieces:
        if (on_border[piece[0]] or on_border[piece[-1]]) and (best is None or len(piece) > len(best)):
            best = piece
    if best is None:
        return None
    run = pts[best]
    return run if on_border[best[0]] else run[::-1]


def test_every_run_from_the_border_at_once_equals_one_line_at_a_time():
    rng = np.random.default_rng(3)
    pts = rng.integers(0, 100, (400, 2)).astype(np.float64)
    pts = np.unique(pts, axis=0)
    on_border = (pts[:, 0] < 5) | (pts[:, 1] > 94)
    lines = np.stack([rng.uniform(0, 140, 25), rng.uniform(0, math.pi, 25)], axis=1)  # (rho, theta)
    lines[0] = (50.0, 0.0)  # theta 0: many points share a position along the line
    dist = np.abs(pts @ np.stack((np.cos(lines[:, 1]), np.sin(lines[:, 1]))) - lines[:, 0])
    runs = _runs_from_border(pts, dist, lines[:, 1], on_border, 2.5, 4.0)
    found = 0
    for k in range(len(lines)):
        ref = _run_reference(pts, dist[:, k], lines[k, 1], on_border, 2.5, 4.0)
        if ref is None:
            assert runs[k] is None
        else:
            found += 1
            assert runs[k] is not None and np.array_equal(runs[k], ref), k
    assert found >= 5


def test_rescaled_lines_pass_through_the_resized_pixel_centres():
    """x' + 0.5 = s (x + 0.5), as cv2.resize maps pixel centres: points of a line map onto the rescaled
    line, anisotropic scales and near-vertical lines included, and back again."""
    from dvrkds.vision.line_prior import rescale_lines

    lines = np.array([[0.3, 200.0], [math.pi - 0.01, -150.0], [1.2, 40.0]])
    for sx, sy in ((2.0, 2.0), (0.5, 0.5), (1.5, 2.25)):
        out = rescale_lines(lines, sx, sy)
        assert ((out[:, 0] >= 0) & (out[:, 0] < math.pi)).all()
        for (t, r), (t2, r2) in zip(lines, out):
            d = np.array([-math.sin(t), math.cos(t)])
            for u in (-100.0, 0.0, 250.0):
                p = r * np.array([math.cos(t), math.sin(t)]) + u * d
                q = (p + 0.5) * (sx, sy) - 0.5
                assert abs(q[0] * math.cos(t2) + q[1] * math.sin(t2) - r2) < 1e-9
        back = rescale_lines(out, 1 / sx, 1 / sy)
        assert np.allclose(back, lines)


def test_an_hd_mask_made_at_half_size_gives_the_lines_of_that_size():
    """segment.max_width makes an HD mask at half size and enlarges it; with features.max_width the
    lines are searched on the mask reduced again, so an HD frame gets the lines of the SD search
    (which the campaigns measure), in HD pixels."""
    from dvrkds.vision.line_prior import rescale_lines
    from dvrkds.vision.lines import shaft_lines

    small = np.zeros((480, 640), np.uint8)
    cv2.fillPoly(small, [np.array([[250, 479], [330, 479], [360, 250], [330, 220], [300, 230]])], 255)
    big = cv2.compare(cv2.resize(small, (1280, 960), interpolation=cv2.INTER_LINEAR), 127, cv2.CMP_GT)
    ref = shaft_lines(small)
    got = shaft_lines(big, max_width=960)
    assert ref.valid and got.valid
    assert np.allclose(got.lines, rescale_lines(ref.lines, 2.0, 2.0), atol=1e-9)
    assert not np.allclose(shaft_lines(big).lines, got.lines, atol=1e-3)  # the full-size search is another one
