"""Rectified stereo pinhole camera and differentiable projection.

Frames: `cam` is the rectified left camera in the OpenCV convention (x right, y down, z forward).
The right camera sits at +baseline along the left camera's x axis, so a point p in the left frame
is p - (baseline, 0, 0) in the right frame, and the right projection matrix has
P[0, 3] = -fx * baseline (ROS camera_calibration convention).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch is imported where it is used, so that OpenCV-only users start fast
    import torch

# Depth below which a point is treated as behind the camera (m).
NEAR_PLANE_M = 1e-3


@dataclass(frozen=True)
class StereoCamera:
    """A rectified stereo pair: shared intrinsics, horizontal baseline.

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (pixel centres at integer coordinates).
        baseline: distance between the two optical centres (m), right camera at +x.
    """

    width: int = 640
    height: int = 480
    fx: float = 878.74
    fy: float = 878.74
    cx: float = 320.0
    cy: float = 240.0
    baseline: float = 0.0055

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix of the rectified cameras."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def projection_matrix(self, side: str) -> np.ndarray:
        """(3, 4) rectified projection matrix P of 'left' or 'right' (ROS convention)."""
        P = np.zeros((3, 4))
        P[:, :3] = self.K
        if side == "right":
            P[0, 3] = -self.fx * self.baseline
        elif side != "left":
            raise ValueError(f"side must be 'left' or 'right', not {side!r}")
        return P

    def scaled(self, factor: float) -> "StereoCamera":
        """The same pair rendered at `factor` times the resolution (pixel-centre convention)."""
        return replace(
            self,
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
        )

    def resized(self, width: int, height: int) -> "StereoCamera":
        """The same pair rendered at width x height (uniform scale from the width)."""
        return self.scaled(width / self.width)

    def eye_offsets(self, sides: tuple[str, ...] = ("left", "right")) -> np.ndarray:
        """(C, 3) optical centre of each requested camera in the left camera frame (m)."""
        return np.array([[0.0 if s == "left" else self.baseline, 0.0, 0.0] for s in sides])


def camera_eye(camera: StereoCamera, side: str, like: torch.Tensor) -> torch.Tensor:
    """(3,) optical centre of 'left' or 'right' in the left camera frame, as a tensor like `like`;
    differentiable in the baseline when the camera holds tensors."""
    import torch

    zero = torch.zeros((), dtype=like.dtype, device=like.device)
    if side == "left":
        return torch.stack((zero, zero, zero))
    if side != "right":
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    return torch.stack((zero + camera.baseline, zero, zero))


def project_points(points: torch.Tensor, camera: StereoCamera, side: str = "left") -> torch.Tensor:
    """Project points given in the left camera frame into one rectified image.

    Args:
        points: (B, N, 3) points in the rectified left camera frame (m).
        camera: the stereo pair.
        side: 'left' or 'right'.

    Returns:
        (B, N, 2) pixel coordinates (x, y); points outside the image keep their coordinates,
        negative ones included. Depth is clamped at NEAR_PLANE_M so gradients stay finite.
        The camera's fields may be tensors, for gradients with respect to the camera.
    """
    import torch  # noqa: F401

    x = points[..., 0]
    if side == "right":
        x = x - camera.baseline
    elif side != "left":
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    z = points[..., 2].clamp(min=NEAR_PLANE_M)
    u = camera.fx * x / z + camera.cx
    v = camera.fy * points[..., 1] / z + camera.cy
    return torch.stack((u, v), dim=-1)


def project_stereo(points: torch.Tensor, camera: StereoCamera) -> torch.Tensor:
    """(B, N, 3) left-frame points -> (B, 2, N, 2) pixels in the left (0) and right (1) images."""
    import torch

    return torch.stack((project_points(points, camera, "left"), project_points(points, camera, "right")), dim=1)
