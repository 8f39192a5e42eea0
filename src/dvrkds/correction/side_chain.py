"""One image's per-frame chain of the `Corrector` (decode, rectify, segment, shaft lines, the mask at
the model's size) and theta_obs's silhouette rendered in it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from dvrkds.camera.model import StereoCamera
from dvrkds.correction.frame import SideFeatures, side_features
from dvrkds.errors import InputError
from dvrkds.render.priors import prior_silhouettes


@dataclass(frozen=True)
class Silhouette:
    """theta_obs's silhouette in one image, rendered when called (in the chain that uses it):
    frames (1, 6, 4, 4) float64 (`dvrkds.render.priors.prior_frames`)."""

    frames: torch.Tensor
    tool: Any
    camera: StereoCamera
    side: str

    def __call__(self) -> np.ndarray:
        """(H, W) uint8 0/255."""
        return prior_silhouettes(None, self.tool, self.camera, (self.side,), self.frames)[0, 0]


@dataclass
class SideChain:
    """One image's chain; maps: the calibration's fixed-point rectification maps of this side;
    size: the model's (width, height); stored_jpeg_quality: see `Corrector`."""

    side: str
    width: int
    height: int
    maps: tuple[np.ndarray, np.ndarray]
    interp: int
    segmenter: Any
    hough: dict[str, Any]
    size: tuple[int, int]
    stored_jpeg_quality: int | None = None

    def image(self, data) -> np.ndarray:
        """JPEG/PNG bytes or a BGR array -> the raw BGR image; InputError when it does not decode or is
        not the calibration's size."""
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if isinstance(data, (bytes, bytearray, memoryview)) else data
        if img is None:
            raise InputError(f"the {self.side} image cannot be decoded (not a JPEG/PNG payload)")
        if img.shape[:2] != (self.height, self.width):
            raise InputError(f"the {self.side} image is {img.shape[1]}x{img.shape[0]}, its calibration {self.side}.yaml says "
                             f"{self.width}x{self.height}; use the calibration set of this camera")
        return img

    def rectified(self, data) -> np.ndarray:
        rect = cv2.remap(self.image(data), *self.maps, self.interp, borderMode=cv2.BORDER_CONSTANT)
        if self.stored_jpeg_quality is None:
            return rect
        stored = cv2.imencode(".jpg", rect, [cv2.IMWRITE_JPEG_QUALITY, self.stored_jpeg_quality])[1]
        return cv2.imdecode(stored, cv2.IMREAD_COLOR)

    def features(self, data, rectified: bool, guide: tuple | None = None) -> SideFeatures:
        """(decode and rectify unless `rectified`,) segment, shaft lines, the mask at the model's size;
        guide: (prior mask, a `Silhouette`, or None; expected lines (2, 2) or None)."""
        img = data if rectified else self.rectified(data)
        prior, expected = guide if guide is not None else (None, None)
        prior = prior() if callable(prior) else prior
        return side_features(img, self.side, self.segmenter, self.hough, 0, self.size, prior, expected)
