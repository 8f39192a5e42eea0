"""dvrkds.vision: DeepLabCut import, segmentation back-ends, Hough shaft lines on synthetic masks."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pandas as pd
import pytest

from dvrkds.errors import InputError
from dvrkds.tool import KEYPOINT_NAMES, line_from_points
from dvrkds.vision import HsvSegmenter, dlc_keypoints, make_segmenter, read_dlc, shaft_lines


def _dlc_frame(n=4, parts=KEYPOINT_NAMES, individuals=None, index=None):
    rng = np.random.default_rng(0)
    levels = [["DLC_scorer"]] + ([individuals] if individuals else []) + [list(parts), ["x", "y", "likelihood"]]
    names = ["scorer"] + (["individuals"] if individuals else []) + ["bodyparts", "coords"]
    cols = pd.MultiIndex.from_product(levels, names=names)
    df = pd.DataFrame(rng.uniform(0, 600, (n, len(cols))), columns=cols, index=index)
    return df


@pytest.mark.parametrize("multi", [False, True])
def test_read_dlc_csv(tmp_path, multi):
    df = _dlc_frame(individuals=["tool1", "tool2"] if multi else None)
    path = tmp_path / "kp.csv"
    df.to_csv(path)
    got = read_dlc(path)
    assert list(got.index) == [0, 1, 2, 3] and got.columns.names == ["bodypart", "coord"]
    assert list(dict.fromkeys(got.columns.get_level_values(0))) == list(KEYPOINT_NAMES)
    src = df.xs("tool1", axis=1, level="individuals") if multi else df
    assert np.allclose(got[("jaw_1_tip", "x")], src[("DLC_scorer", "jaw_1_tip", "x")])
    xy, like = dlc_keypoints(got, KEYPOINT_NAMES)
    assert xy.shape == (4, 6, 2) and like.shape == (4, 6)


def test_read_dlc_labeled_data_index(tmp_path):
    df = _dlc_frame(n=2, index=["labeled-data/v/img0007.png", "labeled-data/v/img0012.png"])
    df = df.drop(columns="likelihood", level="coords")
    df.to_csv(tmp_path / "CollectedData_me.csv")
    got = read_dlc(tmp_path / "CollectedData_me.csv")
    assert list(got.index) == [7, 12] and (got[("shaft_end", "likelihood")] == 1.0).all()


def test_dlc_other_body_parts(tmp_path):
    parts = list(KEYPOINT_NAMES[:5]) + ["nose"]
    _dlc_frame(parts=parts).to_csv(tmp_path / "kp.csv")
    with pytest.raises(InputError) as err:
        dlc_keypoints(read_dlc(tmp_path / "kp.csv"), KEYPOINT_NAMES)
    msg = str(err.value)
    assert "kp.csv" in msg and "missing: jaw_2_tip" in msg and "unexpected: nose" in msg and "\n" not in msg


def test_read_dlc_bad_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_dlc(tmp_path / "none.csv")
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="x.csv"):
        read_dlc(tmp_path / "x.csv")


def _tool_scene(angle_deg=20.0, width=60.0, seed=0):
    """A saturated textured background with a dark grey shaft (a band leaving the bottom of the
    image) ending in a narrower light clevis; returns (bgr, true mask, true (2, 2) lines)."""
    rng = np.random.default_rng(seed)
    H, W = 480, 640
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = (150, 120, 30)
    img = np.clip(img * (1 + 0.1 * rng.standard_normal((H, W, 1))), 0, 255).astype(np.uint8)
    a = math.radians(angle_deg)
    d = np.array([math.sin(a), -math.cos(a)])  # from the bottom towards the tip
    n = np.array([d[1], -d[0]])
    base = np.array([300.0, 520.0])
    tip = base + 330 * d
    mask = np.zeros((H, W), np.uint8)
    shaft = [base + n * width / 2, tip + n * width / 2, tip - n * width / 2, base - n * width / 2]
    clevis = [tip + n * width * 0.4, tip + 80 * d + n * width * 0.4, tip + 80 * d - n * width * 0.4, tip - n * width * 0.4]
    cv2.fillConvexPoly(mask, np.round(np.array(shaft) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
    cv2.fillConvexPoly(mask, np.round(np.array(clevis) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
    clevis_only = np.zeros_like(mask)
    cv2.fillConvexPoly(clevis_only, np.round(np.array(clevis) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
    img[mask > 0] = (52, 50, 48)
    img[clevis_only > 0] = (170, 172, 176)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    import torch
    lines = [line_from_points(torch.tensor(base + s * n * width / 2), torch.tensor(tip + s * n * width / 2)).numpy() for s in (1, -1)]
    return img, mask, np.array(lines)


def _line_err(est, tru):
    """(max angle error, max rho error) of the better of the two edge orderings; a line on the
    other theta branch (theta +- pi) has its rho negated."""
    def one(e, t):
        if abs(e[0] - t[0]) > math.pi / 2:
            e = (e[0] - math.copysign(math.pi, e[0] - t[0]), -e[1])
        return abs(e[0] - t[0]), abs(e[1] - t[1])
    errs = [[one(est[i], tru[j]) for i, j in zip((0, 1), perm)] for perm in ((0, 1), (1, 0))]
    best = min(errs, key=lambda e: sum(a * 100 + r for a, r in e))
    return max(a for a, _ in best), max(r for _, r in best)


@pytest.mark.parametrize("angle", [-30.0, 0.5, 20.0, 60.0])
def test_shaft_lines_pick_the_shaft_edges(angle):
    _, mask, truth = _tool_scene(angle)
    r = shaft_lines(mask)
    assert r.valid
    assert r.lines[0, 1] <= r.lines[1, 1] and np.all((r.lines[:, 0] >= 0) & (r.lines[:, 0] < math.pi))
    da, dr = _line_err(r.lines, truth)
    assert math.degrees(da) < 0.3 and dr < 1.5


def test_shaft_lines_invalid_without_a_shaft():
    mask = np.zeros((480, 640), np.uint8)
    assert not shaft_lines(mask).valid
    cv2.circle(mask, (320, 240), 40, 255, -1)  # a blob that does not leave the image
    r = shaft_lines(mask)
    assert not r.valid and np.isnan(r.lines).all()


def test_hsv_segmenter_on_a_synthetic_scene():
    img, mask, _ = _tool_scene(15.0)
    pred = HsvSegmenter().segment(img) > 0
    t = mask > 0
    assert (pred & t).sum() / (pred | t).sum() > 0.95


def test_segmenter_backends(tmp_path):
    with pytest.raises(InputError, match="backend"):
        make_segmenter("magic")
    try:
        import sam2  # noqa: F401
    except ImportError:
        with pytest.raises(InputError, match="sam2 package"):
            make_segmenter("sam2", sam2_checkpoint="x.pt")
    else:
        with pytest.raises(InputError, match="sam2_checkpoint"):
            make_segmenter("sam2", sam2_checkpoint=str(tmp_path / "missing.pt"))
    with pytest.raises(InputError, match="masks_dir"):
        make_segmenter("files", trajectory="t")
    (tmp_path / "t" / "left").mkdir(parents=True)
    m = np.zeros((4, 5), np.uint8)
    m[1:3, 2:4] = 7
    cv2.imwrite(str(tmp_path / "t" / "left" / "000003.png"), m)
    seg = make_segmenter("files", trajectory="t", masks_dir=str(tmp_path))
    assert np.array_equal(seg.segment(np.zeros((4, 5, 3), np.uint8), "left", 3), np.where(m > 0, 255, 0))
    with pytest.raises(InputError, match="000004.png"):
        seg.segment(np.zeros((4, 5, 3), np.uint8), "left", 4)


def test_edge_refinement_on_the_mask_box_equals_the_whole_image():
    """The hsv back-end refines edges on the mask's bounding box plus a margin; on a small tool
    (the box path) the result must equal the whole-image computation pixel for pixel."""
    import cv2
    import numpy as np

    from dvrkds.vision.segmentation import HsvSegmenter

    rng = np.random.default_rng(4)
    img = np.empty((480, 640, 3), np.uint8)
    img[:] = (40, 60, 200)  # saturated drape
    img = cv2.add(img, rng.integers(0, 30, img.shape, dtype=np.uint8))
    cv2.line(img, (300, 200), (420, 260), (90, 90, 90), 14)  # a small grey instrument piece
    cv2.circle(img, (430, 262), 10, (170, 170, 170), -1)
    img = cv2.GaussianBlur(img, (5, 5), 1.2)
    seg = HsvSegmenter()
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, (0, 0, 1), (180, 70, 255))
    x, y, w, h = cv2.boundingRect(cv2.findNonZero(mask))
    assert (w + 2 * seg.ROI_MARGIN) * (h + 2 * seg.ROI_MARGIN) < 0.8 * 640 * 480  # the box path is taken
    _, sat, val = cv2.split(hsv)
    boxed, full = seg._refine_edges(sat, val, mask), seg._refine_edges_full(sat, val, mask)
    assert (full != mask).sum() > 20  # the refinement does grow the edges here
    assert (boxed != full).sum() == 0


@pytest.mark.parametrize("margin, equal", [(2, True), (0, False)])
def test_canny_on_the_mask_box_equals_the_whole_image(margin, equal, monkeypatch):
    """Shaft lines run Canny on the mask's box plus a margin: the edges must equal cv2.Canny of the
    whole mask (a tool piece inside the image and one leaving it at the border); without the
    margin they do not."""
    import cv2
    import numpy as np

    from dvrkds.vision import mask_edges

    monkeypatch.setattr(mask_edges, "CANNY_MARGIN", margin)
    masks = []
    for (a, b), width in ((((300, 200), (420, 260)), 14), (((0, 400), (250, 180)), 30)):
        m = np.zeros((480, 640), np.uint8)
        cv2.line(m, a, b, 255, width)
        cv2.circle(m, b, width, 255, -1)
        masks.append(m)
    same = [np.array_equal(mask_edges.canny_near_mask(m, 50, 150), cv2.Canny(m, 50, 150)) for m in masks]
    assert all(same) if equal else not all(same)
    assert mask_edges.canny_near_mask(np.zeros((48, 64), np.uint8), 50, 150).max() == 0


@pytest.mark.parametrize("border_fraction", [0.0, 0.3])
def test_hsv_second_otsu_split_ignores_the_black_rectification_border(border_fraction):
    """A moderately saturated background filling most of the image, saturated rings and a grey
    tool: the first Otsu split takes background and tool together, the second must split them on
    their own pixels. The black border left by rectification (saturation 0) must not pull that
    second threshold below the tool (it did: the tool vanished)."""
    import cv2
    import numpy as np

    from dvrkds.vision.segmentation import HsvSegmenter

    rng = np.random.default_rng(0)
    H, W = 480, 640
    hsv = np.zeros((H, W, 3), np.uint8)
    hsv[..., 0], hsv[..., 2] = 100, 180
    hsv[..., 1] = np.clip(rng.normal(75, 6, (H, W)), 0, 255)
    border = int(W * border_fraction)
    hsv[:, :border] = 0
    for centre, radius in (((500, 100), 60), ((560, 380), 50)):
        cv2.circle(hsv, centre, radius, (20, 230, 200), -1)
    tool = np.zeros((H, W), np.uint8)
    cv2.line(tool, (border + 20, 470), (400, 200), 255, 26)
    n = int((tool > 0).sum())
    hsv[tool > 0] = np.stack([np.full(n, 100), np.clip(rng.normal(50, 5, n), 0, 255), np.full(n, 120)], 1).astype(np.uint8)
    mask = HsvSegmenter().segment(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)) > 0
    truth = tool > 0
    assert (mask & truth).sum() / (mask | truth).sum() > 0.95


def test_segment_stage_files_backend_keys_masks_by_pair_index(tmp_path):
    """At sync.rate_hz below the camera's the kept pairs are 0, 2, 4, ...: the files back-end reads
    <masks_dir>/<trajectory>/<side>/<pair_index:06d>.png by that index, not by the row."""
    from dataclasses import replace

    import pyarrow as pa
    import pyarrow.parquet as pq

    from test_labels_common import stage_settings

    from dvrkds.stages.segment import segment_trajectory

    pairs = [0, 2, 4]
    jpg = cv2.imencode(".jpg", np.full((24, 32, 3), 128, np.uint8))[1].tobytes()
    (tmp_path / "rect").mkdir()
    pq.write_table(pa.table({"pair_index": pa.array(pairs, pa.int32()), "image_left": pa.array([jpg] * 3, pa.binary()),
                             "image_right": pa.array([jpg] * 3, pa.binary())}), tmp_path / "rect/images.parquet")
    for side in ("left", "right"):
        (tmp_path / "masks/traj" / side).mkdir(parents=True)
        for p in range(6):  # a mask for every recorded pair; pair p has a square of side 2 + p
            m = np.zeros((24, 32), np.uint8)
            m[:2 + p, :2 + p] = 255
            cv2.imwrite(str(tmp_path / "masks/traj" / side / f"{p:06d}.png"), m)
    settings = replace(stage_settings("segment"), backend="files", masks_dir=str(tmp_path / "masks"), prior=False)
    qc = segment_trajectory(tmp_path / "rect", None, tmp_path / "out", "traj", settings)
    t = pq.read_table(tmp_path / "out/masks.parquet")
    assert t.column("pair_index").to_pylist() == pairs and qc["pairs"] == 3
    for p, png in zip(pairs, t.column("mask_left").to_pylist()):
        m = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert int((m > 0).sum()) == (2 + p) ** 2, p
