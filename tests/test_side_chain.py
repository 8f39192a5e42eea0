"""The Corrector's reduced chain (live HD: decoded and rectified at 1/k, the size the segmentation
works at) against the full-size chain the offline path runs; the rectification maps at 1/k; the
image size read from a JPEG/PNG header."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dvrkds.bags import encoded_image_size
from dvrkds.camera.presets import DVRK_SD_LEFT_INTRINSICS, DVRK_SD_RIGHT_INTRINSICS, stereo_calibration_from_physical
from dvrkds.camera.rectify_maps import rectification_maps, reduced_rectification_maps
from dvrkds.correction.side_chain import SideChain
from dvrkds.errors import InputError
from dvrkds.files import load_yaml
from dvrkds.params import Section
from dvrkds.stages import features, segment
from dvrkds.vision.segmentation import make_segmenter

W, H = 1280, 1024
PARAMS = Section(load_yaml(Path(__file__).resolve().parents[1] / "params.yaml"), "")


def _calibration():
    """An HD pair: the SD dVRK endoscope's intrinsics at twice the pixels, its barrel distortion."""
    return stereo_calibration_from_physical(W, H, tuple(2 * x for x in DVRK_SD_LEFT_INTRINSICS),
                                            tuple(2 * x for x in DVRK_SD_RIGHT_INTRINSICS))


def test_reduced_maps_are_the_full_maps_at_half_the_pixels():
    """Reduced pixel (u, v) is full pixel (2u + 0.5, 2v + 0.5): its raw point is the full maps'
    there (the mean of the four full pixels around it; the maps are smooth), in raw pixels at 1/2
    ((x + 0.5) / 2 - 0.5). A half-pixel slip in either image's convention is 0.25 px here."""
    cam = _calibration().left
    fx, fy = rectification_maps(cam)
    rx, ry = reduced_rectification_maps(cam, 2)
    assert rx.shape == ry.shape == (H // 2, W // 2)
    for full, red in ((fx, rx), (fy, ry)):
        centre = (full[0::2, 0::2] + full[0::2, 1::2] + full[1::2, 0::2] + full[1::2, 1::2]) / 4
        assert np.abs(red - ((centre + 0.5) / 2 - 0.5)).max() < 0.01
    with pytest.raises(ValueError, match="divisor"):
        reduced_rectification_maps(cam, 3)


def _raw_scene(calib) -> np.ndarray:
    """(H, W, 3) raw left image: a grey shaft entering from the right over red tissue."""
    rng = np.random.default_rng(3)
    rect = np.empty((H, W, 3), np.uint8)
    rect[:] = (55, 70, 175)
    noise = cv2.GaussianBlur(rng.normal(0, 12, (H, W)).astype(np.float32), (0, 0), 3)
    rect = np.clip(rect + noise[..., None], 0, 255).astype(np.uint8)
    shaft = np.array([[W, 380], [W, 520], [560, 560], [540, 450]], np.int32)
    cv2.fillPoly(rect, [shaft], (118, 121, 124), cv2.LINE_AA)
    cv2.ellipse(rect, (540, 505), (60, 45), 20, 0, 360, (150, 152, 155), -1, cv2.LINE_AA)
    rect = cv2.GaussianBlur(rect, (0, 0), 1.2)
    return calib.distort_image(rect, "left")


def _chains(calib, k: int) -> SideChain:
    seg = segment.Settings.from_params(PARAMS)
    segmenter = make_segmenter(backend="hsv", **seg.options(""))
    cam = calib.camera("left")
    return SideChain("left", W, H, calib.rectification_maps("left", cv2.CV_16SC2), cv2.INTER_LINEAR, segmenter,
                     features.Settings.from_params(PARAMS).hough(), (120, 96), None, k,
                     reduced_rectification_maps(cam, k, cv2.CV_16SC2) if k > 1 else None)


def _features(chain: SideChain, data):
    """One raw image through the chain as the Corrector runs it, without priors."""
    return chain.features_of(chain.rectified(data), chain.reduce, None, None)


def test_the_reduced_chain_finds_the_full_chains_mask_and_lines():
    """Decoded at 1/2 and rectified straight to 1/2, the mask is the full chain's (which segments at
    1/2 after rectifying at full size) up to a resampling, and the lines, in full-size pixels, are
    its lines."""
    calib = _calibration()
    jpeg = cv2.imencode(".jpg", _raw_scene(calib), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    full, reduced = _features(_chains(calib, 1), jpeg), _features(_chains(calib, 2), jpeg)
    assert full.mask.shape == (H, W) and reduced.mask.shape == (H // 2, W // 2)
    up = cv2.resize(reduced.mask, (W, H), interpolation=cv2.INTER_LINEAR) > 127
    tool = full.mask > 0
    assert tool.sum() > 50_000
    assert (up & tool).sum() / (up | tool).sum() > 0.99
    assert full.valid and reduced.valid
    assert np.degrees(np.abs(full.lines[:, 0] - reduced.lines[:, 0])).max() < 0.05
    assert np.abs(full.lines[:, 1] - reduced.lines[:, 1]).max() < 0.3  # a half-pixel slip moves them 0.5 px
    assert np.abs(full.small.astype(int) - reduced.small.astype(int)).mean() < 0.5
    # a BGR array is area-resized to 1/2 first: the same features again
    from_array = _features(_chains(calib, 2), cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR))
    assert np.abs(from_array.lines - reduced.lines).max() < 0.5


def test_the_reduced_chain_reads_the_size_from_the_header_and_refuses_bad_payloads():
    calib = _calibration()
    chain = _chains(calib, 2)
    wrong = cv2.imencode(".jpg", np.zeros((H, W - 2, 3), np.uint8))[1].tobytes()  # decodes to 639 x 512 at 1/2 as well
    with pytest.raises(InputError, match=f"left image is {W - 2}x{H}, its calibration left.yaml says {W}x{H}"):
        chain.decode(wrong)
    good = cv2.imencode(".jpg", np.full((H, W, 3), 90, np.uint8))[1].tobytes()
    for bad in (good[: len(good) // 3], b"not an image"):
        with pytest.raises(InputError, match="left image cannot be decoded"):
            chain.decode(bad)
    with pytest.raises(InputError, match="left image is 640x512"):
        chain.decode(np.zeros((512, 640, 3), np.uint8))
    with pytest.raises(InputError, match="left image is 640x512"):  # rectified images come at full size
        chain.full_size(np.zeros((512, 640, 3), np.uint8))


def test_the_reduced_chain_area_resizes_what_is_not_a_jpeg():
    """A PNG (OpenCV's reduced decode of a PNG is a linear resize) is decoded at full size and
    area-resized, as a BGR array is."""
    calib = _calibration()
    raw = _raw_scene(calib)
    chain = _chains(calib, 2)
    png = cv2.imencode(".png", raw)[1].tobytes()
    np.testing.assert_array_equal(chain.decode(png), chain.decode(raw))


def test_encoded_image_size_from_jpeg_and_png_headers():
    img = np.zeros((37, 53, 3), np.uint8)
    for ext, args in ((".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]), (".png", [])):
        data = cv2.imencode(ext, img, args)[1].tobytes()
        assert encoded_image_size(data) == (53, 37)
        assert encoded_image_size(data[:12]) is None
    assert encoded_image_size(b"GIF89a....") is None
