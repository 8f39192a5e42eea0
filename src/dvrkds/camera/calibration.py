"""Stereo calibration files (ROS camera_calibration YAML pairs, OpenCV stereo files) and rectification.

Two file forms are read and written:

* A ROS pair: one YAML per camera (``left.yaml``, ``right.yaml``) in the layout that ROS
  ``camera_calibration`` writes and the dVRK documents: ``image_width``, ``image_height``,
  ``camera_name``, ``camera_matrix`` {rows, cols, data} (K, raw intrinsics), ``distortion_model``
  (``plumb_bob``), ``distortion_coefficients`` (D), ``rectification_matrix`` (R, raw camera ->
  rectified camera rotation) and ``projection_matrix`` (P, 3x4, rectified; the right camera has
  ``P[0, 3] = -fx * baseline``).
* An OpenCV stereo calibration: ``K1, D1, K2, D2, R, T`` and the image size, as ``cv2.FileStorage``
  writes it (``%YAML:1.0`` and ``!!opencv-matrix`` nodes; the JSON form and plain YAML lists are
  accepted too). ``R, T`` take points from the raw left camera frame to the raw right one
  (``p_right = R @ p_left + T``), as ``cv2.stereoCalibrate`` returns them. The rectified pair is made
  with ``cv2.stereoRectify(..., flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)``, as ROS
  ``camera_calibration`` does, so an OpenCV file converts to the same ROS pair.

Files are parsed with ``yaml.safe_load`` (a SafeLoader subclass that only knows the
``!!opencv-matrix`` tag); every problem is a one-line :class:`~dvrkds.errors.CalibrationError`
naming the file and the field.

Pixel convention: pixel centres at integer coordinates (OpenCV, ROS), points as (x, y) = (u, v).
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import cv2
import numpy as np
import yaml

from dvrkds.camera.model import StereoCamera
from dvrkds.errors import CalibrationError

__all__ = [
    "CameraCalibration",
    "StereoCalibration",
    "OpenCVStereoCalibration",
    "DVRK_SD_SIZE",
    "DVRK_SD_LEFT_INTRINSICS",
    "DVRK_SD_RIGHT_INTRINSICS",
    "DVRK_SD_LEFT_DISTORTION",
    "DVRK_SD_RIGHT_DISTORTION",
    "DVRK_SD_ROTVEC_RIGHT_LEFT",
    "DVRK_SD_T_RIGHT_LEFT",
    "ROTATION_TOLERANCE",
    "camera_from_ros_dict",
    "read_ros_camera",
    "write_ros_camera",
    "read_ros_stereo",
    "write_ros_stereo",
    "read_opencv_stereo",
    "write_opencv_stereo",
    "load_stereo_calibration",
    "describe",
    "stereo_calibration_from_opencv",
    "stereo_calibration_from_physical",
]

# |R^T R - I| (max abs entry) and |det R - 1| above which a rectification matrix is rejected.
ROTATION_TOLERANCE = 1e-4
# Relative tolerance for "the two rectified cameras share one K" and "left P[0, 3] is zero".
_PAIR_RTOL = 1e-4

SUPPORTED_DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")
# Coefficient counts OpenCV's pinhole model accepts (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]).
_OPENCV_DIST_LENGTHS = (4, 5, 8, 12, 14)

# Iterative undistortion: tight enough that raw -> rectified -> raw closes to ~1e-9 px.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)

# --- Defaults of a simulated classic dVRK SD stereo endoscope (REFERENCE.md sections 2 and 4) ---
# 640x480; raw intrinsics chosen so that the rectified focal length is about 878.7 px; baseline
# |T| = 5.513 mm, so the right camera's P[0, 3] = -f * B = -4.84 (a real dVRK SD calibration has
# f = 878.74 px, P[0, 3] = -4.8445). Distortion: mild barrel (k1 = -0.2, k2 = 0.1) with small
# tangential terms, typical of a narrow-field (about 40 deg horizontal) endoscope channel; the two
# channels differ slightly, and the right one is turned by about 0.7 deg (mostly toe-in about y).
DVRK_SD_SIZE = (640, 480)
DVRK_SD_LEFT_INTRINSICS = (876.25, 876.85, 318.4, 243.1)  # fx, fy, cx, cy (px)
DVRK_SD_RIGHT_INTRINSICS = (877.45, 877.75, 322.9, 238.7)
DVRK_SD_LEFT_DISTORTION = (-0.20, 0.10, 0.0005, -0.0003, 0.0)  # k1, k2, p1, p2, k3
DVRK_SD_RIGHT_DISTORTION = (-0.21, 0.12, -0.0004, 0.0002, 0.0)
DVRK_SD_ROTVEC_RIGHT_LEFT = (0.003, -0.012, 0.002)  # rotation vector (rad) of R_right_left
_T_DIR = np.array([-1.0, 0.0054, 0.0030])
DVRK_SD_T_RIGHT_LEFT = tuple(float(x) for x in 0.005513 * _T_DIR / np.linalg.norm(_T_DIR))  # m

_ROS_FIELDS = (
    "image_width",
    "image_height",
    "camera_matrix",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
)


def _read_only(*arrays: Any) -> tuple:
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.setflags(write=False)
    return tuple(arrays)


def _check_side(side: str) -> None:
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")


def _as_points(points: Any) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim < 1 or pts.shape[-1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
    return pts.reshape(-1, 2)


# =====================================================================================
# Dataclasses
# =====================================================================================


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """One camera of a ROS stereo calibration (the fields of sensor_msgs/CameraInfo).

    Attributes:
        width, height: raw image size in pixels (the rectified image has the same size).
        camera_name: the ROS camera name (e.g. ``jhu_daVinci_left``).
        K: (3, 3) raw intrinsic matrix.
        D: (n,) distortion coefficients in OpenCV order (k1, k2, p1, p2, k3 for plumb_bob).
        R: (3, 3) rectification rotation, raw camera frame -> rectified camera frame.
        P: (3, 4) rectified projection matrix (``P[0, 3] = -fx * baseline`` for the right camera).
        distortion_model: ``plumb_bob`` (5 coefficients) or ``rational_polynomial`` (8).

    Flat arrays (as in a CameraInfo message: k (9,), r (9,), p (12,)) are reshaped on construction.
    Construction checks shapes only; :meth:`validate` checks the values.
    """

    width: int
    height: int
    camera_name: str
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        def arr(name: str, shape: tuple[int, ...]) -> np.ndarray:
            a = np.array(getattr(self, name), dtype=np.float64)
            if a.size != int(np.prod(shape)):
                raise ValueError(f"{name} must have {int(np.prod(shape))} values (shape {shape}), got shape {a.shape}")
            a = a.reshape(shape)
            a.setflags(write=False)
            return a

        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "camera_name", str(self.camera_name))
        object.__setattr__(self, "distortion_model", str(self.distortion_model))
        object.__setattr__(self, "K", arr("K", (3, 3)))
        object.__setattr__(self, "R", arr("R", (3, 3)))
        object.__setattr__(self, "P", arr("P", (3, 4)))
        d = np.array(self.D, dtype=np.float64).reshape(-1)
        d.setflags(write=False)
        object.__setattr__(self, "D", d)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels, as OpenCV takes image sizes."""
        return (self.width, self.height)

    def validate(self, source: str = "calibration") -> "CameraCalibration":
        """Check the values; raise CalibrationError('<source>: ...') naming the field. Returns self."""
        _validate_camera(self, source)
        return self

    def allclose(self, other: "CameraCalibration", rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        """True when sizes, names, models agree and K, D, R, P are equal within tolerance."""
        return (
            self.size == other.size
            and self.camera_name == other.camera_name
            and self.distortion_model == other.distortion_model
            and self.D.shape == other.D.shape
            and all(
                np.allclose(getattr(self, n), getattr(other, n), rtol=rtol, atol=atol) for n in ("K", "D", "R", "P")
            )
        )

    def to_ros_dict(self) -> dict[str, Any]:
        """The YAML mapping ROS camera_calibration writes (plain Python types, field order kept)."""

        def mat(a: np.ndarray, rows: int, cols: int) -> dict[str, Any]:
            return {"rows": rows, "cols": cols, "data": [float(x) for x in a.reshape(-1)]}

        return {
            "image_width": self.width,
            "image_height": self.height,
            "camera_name": self.camera_name,
            "camera_matrix": mat(self.K, 3, 3),
            "distortion_model": self.distortion_model,
            "distortion_coefficients": mat(self.D, 1, self.D.size),
            "rectification_matrix": mat(self.R, 3, 3),
            "projection_matrix": mat(self.P, 3, 4),
        }

    def to_ros_yaml(self, ros_precision: bool = False) -> str:
        """The file text, in exactly the layout of ROS camera_calibration's ``yaml()``.

        Args:
            ros_precision: round as camera_calibration does (K and P to 5 decimals, R to 8, D with
                ``%8f``); by default every number is written at full precision (exact round trip).
        """
        return _format_ros_yaml(self, ros_precision)


@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A ROS stereo calibration pair: rectified, left camera as reference, right camera at +x.

    Rectification maps are built on first use and cached on the instance.
    """

    left: CameraCalibration
    right: CameraCalibration
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    # ---- the rectified pair -------------------------------------------------------------

    def camera(self, side: str) -> CameraCalibration:
        """The CameraCalibration of 'left' or 'right'."""
        _check_side(side)
        return self.left if side == "left" else self.right

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.left.size

    @property
    def width(self) -> int:
        return self.left.width

    @property
    def height(self) -> int:
        return self.left.height

    @property
    def fx(self) -> float:
        """Rectified focal length along x (px): left P[0, 0]."""
        return float(self.left.P[0, 0])

    @property
    def fy(self) -> float:
        """Rectified focal length along y (px): left P[1, 1]."""
        return float(self.left.P[1, 1])

    @property
    def focal_length(self) -> float:
        """Rectified focal length (px), fx of the left projection matrix."""
        return self.fx

    @property
    def principal_point(self) -> tuple[float, float]:
        """Rectified principal point (cx, cy) in pixels: left P[0, 2], P[1, 2]."""
        return (float(self.left.P[0, 2]), float(self.left.P[1, 2]))

    @property
    def baseline(self) -> float:
        """Baseline (m): -P_right[0, 3] / P_right[0, 0]."""
        return float(-self.right.P[0, 3] / self.right.P[0, 0])

    def to_stereo_camera(self) -> StereoCamera:
        """The rectified pair as a StereoCamera (shared K from the left P, baseline from the right P)."""
        cx, cy = self.principal_point
        return StereoCamera(
            width=self.width, height=self.height, fx=self.fx, fy=self.fy, cx=cx, cy=cy, baseline=self.baseline
        )

    def validate(self, left_source: str = "left", right_source: str = "right") -> "StereoCalibration":
        """Check both cameras and that they form one rectified pair; raise CalibrationError. Returns self."""
        _validate_camera(self.left, left_source)
        _validate_camera(self.right, right_source)
        _validate_pair(self.left, self.right, left_source, right_source)
        return self

    def allclose(self, other: "StereoCalibration", rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        return self.left.allclose(other.left, rtol, atol) and self.right.allclose(other.right, rtol, atol)

    # ---- dense maps ---------------------------------------------------------------------

    def rectification_maps(self, side: str, map_type: int = cv2.CV_32FC1) -> tuple[np.ndarray, np.ndarray]:
        """Maps from the rectified image to the raw one, for ``cv2.remap(raw, map1, map2, ...)``.

        Built with ``cv2.initUndistortRectifyMap(K, D, R, P[:, :3], (width, height), map_type)``:
        for every rectified pixel (u, v), where it falls in the raw image.

        Args:
            side: 'left' or 'right'.
            map_type: ``cv2.CV_32FC1`` (default, exact) -> map1 = x (H, W) float32, map2 = y (H, W)
                float32; or ``cv2.CV_16SC2`` (fast fixed point) -> map1 (H, W, 2) int16 integer
                coordinates, map2 (H, W) uint16 interpolation-table indices (1/32 px); or
                ``cv2.CV_32FC2`` -> map1 (H, W, 2) float32 (x, y), map2 empty.
            The cached arrays are returned read-only.
        """
        _check_side(side)
        if map_type not in (cv2.CV_32FC1, cv2.CV_16SC2, cv2.CV_32FC2):
            raise ValueError("map_type must be cv2.CV_32FC1, cv2.CV_32FC2 or cv2.CV_16SC2")
        key = ("rectify", side, map_type)
        if key not in self._cache:
            cam = self.camera(side)
            m1, m2 = cv2.initUndistortRectifyMap(cam.K, cam.D, cam.R, cam.P[:, :3], cam.size, map_type)
            self._cache[key] = _read_only(m1, m2)
        return self._cache[key]

    def rectify_image(
        self,
        image: np.ndarray,
        side: str,
        interpolation: int = cv2.INTER_LINEAR,
        map_type: int = cv2.CV_32FC1,
    ) -> np.ndarray:
        """Rectify one raw image with ``cv2.remap`` and the cached maps.

        Args:
            image: (H, W) or (H, W, C) raw image of size (height, width).
            side: 'left' or 'right'.
            interpolation: cv2 interpolation flag.
            map_type: ``cv2.CV_32FC1`` or the faster ``cv2.CV_16SC2`` (see rectification_maps).

        Returns:
            (H, W[, C]) rectified image, same dtype; pixels that see nothing are 0.
        """
        self._check_image(image, side)
        m1, m2 = self.rectification_maps(side, map_type)
        return cv2.remap(image, m1, m2, interpolation, borderMode=cv2.BORDER_CONSTANT)

    def distortion_maps(self, side: str, map_type: int = cv2.CV_32FC1) -> tuple[np.ndarray, np.ndarray]:
        """Maps from the raw image to the rectified one, for rendering raw (distorted) images.

        For every raw pixel (u, v), where it falls in the rectified image, computed with
        ``cv2.undistortPoints(grid, K, D, R=R, P=P)`` on the full pixel grid (iterated to ~1e-9 px;
        it agrees with ``cv2.initInverseRectificationMap`` to ~1e-4 px). Render a raw image from a
        rectified one with ``cv2.remap(rectified, map1, map2, cv2.INTER_LINEAR)`` (or use
        :meth:`distort_image`).

        Args:
            side: 'left' or 'right'.
            map_type: ``cv2.CV_32FC1`` -> map1 = x (H, W) float32, map2 = y (H, W) float32, in
                rectified pixels; ``cv2.CV_16SC2`` -> the fixed-point pair of ``cv2.convertMaps``.
        """
        _check_side(side)
        if map_type not in (cv2.CV_32FC1, cv2.CV_16SC2):
            raise ValueError("map_type must be cv2.CV_32FC1 or cv2.CV_16SC2")
        key = ("distort", side, map_type)
        if key not in self._cache:
            if map_type == cv2.CV_32FC1:
                cam = self.camera(side)
                u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
                raw = np.stack((u, v), axis=-1).reshape(-1, 1, 2)
                rect = cv2.undistortPoints(raw, cam.K, cam.D, R=cam.R, P=cam.P, criteria=_UNDISTORT_CRITERIA)
                rect = rect.reshape(cam.height, cam.width, 2).astype(np.float32)
                self._cache[key] = _read_only(np.ascontiguousarray(rect[..., 0]), np.ascontiguousarray(rect[..., 1]))
            else:
                fx, fy = self.distortion_maps(side, cv2.CV_32FC1)
                self._cache[key] = _read_only(*cv2.convertMaps(fx, fy, cv2.CV_16SC2))
        return self._cache[key]

    def distort_image(
        self,
        rectified: np.ndarray,
        side: str,
        interpolation: int = cv2.INTER_LINEAR,
        map_type: int = cv2.CV_32FC1,
    ) -> np.ndarray:
        """Render the raw (distorted, unrectified) image from a rectified one with ``cv2.remap``.

        Args:
            rectified: (H, W) or (H, W, C) rectified image of size (height, width).
            side: 'left' or 'right'.

        Returns:
            (H, W[, C]) raw image, same dtype; raw pixels that see outside the rectified image are 0.
        """
        self._check_image(rectified, side)
        m1, m2 = self.distortion_maps(side, map_type)
        return cv2.remap(rectified, m1, m2, interpolation, borderMode=cv2.BORDER_CONSTANT)

    # ---- sparse points ------------------------------------------------------------------

    def rectify_points(self, points: Any, side: str) -> np.ndarray:
        """Raw (distorted) pixels -> rectified pixels, via ``cv2.undistortPoints(..., R=R, P=P)``.

        Args:
            points: (N, 2) raw pixel coordinates (x, y).
            side: 'left' or 'right'.

        Returns:
            (N, 2) float64 rectified pixel coordinates.
        """
        _check_side(side)
        pts = _as_points(points)
        if len(pts) == 0:
            return np.zeros((0, 2))
        cam = self.camera(side)
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), cam.K, cam.D, R=cam.R, P=cam.P, criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2).astype(np.float64)

    def distort_points(self, points: Any, side: str) -> np.ndarray:
        """Rectified pixels -> raw (distorted) pixels; the inverse of :meth:`rectify_points`.

        The ray ``inv(P[:, :3]) @ [u, v, 1]`` in the rectified frame is rotated into the raw camera
        frame by ``R.T`` and projected with K and D by ``cv2.projectPoints``.

        Args:
            points: (N, 2) rectified pixel coordinates (x, y).
            side: 'left' or 'right'.

        Returns:
            (N, 2) float64 raw pixel coordinates.
        """
        _check_side(side)
        pts = _as_points(points)
        if len(pts) == 0:
            return np.zeros((0, 2))
        cam = self.camera(side)
        homog = np.concatenate((pts, np.ones((len(pts), 1))), axis=1)  # (N, 3)
        rays_rect = np.linalg.solve(cam.P[:, :3], homog.T).T  # (N, 3), z = 1
        rays_raw = rays_rect @ cam.R  # (R.T @ ray) for each row
        out, _ = cv2.projectPoints(rays_raw.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
        return out.reshape(-1, 2).astype(np.float64)

    def project_raw(self, points_rect_left: Any, side: str) -> np.ndarray:
        """Project 3-D points given in the rectified left camera frame into a raw image.

        Args:
            points_rect_left: (N, 3) points in the rectified left camera frame (``cam``, m).
            side: 'left' or 'right'.

        Returns:
            (N, 2) raw (distorted) pixel coordinates.
        """
        _check_side(side)
        X = np.asarray(points_rect_left, dtype=np.float64).reshape(-1, 3)
        cam = self.camera(side)
        P = cam.P
        # Rectified camera frame of this side: the right one sits at +baseline along x.
        t = np.array([P[0, 3] / P[0, 0], P[1, 3] / P[1, 1], 0.0])
        Xs = X + t
        Xraw = Xs @ cam.R  # R.T @ x for each row
        out, _ = cv2.projectPoints(Xraw.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
        return out.reshape(-1, 2).astype(np.float64)

    def _check_image(self, image: np.ndarray, side: str) -> None:
        cam = self.camera(side)
        if image.ndim not in (2, 3) or image.shape[:2] != (cam.height, cam.width):
            raise CalibrationError(
                f"image of shape {tuple(image.shape)} does not match the {side} calibration "
                f"'{cam.camera_name}' ({cam.width}x{cam.height})"
            )


@dataclass(frozen=True, eq=False)
class OpenCVStereoCalibration:
    """An OpenCV stereo calibration (the output of ``cv2.stereoCalibrate``), raw cameras.

    Attributes:
        width, height: image size in pixels.
        K1, K2: (3, 3) raw intrinsics of the left (1) and right (2) cameras.
        D1, D2: (n,) distortion coefficients (OpenCV order).
        R: (3, 3) and T: (3,) take points from the raw left camera frame to the raw right camera
            frame: ``p_right = R @ p_left + T`` (so T is about (-baseline, 0, 0), in the file's unit).
    """

    width: int
    height: int
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (("K1", (3, 3)), ("K2", (3, 3)), ("R", (3, 3)), ("T", (3,))):
            a = np.array(getattr(self, name), dtype=np.float64)
            if a.size != int(np.prod(shape)):
                raise ValueError(f"{name} must have {int(np.prod(shape))} values, got shape {a.shape}")
            object.__setattr__(self, name, a.reshape(shape))
        for name in ("D1", "D2"):
            object.__setattr__(self, name, np.array(getattr(self, name), dtype=np.float64).reshape(-1))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def rectify(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``cv2.stereoRectify`` with CALIB_ZERO_DISPARITY and alpha 0 -> (R1, R2, P1, P2, Q)."""
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            self.K1,
            self.D1,
            self.K2,
            self.D2,
            self.size,
            self.R,
            self.T.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY,
            alpha=0.0,
        )
        return R1, R2, P1, P2, Q

    def to_stereo_calibration(self, left_name: str = "left", right_name: str = "right") -> StereoCalibration:
        """The ROS pair (K, D, R, P per camera) that ROS camera_calibration would write."""
        R1, R2, P1, P2, _ = self.rectify()
        D1, D2 = _ros_distortion(self.D1), _ros_distortion(self.D2)
        left = CameraCalibration(self.width, self.height, left_name, self.K1, D1, R1, P1, _dist_model(D1))
        right = CameraCalibration(self.width, self.height, right_name, self.K2, D2, R2, P2, _dist_model(D2))
        return StereoCalibration(left, right)


def _ros_distortion(D: np.ndarray) -> np.ndarray:
    """ROS plumb_bob has 5 coefficients: a 4-coefficient OpenCV model gets k3 = 0 (the same model)."""
    D = np.asarray(D, dtype=np.float64).reshape(-1)
    return np.concatenate((D, [0.0])) if D.size == 4 else D


def _dist_model(D: np.ndarray) -> str:
    return "rational_polynomial" if np.asarray(D).size > 5 else "plumb_bob"


# =====================================================================================
# Constructors
# =====================================================================================


def stereo_calibration_from_opencv(
    K1: Any,
    D1: Any,
    K2: Any,
    D2: Any,
    R: Any,
    T: Any,
    image_size: tuple[int, int],
    left_name: str = "left",
    right_name: str = "right",
) -> StereoCalibration:
    """The ROS pair from an OpenCV stereo calibration (see OpenCVStereoCalibration for R, T).

    Args:
        K1, K2: (3, 3); D1, D2: (n,); R: (3, 3); T: (3,); image_size: (width, height).
    """
    w, h = image_size
    return OpenCVStereoCalibration(w, h, K1, D1, K2, D2, R, T).to_stereo_calibration(left_name, right_name)


def stereo_calibration_from_physical(
    width: int = DVRK_SD_SIZE[0],
    height: int = DVRK_SD_SIZE[1],
    left_intrinsics: Sequence[float] = DVRK_SD_LEFT_INTRINSICS,
    right_intrinsics: Sequence[float] = DVRK_SD_RIGHT_INTRINSICS,
    left_distortion: Sequence[float] = DVRK_SD_LEFT_DISTORTION,
    right_distortion: Sequence[float] = DVRK_SD_RIGHT_DISTORTION,
    R_right_left: Any = None,
    t_right_left: Any = None,
    left_name: str = "left",
    right_name: str = "right",
) -> StereoCalibration:
    """A realistic ROS pair from physical camera parameters (for the simulator).

    The defaults are a classic dVRK SD endoscope: 640x480, rectified focal length about 878.7 px,
    baseline 5.513 mm (right P[0, 3] about -4.84), mild barrel distortion (k1 = -0.2, k2 = 0.1).

    Args:
        width, height: image size (px).
        left_intrinsics, right_intrinsics: (fx, fy, cx, cy) of each raw camera (px).
        left_distortion, right_distortion: (k1, k2, p1, p2, k3) of each raw camera (plumb_bob).
        R_right_left: (3, 3) rotation and t_right_left: (3,) translation (m) taking points from the
            raw left camera frame to the raw right one, ``p_right = R @ p_left + t`` (OpenCV's R, T:
            a right camera at +B along x has t = (-B, 0, 0)). Defaults: a 0.7 deg turn
            (DVRK_SD_ROTVEC_RIGHT_LEFT) and DVRK_SD_T_RIGHT_LEFT (|t| = 5.513 mm).
        left_name, right_name: camera_name of each file.

    Returns:
        The StereoCalibration made by ``cv2.stereoRectify`` (CALIB_ZERO_DISPARITY, alpha 0); its
        rectified baseline equals |t_right_left|.
    """

    def K_of(intr: Sequence[float]) -> np.ndarray:
        fx, fy, cx, cy = (float(x) for x in intr)
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    if R_right_left is None:
        R_right_left, _ = cv2.Rodrigues(np.array(DVRK_SD_ROTVEC_RIGHT_LEFT, dtype=np.float64))
    if t_right_left is None:
        t_right_left = DVRK_SD_T_RIGHT_LEFT
    stereo = stereo_calibration_from_opencv(
        K_of(left_intrinsics),
        np.asarray(left_distortion, dtype=np.float64),
        K_of(right_intrinsics),
        np.asarray(right_distortion, dtype=np.float64),
        np.asarray(R_right_left, dtype=np.float64),
        np.asarray(t_right_left, dtype=np.float64),
        (width, height),
        left_name,
        right_name,
    )
    return stereo.validate("physical left camera", "physical right camera")


# =====================================================================================
# Validation
# =====================================================================================


def _validate_camera(cam: CameraCalibration, source: str) -> None:
    if cam.width <= 0 or cam.height <= 0:
        bad = "image_width" if cam.width <= 0 else "image_height"
        raise CalibrationError(f"{source}: field '{bad}' must be a positive integer, got {getattr(cam, bad[6:])}")
    for name, field_name in (("K", "camera_matrix"), ("D", "distortion_coefficients"),
                             ("R", "rectification_matrix"), ("P", "projection_matrix")):
        if not np.all(np.isfinite(getattr(cam, name))):
            raise CalibrationError(f"{source}: field '{field_name}' holds a non-finite value")
    if cam.distortion_model not in SUPPORTED_DISTORTION_MODELS:
        raise CalibrationError(
            f"{source}: field 'distortion_model' is '{cam.distortion_model}'; supported: "
            + ", ".join(SUPPORTED_DISTORTION_MODELS)
        )
    if cam.D.size not in _OPENCV_DIST_LENGTHS:
        raise CalibrationError(
            f"{source}: field 'distortion_coefficients' has {cam.D.size} values; "
            "expected 5 (plumb_bob) or 8 (rational_polynomial); OpenCV also takes 4, 12 or 14"
        )
    K, P, R = cam.K, cam.P, cam.R
    for field_name, fx, fy in (("camera_matrix", K[0, 0], K[1, 1]), ("projection_matrix", P[0, 0], P[1, 1])):
        if not (fx > 0 and fy > 0):
            raise CalibrationError(
                f"{source}: field '{field_name}' has a non-positive focal length (fx={fx:g}, fy={fy:g})"
            )
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-6) or abs(K[1, 0]) > 1e-9:
        raise CalibrationError(f"{source}: field 'camera_matrix' is not an intrinsic matrix (last row must be 0 0 1)")
    if not np.allclose(P[2], [0.0, 0.0, 1.0, 0.0], atol=1e-6) or abs(P[1, 0]) > 1e-9:
        raise CalibrationError(
            f"{source}: field 'projection_matrix' is not a rectified projection matrix (last row must be 0 0 1 0)"
        )
    ortho = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if ortho > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
        raise CalibrationError(
            f"{source}: field 'rectification_matrix' is not a rotation "
            f"(max |R^T R - I| = {ortho:.2g}, det = {det:.6g}; tolerance {ROTATION_TOLERANCE:g})"
        )


def _validate_pair(left: CameraCalibration, right: CameraCalibration, lsrc: str, rsrc: str) -> None:
    if left.size != right.size:
        raise CalibrationError(
            f"{rsrc}: fields 'image_width', 'image_height' give {right.width}x{right.height} "
            f"but {lsrc} gives {left.width}x{left.height}"
        )
    scale = float(left.P[0, 0])
    if abs(left.P[0, 3]) > _PAIR_RTOL * scale or abs(left.P[1, 3]) > _PAIR_RTOL * scale:
        raise CalibrationError(
            f"{lsrc}: field 'projection_matrix' has P[0,3] = {left.P[0, 3]:g}, P[1,3] = {left.P[1, 3]:g}; "
            "the left camera of a pair must have zeros there"
        )
    if not np.allclose(right.P[:, :3], left.P[:, :3], rtol=_PAIR_RTOL, atol=_PAIR_RTOL * scale):
        raise CalibrationError(
            f"{rsrc}: field 'projection_matrix' has intrinsics P[:, :3] that differ from {lsrc}'s "
            "(not one rectified stereo pair)"
        )
    if abs(right.P[1, 3]) > _PAIR_RTOL * scale:
        raise CalibrationError(
            f"{rsrc}: field 'projection_matrix' has P[1,3] = {right.P[1, 3]:g}; only horizontal stereo is supported"
        )
    if not right.P[0, 3] < 0:
        raise CalibrationError(
            f"{rsrc}: field 'projection_matrix' has P[0,3] = {right.P[0, 3]:g}; the right camera needs "
            "P[0,3] = -fx * baseline < 0 (left and right swapped?)"
        )


# =====================================================================================
# ROS camera_calibration YAML
# =====================================================================================


def _load_yaml_mapping(path: Path, loader: type = yaml.SafeLoader, text_filter=None) -> dict:
    src = str(path)
    if not path.exists():
        raise CalibrationError(f"{src}: file not found")
    if not path.is_file():
        raise CalibrationError(f"{src}: not a file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{src}: cannot be read ({exc.__class__.__name__}: {exc})") from None
    if text_filter is not None:
        text = text_filter(text)
    try:
        if loader is yaml.SafeLoader:
            data = yaml.safe_load(text)
        else:
            data = yaml.load(text, Loader=loader)  # noqa: S506 - a yaml.SafeLoader subclass
    except yaml.YAMLError as exc:
        where = ""
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise CalibrationError(f"{src}: not valid YAML{where} ({problem})") from None
    if not isinstance(data, dict):
        kind = "empty" if data is None else type(data).__name__
        raise CalibrationError(f"{src}: not a YAML mapping (got {kind})")
    return data


def _ros_matrix(data: Mapping, name: str, src: str, shape: tuple[int, int] | None) -> np.ndarray:
    node = data[name]
    if not isinstance(node, dict) or not {"rows", "cols", "data"} <= set(node):
        raise CalibrationError(f"{src}: field '{name}' needs rows, cols and data")
    rows, cols, values = node["rows"], node["cols"], node["data"]
    if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in (rows, cols)):
        raise CalibrationError(f"{src}: field '{name}' rows and cols must be non-negative integers")
    if not isinstance(values, list):
        raise CalibrationError(f"{src}: field '{name}' data must be a list of numbers")
    if rows * cols != len(values):
        raise CalibrationError(
            f"{src}: field '{name}' has rows*cols = {rows}*{cols} = {rows * cols} but {len(values)} data values"
        )
    numbers = [_number(x) for x in values]
    if any(x is None for x in numbers):
        raise CalibrationError(f"{src}: field '{name}' data must be numbers")
    if shape is not None and (rows, cols) != shape:
        raise CalibrationError(f"{src}: field '{name}' must be {shape[0]}x{shape[1]}, got {rows}x{cols}")
    return np.array(numbers, dtype=np.float64).reshape(rows, cols)


def _number(x: Any) -> float | None:
    """A YAML value as a float: ints and floats, and strings such as '1e-05' that YAML 1.1 leaves as text."""
    if isinstance(x, bool):
        return None
    if isinstance(x, (int, float)):
        return float(x)
    if isinstance(x, str):
        try:
            return float(x)
        except ValueError:
            return None
    return None


def camera_from_ros_dict(data: Mapping, source: str = "calibration") -> CameraCalibration:
    """A validated CameraCalibration from a parsed ROS camera_calibration mapping.

    ``camera_name`` defaults to ``source``'s file stem and ``distortion_model`` to plumb_bob when
    absent (older writers omit them); every other field is required.
    """
    for name in _ROS_FIELDS:
        if name not in data:
            raise CalibrationError(f"{source}: missing field '{name}'")
    for name in ("image_width", "image_height"):
        v = data[name]
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise CalibrationError(f"{source}: field '{name}' must be a positive integer, got {v!r}")
    K = _ros_matrix(data, "camera_matrix", source, (3, 3))
    D = _ros_matrix(data, "distortion_coefficients", source, None).reshape(-1)
    R = _ros_matrix(data, "rectification_matrix", source, (3, 3))
    P = _ros_matrix(data, "projection_matrix", source, (3, 4))
    name = data.get("camera_name")
    if name is None:
        name = Path(source).stem
    model = data.get("distortion_model", "plumb_bob")
    if not isinstance(model, str):
        raise CalibrationError(f"{source}: field 'distortion_model' must be a string, got {model!r}")
    cam = CameraCalibration(data["image_width"], data["image_height"], str(name), K, D, R, P, model)
    _validate_camera(cam, source)
    return cam


def read_ros_camera(path: str | os.PathLike) -> CameraCalibration:
    """Read and validate one ROS camera_calibration YAML file (``yaml.safe_load``)."""
    path = Path(path)
    return camera_from_ros_dict(_load_yaml_mapping(path), str(path))


def _fmt(x: float) -> str:
    x = float(x)
    if x == 0.0:
        return "0."
    if x == int(x) and abs(x) < 1e15:
        return f"{int(x)}."
    text = repr(x)
    if "e" in text and "." not in text:
        # YAML 1.1 (PyYAML) reads "1e-05" as a string; "1.0e-05" is a float.
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _format_mat_full(a: np.ndarray) -> str:
    rows = [", ".join(_fmt(x) for x in row) for row in np.atleast_2d(a)]
    return "[" + ",\n         ".join(rows) + "]"


def _format_mat_ros(a: np.ndarray, precision: int) -> str:
    # ROS camera_calibration's format_mat, verbatim in behaviour.
    return "[%s]" % (
        np.array2string(a, precision=precision, suppress_small=True, separator=", ")
        .replace("[", "")
        .replace("]", "")
        .replace("\n", "\n        ")
    )


def _yaml_scalar(text: str) -> str:
    """``text`` as written plain (as camera_calibration does), quoted only where YAML would misread it."""
    try:
        plain_ok = bool(text) and "\n" not in text and yaml.safe_load(text) == text
    except yaml.YAMLError:
        plain_ok = False
    return text if plain_ok else "'" + text.replace("'", "''") + "'"


def _format_ros_yaml(cam: CameraCalibration, ros_precision: bool) -> str:
    if ros_precision:
        K, R, P = _format_mat_ros(cam.K, 5), _format_mat_ros(cam.R, 8), _format_mat_ros(cam.P, 5)
        D = "[%s]" % ", ".join("%8f" % x for x in cam.D.flat)
    else:
        K, R, P = _format_mat_full(cam.K), _format_mat_full(cam.R), _format_mat_full(cam.P)
        D = "[%s]" % ", ".join(_fmt(x) for x in cam.D.flat)
    name = _yaml_scalar(cam.camera_name)
    return "\n".join(
        [
            "image_width: %d" % cam.width,
            "image_height: %d" % cam.height,
            "camera_name: " + name,
            "camera_matrix:",
            "  rows: 3",
            "  cols: 3",
            "  data: " + K,
            "distortion_model: " + cam.distortion_model,
            "distortion_coefficients:",
            "  rows: 1",
            "  cols: %d" % cam.D.size,
            "  data: " + D,
            "rectification_matrix:",
            "  rows: 3",
            "  cols: 3",
            "  data: " + R,
            "projection_matrix:",
            "  rows: 3",
            "  cols: 4",
            "  data: " + P,
            "",
        ]
    )


def _atomic_write_texts(files: Sequence[tuple[Path, str]]) -> None:
    """Write every file to a temporary sibling, then rename all: nothing partial is left behind."""
    tmps: list[tuple[Path, Path]] = []
    try:
        for path, text in files:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            tmps.append((Path(tmp), path))
        for tmp, path in tmps:
            os.replace(tmp, path)
    finally:
        for tmp, _ in tmps:
            if tmp.exists():
                tmp.unlink()


def write_ros_camera(path: str | os.PathLike, camera: CameraCalibration, ros_precision: bool = False) -> Path:
    """Write one camera as a ROS camera_calibration YAML file (see CameraCalibration.to_ros_yaml)."""
    path = Path(path)
    _atomic_write_texts([(path, camera.to_ros_yaml(ros_precision))])
    return path


def read_ros_stereo(
    directory: str | os.PathLike, left: str = "left.yaml", right: str = "right.yaml"
) -> StereoCalibration:
    """Read and validate the ROS pair ``directory/left.yaml``, ``directory/right.yaml``."""
    directory = Path(directory)
    if not directory.exists():
        raise CalibrationError(f"{directory}: calibration directory not found")
    if not directory.is_dir():
        raise CalibrationError(f"{directory}: not a directory (expected one holding {left} and {right})")
    lpath, rpath = directory / left, directory / right
    lcam, rcam = read_ros_camera(lpath), read_ros_camera(rpath)
    _validate_pair(lcam, rcam, str(lpath), str(rpath))
    return StereoCalibration(lcam, rcam)


def write_ros_stereo(
    directory: str | os.PathLike,
    stereo: StereoCalibration,
    ros_precision: bool = False,
    left: str = "left.yaml",
    right: str = "right.yaml",
) -> tuple[Path, Path]:
    """Write the pair as ``directory/left.yaml`` and ``directory/right.yaml`` (both or neither)."""
    directory = Path(directory)
    lpath, rpath = directory / left, directory / right
    _atomic_write_texts(
        [(lpath, stereo.left.to_ros_yaml(ros_precision)), (rpath, stereo.right.to_ros_yaml(ros_precision))]
    )
    return lpath, rpath


# =====================================================================================
# OpenCV FileStorage stereo files
# =====================================================================================

_OPENCV_KEYS = {
    "K1": ("K1", "M1", "cameraMatrix1", "camera_matrix_1", "left_camera_matrix"),
    "D1": ("D1", "distCoeffs1", "dist_coeffs_1", "left_distortion"),
    "K2": ("K2", "M2", "cameraMatrix2", "camera_matrix_2", "right_camera_matrix"),
    "D2": ("D2", "distCoeffs2", "dist_coeffs_2", "right_distortion"),
    "R": ("R",),
    "T": ("T",),
}


class _OpenCVYamlLoader(yaml.SafeLoader):
    """SafeLoader that also reads cv2.FileStorage's ``!!opencv-matrix`` nodes (as plain mappings)."""


def _construct_opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    mapping = loader.construct_mapping(node, deep=True)
    mapping["__opencv_matrix__"] = True
    return mapping


_OpenCVYamlLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_opencv_matrix)
_OpenCVYamlLoader.add_constructor("!opencv-matrix", _construct_opencv_matrix)


def _strip_opencv_directive(text: str) -> str:
    # cv2.FileStorage writes "%YAML:1.0" (or "%YAML 1.0"), which PyYAML rejects; drop it.
    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        lines = lines[1:]
    return "\n".join(lines) + "\n"


def _opencv_matrix(value: Any, name: str, src: str, size: int | None) -> np.ndarray:
    if isinstance(value, dict):
        if not {"rows", "cols", "data"} <= set(value):
            raise CalibrationError(f"{src}: field '{name}' needs rows, cols and data")
        rows, cols, data = value["rows"], value["cols"], value["data"]
        if not isinstance(data, list):
            data = [data]
        if not all(isinstance(x, int) and not isinstance(x, bool) for x in (rows, cols)):
            raise CalibrationError(f"{src}: field '{name}' rows and cols must be integers")
        if rows * cols != len(data):
            raise CalibrationError(
                f"{src}: field '{name}' has rows*cols = {rows}*{cols} = {rows * cols} but {len(data)} data values"
            )
        flat = data
    elif isinstance(value, list):
        flat = list(np.asarray(value, dtype=object).reshape(-1)) if value and isinstance(value[0], list) else value
    else:
        raise CalibrationError(f"{src}: field '{name}' must be a matrix (rows, cols, data) or a list")
    numbers = [_number(x) for x in flat]
    if any(x is None for x in numbers):
        raise CalibrationError(f"{src}: field '{name}' data must be numbers")
    arr = np.array(numbers, dtype=np.float64)
    if size is not None and arr.size != size:
        raise CalibrationError(f"{src}: field '{name}' must have {size} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{src}: field '{name}' holds a non-finite value")
    return arr


def _opencv_size(data: Mapping, src: str, image_size: tuple[int, int] | None) -> tuple[int, int]:
    if image_size is not None:
        return int(image_size[0]), int(image_size[1])
    for wk, hk in (("image_width", "image_height"), ("width", "height"), ("imageWidth", "imageHeight")):
        if wk in data and hk in data:
            w, h = data[wk], data[hk]
            break
    else:
        for key in ("image_size", "imageSize", "size"):
            if key in data:
                v = data[key]
                if isinstance(v, dict) and "data" in v:
                    v = v["data"]
                if not (isinstance(v, list) and len(v) == 2):
                    raise CalibrationError(f"{src}: field '{key}' must be [width, height]")
                w, h = v
                break
        else:
            raise CalibrationError(
                f"{src}: missing field 'image_width' (and 'image_height'; or 'image_size' [width, height]); "
                "or pass the image size"
            )
    if not all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0 and float(x) == int(x) for x in (w, h)
    ):
        raise CalibrationError(f"{src}: image size must be two positive integers, got {w!r} x {h!r}")
    return int(w), int(h)


def read_opencv_stereo(
    path: str | os.PathLike, image_size: tuple[int, int] | None = None, t_scale: float = 1.0
) -> OpenCVStereoCalibration:
    """Read an OpenCV stereo calibration file (cv2.FileStorage YAML or JSON, or plain YAML).

    Fields: K1, D1, K2, D2, R, T (aliases M1/M2, cameraMatrix1/2, distCoeffs1/2 accepted) and the
    image size as image_width + image_height, or image_size / imageSize = [width, height]; or pass
    ``image_size=(width, height)`` when the file has none (OpenCV's stereo_calib sample stores none).
    ``t_scale`` converts T to metres (1e-3 for a file calibrated with the board square in mm).
    Parsed with a yaml.SafeLoader subclass only. Use ``.to_stereo_calibration()`` for the ROS pair.
    """
    path = Path(path)
    src = str(path)
    data = _load_yaml_mapping(path, _OpenCVYamlLoader, _strip_opencv_directive)
    # cv2.FileStorage's JSON form marks matrices with "type_id": "opencv-matrix".
    values: dict[str, np.ndarray] = {}
    for name, aliases in _OPENCV_KEYS.items():
        key = next((k for k in aliases if k in data), None)
        if key is None:
            raise CalibrationError(f"{src}: missing field '{name}'")
        size = {"K1": 9, "K2": 9, "R": 9, "T": 3}.get(name)
        arr = _opencv_matrix(data[key], key, src, size)
        if name in ("D1", "D2") and arr.size not in _OPENCV_DIST_LENGTHS:
            raise CalibrationError(f"{src}: field '{key}' has {arr.size} values; expected 4, 5, 8, 12 or 14")
        values[name] = arr * t_scale if name == "T" else arr
    w, h = _opencv_size(data, src, image_size)
    calib = OpenCVStereoCalibration(w, h, **values)
    for name in ("K1", "K2"):
        K = getattr(calib, name)
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise CalibrationError(
                f"{src}: field '{name}' has a non-positive focal length (fx={K[0, 0]:g}, fy={K[1, 1]:g})"
            )
    R = calib.R
    ortho = float(np.abs(R.T @ R - np.eye(3)).max())
    if ortho > ROTATION_TOLERANCE or abs(np.linalg.det(R) - 1.0) > ROTATION_TOLERANCE:
        raise CalibrationError(f"{src}: field 'R' is not a rotation (max |R^T R - I| = {ortho:.2g})")
    if not np.linalg.norm(calib.T) > 0:
        raise CalibrationError(f"{src}: field 'T' is zero (no baseline)")
    return calib


def write_opencv_stereo(path: str | os.PathLike, calib: OpenCVStereoCalibration) -> Path:
    """Write K1, D1, K2, D2, R, T, image_width, image_height with cv2.FileStorage (YAML)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", calib.width)
        fs.write("image_height", calib.height)
        fs.write("K1", calib.K1)
        fs.write("D1", calib.D1.reshape(1, -1))
        fs.write("K2", calib.K2)
        fs.write("D2", calib.D2.reshape(1, -1))
        fs.write("R", calib.R)
        fs.write("T", calib.T.reshape(3, 1))
    finally:
        fs.release()
    return path


def load_stereo_calibration(
    path: str | os.PathLike, image_size: tuple[int, int] | None = None, t_scale: float = 1.0
) -> StereoCalibration:
    """A directory -> its ROS pair (left.yaml, right.yaml); a file -> an OpenCV stereo calibration."""
    p = Path(path)
    if p.is_dir():
        return read_ros_stereo(p)
    if not p.exists():
        raise CalibrationError(
            f"{p}: calibration not found (expected a directory with left.yaml and right.yaml, "
            "or an OpenCV stereo file)"
        )
    return read_opencv_stereo(p, image_size, t_scale).to_stereo_calibration()


def describe(stereo: StereoCalibration) -> list[str]:
    """Human-readable summary lines (image size, rectified focal length, principal point, baseline)."""
    cx, cy = stereo.principal_point
    lines = [
        f"image size: {stereo.width} x {stereo.height} px",
        f"rectified focal length: {stereo.fx:.2f} px (fx), {stereo.fy:.2f} px (fy)",
        f"principal point: ({cx:.2f}, {cy:.2f}) px",
        f"baseline: {stereo.baseline * 1e3:.4f} mm",
    ]
    for side in ("left", "right"):
        cam = stereo.camera(side)
        d = ", ".join(f"{x:.4g}" for x in cam.D)
        lines.append(
            f"{side} raw: '{cam.camera_name}' fx {cam.K[0, 0]:.2f}, fy {cam.K[1, 1]:.2f}, "
            f"cx {cam.K[0, 2]:.2f}, cy {cam.K[1, 2]:.2f} px; {cam.distortion_model} [{d}]; "
            f"rectifying rotation {math.degrees(np.linalg.norm(cv2.Rodrigues(cam.R)[0])):.3f} deg"
        )
    return lines
