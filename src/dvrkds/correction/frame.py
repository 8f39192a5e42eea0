"""The per-frame chain shared by the offline path (shards -> `FrameSet.batch`) and the online one
(`dvrkds.correction.corrector.Corrector`): rectified images -> masks and shaft lines, masks
area-resized to the model's size, and the model's FrameBatch of the references and theta_obs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from dvrkds.camera.model import StereoCamera
from dvrkds.correction.training import FrameBatch
from dvrkds.vision.lines import shaft_lines


def resize_mask(mask: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) uint8 0/255 mask -> (height, width) uint8, area-resized (the model's input size)."""
    return cv2.resize(mask, (width, height), interpolation=cv2.INTER_AREA)


@dataclass
class SideFeatures:
    """The features of one rectified image."""

    mask: np.ndarray  # (H, W) uint8 0/255
    lines: np.ndarray  # (2, 2) (theta, rho) of the two shaft edges, NaN when not valid
    valid: bool
    small: np.ndarray | None = None  # (height, width) the mask at the model's size, when asked for


@dataclass
class PairFeatures:
    """The features of one rectified stereo pair, at full resolution."""

    masks: np.ndarray  # (2, H, W) uint8 0/255 (left, right)
    lines: np.ndarray  # (2, 2, 2) (theta, rho) of two edges per side, NaN when not valid
    lines_valid: np.ndarray  # (2,) bool
    small: np.ndarray | None = None  # (2, height, width) the masks at the model's size, when computed

    @classmethod
    def of(cls, left: SideFeatures, right: SideFeatures) -> "PairFeatures":
        small = None if left.small is None or right.small is None else np.stack([left.small, right.small])
        return cls(np.stack([left.mask, right.mask]), np.stack([left.lines, right.lines]), np.array([left.valid, right.valid]),
                   small)


def side_features(image: np.ndarray, side: str, segmenter: Any, hough: dict[str, Any], pair_index: int = 0,
                  size: tuple[int, int] | None = None, prior: np.ndarray | None = None,
                  expected: np.ndarray | None = None) -> SideFeatures:
    """Segment one rectified BGR image (H, W, 3) and find its shaft lines, as the segment and
    features stages do (`segmenter.segment(..., prior=prior)`, `shaft_lines(mask, **hough,
    expected=expected)`); prior: (H, W) uint8, the silhouette of theta_obs (segment.prior);
    expected: (2, 2) its projected shaft edges (features.prior); size: (width, height) to
    area-resize the mask to as well (`resize_mask`)."""
    m = segmenter.segment(image, side, int(pair_index), prior=prior)
    r = shaft_lines(m, **hough, expected=expected)
    small = None if size is None else resize_mask(m, *size)
    return SideFeatures(m, np.asarray(r.lines, np.float64).reshape(2, 2), bool(r.valid), small)


def frame_batch(masks: np.ndarray, keypoints: np.ndarray, keypoint_conf: np.ndarray, lines: np.ndarray,
                lines_valid: np.ndarray, theta_obs: np.ndarray, camera: StereoCamera, width: int, height: int,
                min_conf: float = 0.0) -> FrameBatch:
    """The model's FrameBatch of N frames of one calibration set.

    masks: (N, 2, height, width) uint8 0..255 (already at the model's size, `resize_mask`);
    keypoints: (N, 2, K, 2) and lines (N, 2, 2, 2) in pixels of `camera` (full resolution);
    keypoint_conf: (N, 2, K); lines_valid: (N, 2); theta_obs: (N, 10)."""
    conf = torch.as_tensor(np.asarray(keypoint_conf, np.float32))
    return FrameBatch(
        masks=torch.as_tensor(masks, dtype=torch.float32) / 255.0,
        keypoints=torch.as_tensor(np.asarray(keypoints, np.float32)),
        lines=torch.as_tensor(np.asarray(lines, np.float32)),
        theta_obs=torch.as_tensor(np.asarray(theta_obs, np.float32)),
        camera=camera.resized(width, height),
        keypoint_weights=(conf > min_conf).float(),
        lines_valid=torch.as_tensor(np.asarray(lines_valid, bool)),
        theta_true=None,
        feature_camera=camera,
    )


def pair_batch(features: PairFeatures, keypoints: np.ndarray, keypoint_conf: np.ndarray, theta_obs: np.ndarray,
               camera: StereoCamera, width: int, height: int) -> FrameBatch:
    """The FrameBatch of one pair (B = 1): keypoints (2, K, 2) rectified px (NaN: none),
    keypoint_conf (2, K), theta_obs (10,)."""
    small = features.small
    if small is None or small.shape[1:] != (height, width):
        small = np.stack([resize_mask(m, width, height) for m in features.masks])
    return frame_batch(small[None], np.asarray(keypoints)[None], np.asarray(keypoint_conf)[None], features.lines[None],
                       features.lines_valid[None], np.asarray(theta_obs)[None], camera, width, height)
