"""Raw <-> rectified pixels of one calibrated camera: dense remap tables and sparse points (OpenCV).

The model is OpenCV's pinhole camera with distortion (``plumb_bob`` = k1, k2, p1, p2, k3;
``rational_polynomial`` adds k4, k5, k6), the one ROS camera_calibration writes into
sensor_msgs/CameraInfo: a raw pixel is K(distort(x)) for the normalized point x of a ray in the raw
camera frame; the rectified pixel of the same ray is P[:, :3] @ (R @ ray) (OpenCV docs,
``initUndistortRectifyMap`` and ``undistortPoints``).

Pixel convention: pixel centres at integer coordinates (OpenCV, ROS), points as (x, y) = (u, v).
These are pure functions of a CameraCalibration; StereoCalibration caches the dense maps.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from dvrkds.errors import CalibrationError

#: the names of params.yaml rectify.interpolation -> OpenCV remap flags
INTERPOLATION = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST, "cubic": cv2.INTER_CUBIC, "area": cv2.INTER_AREA}

if TYPE_CHECKING:
    from dvrkds.camera.types import CameraCalibration

# Iterative undistortion: tight enough that raw -> rectified -> raw closes to ~1e-9 px.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)



def read_only(*arrays: Any) -> tuple:
    """The arguments as a tuple, each numpy array among them made read-only (they are cached)."""
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.setflags(write=False)
    return tuple(arrays)


def as_points(points: Any) -> np.ndarray:
    """(..., 2) array-like -> (N, 2) float64."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim < 1 or pts.shape[-1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
    return pts.reshape(-1, 2)


def rectification_maps(cam: CameraCalibration, map_type: int = cv2.CV_32FC1) -> tuple[np.ndarray, np.ndarray]:
    """Maps from the rectified image to the raw one, for ``cv2.remap(raw, map1, map2, ...)``.

    Built with ``cv2.initUndistortRectifyMap(K, D, R, P[:, :3], (width, height), map_type)``:
    for every rectified pixel (u, v), where it falls in the raw image.

    Args:
        map_type: ``cv2.CV_32FC1`` (exact) -> map1 = x (H, W) float32, map2 = y (H, W) float32; or
            ``cv2.CV_16SC2`` (fast fixed point) -> map1 (H, W, 2) int16 integer coordinates, map2
            (H, W) uint16 interpolation-table indices (1/32 px); or ``cv2.CV_32FC2`` -> map1
            (H, W, 2) float32 (x, y), map2 empty.
    """
    if map_type not in (cv2.CV_32FC1, cv2.CV_16SC2, cv2.CV_32FC2):
        raise ValueError("map_type must be cv2.CV_32FC1, cv2.CV_32FC2 or cv2.CV_16SC2")
    return cv2.initUndistortRectifyMap(cam.K, cam.D, cam.R, cam.P[:, :3], cam.size, map_type)


def reduced_rectification_maps(cam: CameraCalibration, k: int, map_type: int = cv2.CV_32FC1) -> tuple[np.ndarray, np.ndarray]:
    """`rectification_maps` between the raw and the rectified image both at 1/k of their size
    (W // k x H // k; W and H multiples of k): for a raw image decoded at 1/k (libjpeg's DCT scaling,
    ``cv2.IMREAD_REDUCED_COLOR_k``) or area-resized, straight to the rectified image at 1/k, as if
    the camera had k times larger pixels (x' + 0.5 = (x + 0.5) / k, as cv2.resize maps pixel centres)."""
    if k < 1 or cam.width % k or cam.height % k:
        raise ValueError(f"k must be a whole divisor of the image size {cam.width}x{cam.height}, got {k}")
    if map_type not in (cv2.CV_32FC1, cv2.CV_16SC2, cv2.CV_32FC2):
        raise ValueError("map_type must be cv2.CV_32FC1, cv2.CV_32FC2 or cv2.CV_16SC2")
    to_reduced = np.array([[1 / k, 0, 0.5 / k - 0.5], [0, 1 / k, 0.5 / k - 0.5], [0, 0, 1]])
    K, P = to_reduced @ cam.K, to_reduced @ cam.P[:, :3]
    return cv2.initUndistortRectifyMap(K, cam.D, cam.R, P, (cam.width // k, cam.height // k), map_type)


def distortion_maps(cam: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Maps from the raw image to the rectified one, for rendering raw (distorted) images.

    For every raw pixel (u, v), where it falls in the rectified image: ``cv2.undistortPoints(grid,
    K, D, R=R, P=P)`` on the full pixel grid (iterated to ~1e-9 px; it agrees with
    ``cv2.initInverseRectificationMap`` to ~1e-4 px). Render a raw image from a rectified one with
    ``cv2.remap(rectified, map1, map2, cv2.INTER_LINEAR)``.

    Returns:
        map1 = x (H, W) float32 and map2 = y (H, W) float32, in rectified pixels
        (``cv2.convertMaps(map1, map2, cv2.CV_16SC2)`` gives the fast fixed-point pair).
    """
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    raw = np.stack((u, v), axis=-1).reshape(-1, 1, 2)
    rect = cv2.undistortPoints(raw, cam.K, cam.D, R=cam.R, P=cam.P, criteria=UNDISTORT_CRITERIA)
    rect = rect.reshape(cam.height, cam.width, 2).astype(np.float32)
    return np.ascontiguousarray(rect[..., 0]), np.ascontiguousarray(rect[..., 1])


def rectify_points(cam: CameraCalibration, points: Any) -> np.ndarray:
    """(N, 2) raw (distorted) pixels -> (N, 2) float64 rectified pixels (``cv2.undistortPoints``
    with R and P, iterated to ~1e-9 px)."""
    pts = as_points(points)
    if len(pts) == 0:
        return np.zeros((0, 2))
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), cam.K, cam.D, R=cam.R, P=cam.P, criteria=UNDISTORT_CRITERIA)
    return out.reshape(-1, 2).astype(np.float64)


def distort_points(cam: CameraCalibration, points: Any) -> np.ndarray:
    """(N, 2) rectified pixels -> (N, 2) float64 raw (distorted) pixels; the inverse of rectify_points.

    The ray ``inv(P[:, :3]) @ [u, v, 1]`` in the rectified frame is rotated into the raw camera
    frame by ``R.T`` and projected with K and D by ``cv2.projectPoints``.
    """
    pts = as_points(points)
    if len(pts) == 0:
        return np.zeros((0, 2))
    homog = np.concatenate((pts, np.ones((len(pts), 1))), axis=1)  # (N, 3)
    rays_rect = np.linalg.solve(cam.P[:, :3], homog.T).T  # (N, 3), z = 1
    rays_raw = rays_rect @ cam.R  # (R.T @ ray) for each row
    out, _ = cv2.projectPoints(rays_raw.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
    return out.reshape(-1, 2).astype(np.float64)


def project_raw(cam: CameraCalibration, points_rect_left: Any) -> np.ndarray:
    """(N, 3) points in the rectified left camera frame (m) -> (N, 2) raw (distorted) pixels of `cam`.

    The rectified frame of `cam` is the left one shifted by -P[0, 3] / P[0, 0] along x (the right
    camera sits at +baseline), then rotated into the raw frame by ``R.T``.
    """
    X = np.asarray(points_rect_left, dtype=np.float64).reshape(-1, 3)
    P = cam.P
    t = np.array([P[0, 3] / P[0, 0], P[1, 3] / P[1, 1], 0.0])
    Xraw = (X + t) @ cam.R  # R.T @ x for each row
    out, _ = cv2.projectPoints(Xraw.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
    return out.reshape(-1, 2).astype(np.float64)


def check_image(cam: CameraCalibration, image: np.ndarray, side: str) -> None:
    """Raise CalibrationError unless `image` is (H, W) or (H, W, C) of the camera's size."""
    if image.ndim not in (2, 3) or image.shape[:2] != (cam.height, cam.width):
        raise CalibrationError(
            f"image of shape {tuple(image.shape)} does not match the {side} calibration "
            f"'{cam.camera_name}' ({cam.width}x{cam.height})"
        )
