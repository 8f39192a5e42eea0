"""One image's per-frame chain of the `Corrector` (decode, rectify, segment, shaft lines, the mask at
the model's size) and theta_obs's silhouette rendered in it.

A chain with `reduce` k > 1 (live HD, `Corrector(reduced=True)`) works at 1/k of the image, the size
the hsv segmentation (`segment.max_width`) and the line search (`features.max_width`) bring an HD
image down to anyway: the JPEG is decoded at 1/k by libjpeg's DCT scaling and rectified straight to
1/k (`dvrkds.camera.rectify_maps.reduced_rectification_maps`), the silhouette rendered at 1/k, in
place of decoding, rectifying and rendering at full size and area-resizing. Its lines are in
full-size pixels as ever; its mask stays at 1/k."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from dvrkds.bags import encoded_image_size
from dvrkds.camera.model import StereoCamera
from dvrkds.correction.frame import SideFeatures, side_features
from dvrkds.errors import InputError
from dvrkds.render.priors import prior_silhouettes
from dvrkds.vision.line_prior import rescale_lines
from dvrkds.vision.lines import ShaftLines, enlarged
from dvrkds.vision.scale import reduced_mask

#: cv2.imdecode flags that decode an image at 1/k (JPEG: libjpeg's DCT scaling)
REDUCED_DECODE = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


@dataclass(frozen=True)
class Silhouette:
    """theta_obs's silhouette in one image, rendered when called (in the chain that uses it):
    frames (1, 6, 4, 4) float64 (`dvrkds.render.priors.prior_frames`)."""

    frames: torch.Tensor
    tool: Any
    camera: StereoCamera
    side: str

    def __call__(self, k: int = 1) -> np.ndarray:
        """(H // k, W // k) uint8 0/255, rendered at 1/k of the camera's size."""
        camera = self.camera if k == 1 else self.camera.resized(self.camera.width // k, self.camera.height // k)
        return prior_silhouettes(None, self.tool, camera, (self.side,), self.frames)[0, 0]


@dataclass
class SideChain:
    """One image's chain; maps: the calibration's fixed-point rectification maps of this side;
    size: the model's (width, height); stored_jpeg_quality: see `Corrector`; reduce: k, and
    reduced_maps the maps at 1/k (see the module docstring; 1: off)."""

    side: str
    width: int
    height: int
    maps: tuple[np.ndarray, np.ndarray]
    interp: int
    segmenter: Any
    hough: dict[str, Any]
    size: tuple[int, int]
    stored_jpeg_quality: int | None = None
    reduce: int = 1
    reduced_maps: tuple[np.ndarray, np.ndarray] | None = None

    def _wrong_size(self, width: int, height: int) -> InputError:
        return InputError(f"the {self.side} image is {width}x{height}, its calibration {self.side}.yaml says "
                          f"{self.width}x{self.height}; use the calibration set of this camera")

    def image(self, data) -> np.ndarray:
        """JPEG/PNG bytes or a BGR array -> the raw BGR image at full size; InputError when it does not
        decode or is not the calibration's size."""
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if isinstance(data, (bytes, bytearray, memoryview)) else data
        if img is None:
            raise InputError(f"the {self.side} image cannot be decoded (not a whole JPEG/PNG payload)")
        if img.shape[:2] != (self.height, self.width):
            raise self._wrong_size(img.shape[1], img.shape[0])
        return img

    def decode(self, data) -> np.ndarray:
        """JPEG/PNG bytes or a BGR array -> the raw BGR image at the chain's working size (1/reduce:
        a JPEG decoded at 1/k, anything else area-resized); InputError when it does not decode or
        is not the calibration's size (for a JPEG at 1/k read from its header)."""
        k = self.reduce
        if k > 1 and isinstance(data, (bytes, bytearray, memoryview)) and bytes(data[:2]) == b"\xff\xd8":
            size = encoded_image_size(data)
            if size is not None and size != (self.width, self.height):
                raise self._wrong_size(*size)
            img = None if size is None else cv2.imdecode(np.frombuffer(data, np.uint8), REDUCED_DECODE[k])
            if img is not None and img.shape[:2] == (self.height // k, self.width // k):
                return img
            # not decodable at 1/k, or turned by its EXIF orientation: the full decode says which
        img = self.image(data)
        return img if k == 1 else cv2.resize(img, (self.width // k, self.height // k), interpolation=cv2.INTER_AREA)

    def remap(self, raw: np.ndarray) -> np.ndarray:
        """A raw image at the working size (`decode`) -> rectified, as the rectify stage remaps."""
        return cv2.remap(raw, *(self.maps if self.reduce == 1 else self.reduced_maps), self.interp,
                         borderMode=cv2.BORDER_CONSTANT)

    def rectified(self, data) -> np.ndarray:
        """`remap(decode(data))`, through the rectify stage's stored JPEG when stored_jpeg_quality."""
        rect = self.remap(self.decode(data))
        if self.stored_jpeg_quality is None:
            return rect
        stored = cv2.imencode(".jpg", rect, [cv2.IMWRITE_JPEG_QUALITY, self.stored_jpeg_quality])[1]
        return cv2.imdecode(stored, cv2.IMREAD_COLOR)

    def guide(self, guide: tuple | None, k: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(prior mask, a `Silhouette`, or None; expected lines (2, 2) or None) -> (prior (H/k, W/k)
        uint8, expected lines in its pixels), both for the image at 1/k."""
        prior, expected = guide if guide is not None else (None, None)
        if callable(prior):
            prior = prior(k)
        elif prior is not None and k > 1:  # a full-size mask, brought down as the segmenter does
            prior = reduced_mask(np.asarray(prior) > 0, k)
        if expected is not None and k > 1:
            expected = rescale_lines(np.asarray(expected, np.float64).reshape(2, 2), 1.0 / k, 1.0 / k)
        return prior, expected

    def full_size(self, rectified: np.ndarray) -> np.ndarray:
        """A rectified BGR image given by the caller, InputError unless at the calibration's size."""
        if np.shape(rectified)[:2] != (self.height, self.width):
            raise self._wrong_size(np.shape(rectified)[1], np.shape(rectified)[0])
        return rectified

    def features_of(self, image: np.ndarray, k: int, prior: np.ndarray | None, expected: np.ndarray | None) -> SideFeatures:
        """A rectified image at 1/k (`rectified`, or a full-size one given: k 1) segmented, its shaft
        lines (in full-size pixels) and its mask at the model's size; prior and expected lines in its
        pixels (`guide`). The mask stays at the working size."""
        f = side_features(image, self.side, self.segmenter, self.hough, 0, self.size, prior, expected)
        if k == 1:
            return f
        found = enlarged(ShaftLines(f.lines, f.valid), 1.0 / k, 1.0 / k)
        return SideFeatures(f.mask, found.lines, found.valid, f.small)
