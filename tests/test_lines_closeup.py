"""Shaft lines on close-ups (edges converging by over 10 degrees), at SD and HD sizes, and with the
kinematic prior `expected`. The scenes are drawn exactly: a pixel is in the mask when its centre lies
inside the polygons (640x480 scene units, mapped to an image by p -> k p + offset)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dvrkds.vision import shaft_lines

#: image size, scene scale k, scene offset (px): the 640x480 scene drawn at each size
SIZES = {"640x480": ((640, 480), 1.0, (0.0, 0.0)), "720x576": ((720, 576), 1.2, (-24.0, 0.0)),
         "1280x1024": ((1280, 1024), 2.0, (0.0, 32.0)), "1920x1080": ((1920, 1080), 2.25, (240.0, 0.0))}


def _line(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """(theta, rho) of the line through two points, HoughLines convention."""
    d = p1 - p0
    th = math.atan2(d[0], -d[1]) % math.pi
    return np.array([th, p0[0] * math.cos(th) + p0[1] * math.sin(th)])


def _polygon_sdf(poly: list[np.ndarray], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance-like field of a convex polygon: the largest signed distance to its sides
    (their lines), < 0 inside."""
    area = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(poly, poly[1:] + poly[:1]))
    out = np.full(x.shape, -np.inf)
    for a, b in zip(poly, poly[1:] + poly[:1]):
        d = (b - a) / np.linalg.norm(b - a) * math.copysign(1.0, area)
        out = np.maximum(out, (x - a[0]) * d[1] - (y - a[1]) * d[0])
    return out


def _tool(tip: tuple[float, float], axis_deg: float, converge_deg: float, width: float):
    """Shaft polygon (its two long sides run far out of the image) and clevis, in scene units;
    the shaft's two edges as point pairs."""
    a = math.radians(axis_deg)
    d = np.array([math.sin(a), -math.cos(a)])  # towards the tip
    n = np.array([d[1], -d[0]])
    t = np.array(tip)
    h = math.radians(converge_deg / 2)
    edges = []
    for sgn in (1, -1):
        c = t + sgn * n * width / 2
        edges.append((c, c + 900 * (-d * math.cos(h) + sgn * n * math.sin(h))))
    shaft = [edges[0][1], edges[0][0], edges[1][0], edges[1][1]]
    clevis = [t + n * width * 0.35, t + 70 * d + n * width * 0.35, t + 70 * d - n * width * 0.35, t - n * width * 0.35]
    return [shaft, clevis], edges


def _draw(size_key: str, polys: list[list[np.ndarray]], edges, rag: float = 0.0):
    """(mask, the edges' (2, 2) lines) at one size; rag: boundary noise (scene px, std)."""
    (W, H), k, off = SIZES[size_key]
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    x, y = (xs - off[0]) / k, (ys - off[1]) / k
    sdf = np.min([_polygon_sdf(p, x, y) for p in polys], axis=0)
    if rag:
        noise = cv2.GaussianBlur(np.random.default_rng(0).standard_normal((480, 640)).astype(np.float32), (0, 0), 2.0)
        noise *= rag / noise.std()
        M = np.float32([[k, 0, off[0]], [0, k, off[1]]])
        sdf = sdf + cv2.warpAffine(noise, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    mask = np.where(sdf < 0, 255, 0).astype(np.uint8)
    lines = np.array([_line(k * a + off, k * b + off) for a, b in edges])
    return mask, lines


def _err(est: np.ndarray, tru: np.ndarray) -> tuple[float, float]:
    """(max angle error (deg), max rho error (px)) of the better edge ordering."""
    def one(e, t):
        if abs(e[0] - t[0]) > math.pi / 2:
            e = (e[0] - math.copysign(math.pi, e[0] - t[0]), -e[1])
        return math.degrees(abs(e[0] - t[0])), abs(e[1] - t[1])
    errs = [[one(est[i], tru[j]) for i, j in zip((0, 1), perm)] for perm in ((0, 1), (1, 0))]
    best = min(errs, key=lambda e: sum(a * 10 + r for a, r in e))
    return max(a for a, _ in best), max(r for _, r in best)


CLOSEUP = _tool(tip=(360.0, 190.0), axis_deg=35.0, converge_deg=12.0, width=70.0)
SCENES = {"6deg": _tool(tip=(360.0, 190.0), axis_deg=35.0, converge_deg=6.0, width=70.0), "closeup": CLOSEUP}


def test_closeup_edges_converging_by_12_degrees():
    mask, truth = _draw("640x480", *CLOSEUP)
    assert mask[-1].any() or mask[:, 0].any()  # the shaft runs out of the image
    r = shaft_lines(mask)
    assert r.valid
    da, dr = _err(r.lines, truth)
    assert da < 0.5 and dr < 2.0


@pytest.mark.parametrize("scene", list(SCENES))
@pytest.mark.parametrize("size", ["720x576", "1280x1024", "1920x1080"])
def test_the_same_scene_at_sd_and_hd_gives_the_same_lines_up_to_scale(size, scene):
    """Ragged (segmented-like) edges, their noise drawn in scene units, so it grows with the image."""
    ref, _ = _draw("640x480", *SCENES[scene], rag=0.5)
    mask, truth = _draw(size, *SCENES[scene], rag=0.5)
    r0, r = shaft_lines(ref), shaft_lines(mask)
    assert r0.valid and r.valid
    da, dr = _err(r.lines, truth)
    assert da < 0.5 and dr < 2.0
    _, k, off = SIZES[size]
    back = np.array([[th, (rho - off[0] * math.cos(th) - off[1] * math.sin(th)) / k] for th, rho in r.lines])
    da, dr = _err(back, r0.lines)
    assert da < 0.3 and dr < 1.5


def _with_distractor():
    """A shaft whose visible edges are short, and a longer grey band leaving the image beside it."""
    polys, edges = _tool(tip=(500.0, 360.0), axis_deg=-40.0, converge_deg=4.0, width=46.0)
    band = [np.array(p) for p in ((-50.0, 110.0), (-50.0, 170.0), (380.0, 230.0), (380.0, 170.0))]
    return polys + [band], edges, [(band[0], band[3]), (band[1], band[2])]


def test_expected_prior_rejects_a_wrong_pair():
    polys, edges, band_edges = _with_distractor()
    mask, truth = _draw("640x480", polys, edges)
    band = np.array([_line(a, b) for a, b in band_edges])
    r = shaft_lines(mask)  # the band's edges are the longer pair: without the prior it is taken
    assert r.valid and max(_err(r.lines, band)) < 2.0
    # the edges the kinematics project, off by a hand-eye error: turned 2 degrees, moved (14, -10) px
    t, c, s = np.array([14.0, -10.0]), math.cos(math.radians(2)), math.sin(math.radians(2))
    moved = [(np.array([[c, -s], [s, c]]) @ (p - 320) + 320 + t for p in e) for e in edges]
    expected = np.array([_line(a, b) for a, b in moved])
    r = shaft_lines(mask, expected=expected)
    assert r.valid
    da, dr = _err(r.lines, truth)
    assert da < 0.5 and dr < 2.0
    # an expected shaft far from both objects: nothing is taken
    assert not shaft_lines(mask, expected=expected + [[0.0, 250.0], [0.0, 250.0]]).valid


def test_with_the_prior_the_convergence_bound_follows_the_expected_edges():
    mask, truth = _draw("640x480", *CLOSEUP)
    assert not shaft_lines(mask, closeup_angle_deg=8.0).valid
    r = shaft_lines(mask, closeup_angle_deg=8.0, expected=truth)
    assert r.valid and max(_err(r.lines, truth)) < 2.0
    with pytest.raises(ValueError, match="expected"):
        shaft_lines(mask, expected=truth[0])


def test_a_closeup_edge_ragged_near_the_image_frame_still_gives_the_lines():
    """Within 50 px of the frame a close-up's edge is ragged (a vignette darkens the shaft there,
    motion blurs it): its run from the border broke into pieces and no lines were found, with or
    without the prior. The smoothed-mask pass joins them."""
    calm, truth = _draw("640x480", *CLOSEUP, rag=0.5)
    rough, _ = _draw("640x480", *CLOSEUP, rag=4.0)
    H, W = calm.shape
    yy, xx = np.mgrid[0:H, 0:W]
    mask = np.where((yy >= H - 50) | (xx < 50) | (yy < 50) | (xx >= W - 50), rough, calm)
    for expected in (None, truth):
        r = shaft_lines(mask, expected=expected)
        assert r.valid
        da, dr = _err(r.lines, truth)
        assert da < 0.5 and dr < 2.0


def test_with_the_prior_the_reach_grows_with_the_shaft_width():
    """The hand-eye error in pixels grows as the tool nears the camera, as the shaft's width does: a
    close-up's expected edges 120 px off (1.5 shaft widths) were out of the fixed 100 px reach."""
    mask, truth = _draw("640x480", *CLOSEUP)
    r = shaft_lines(mask, expected=truth + [[0.0, 120.0], [0.0, 120.0]])
    assert r.valid and max(_err(r.lines, truth)) < 2.0
    assert not shaft_lines(mask, expected=truth + [[0.0, 300.0], [0.0, 300.0]]).valid


def test_the_prior_pair_test_does_not_depend_on_the_theta_branch():
    """Near-vertical edges sit at theta near 0 or near pi: the same two found lines, written on
    either branch, fit the same expected pair (the side of edge 2 was measured on edge 1's branch)."""
    from dvrkds.vision.line_prior import ExpectedEdges

    e = ExpectedEdges(np.array([[0.0, 290.0], [0.0, 330.0]]), math.radians(10), 100.0)
    p = np.array([240.0, 200.0])
    a, b = (0.0, 219.5), (0.0, 259.5)
    flipped = [(math.pi - 1e-6, -rho) for _, rho in (a, b)]
    assert e.pair_fits(a, b, p) and e.pair_fits(*flipped, p) and e.pair_fits(flipped[0], b, p)


def test_with_the_prior_a_shaft_may_end_short_of_the_frame():
    """A vignette leaves the shaft's last px before the frame unsegmented (a stub reaches it): with
    the prior the candidates may meet the frame within the prior's border band."""
    mask = np.zeros((480, 640), np.uint8)
    mask[220:260, 10:400] = 255
    mask[236:244, 0:11] = 255
    expected = np.array([[math.pi / 2, 220.0], [math.pi / 2, 260.0]])
    r = shaft_lines(mask, expected=expected)
    assert r.valid and abs(r.lines[0, 1] - 219.5) < 1.0 and abs(r.lines[1, 1] - 259.5) < 1.0
