"""Rendering the instrument: soft silhouettes, hard masks, shaded images, keypoints, shaft lines."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dvrkds.camera.model import StereoCamera, project_points
from dvrkds.kinematics.parametrization import theta_to_frames
from dvrkds.render.hard import rasterize_capsules, shade
from dvrkds.render.soft import soft_silhouettes
from dvrkds.tool import (
    LND_CAPSULES,
    capsule_endpoints,
    capsule_radii,
    keypoints_3d,
    lnd_mesh,
    shaft_lines,
)


@dataclass
class ToolRender:
    """What the renderer produces for a batch of poses, for C cameras.

    silhouettes: (B, C, H, W) soft occupancy, or None when not requested.
    keypoints: (B, C, K, 2) pixel coordinates (may lie outside the image, negative included).
    lines: (B, C, 2, 2) shaft edges as (theta, rho), HoughLines convention.
    translation_keypoints: (B, C, K, 2) the same keypoints with a gradient that reaches only the
        camera-to-PSM translation theta[:, 0:3] (for the disparity loss), or None when not requested.
    """

    silhouettes: torch.Tensor | None
    keypoints: torch.Tensor
    lines: torch.Tensor
    translation_keypoints: torch.Tensor | None = None


def render_frames(
    frames: torch.Tensor,
    camera: StereoCamera,
    sides: tuple[str, ...] = ("left", "right"),
    sigma: float = 1.0,
    silhouettes: bool = True,
) -> ToolRender:
    """Differentiable rendering of the instrument from its wrist frames.

    Args:
        frames: (B, 6, 4, 4) wrist frames in the rectified left camera frame.
        camera: the stereo pair at the rendering resolution.
        sides: cameras, in output order.
        sigma: silhouette boundary width (pixels of this resolution).
        silhouettes: skip the (costly) silhouettes when False.
    """
    kp3 = keypoints_3d(frames)
    keypoints = torch.stack([project_points(kp3, camera, s) for s in sides], dim=1)
    lines = torch.stack([shaft_lines(frames, camera, s) for s in sides], dim=1)
    sil = None
    if silhouettes:
        ends = capsule_endpoints(frames)
        sil = soft_silhouettes(ends, capsule_radii(dtype=frames.dtype, device=frames.device), camera, sides, sigma)
    return ToolRender(sil, keypoints, lines)


def render_theta(
    theta: torch.Tensor,
    camera: StereoCamera,
    sides: tuple[str, ...] = ("left", "right"),
    sigma: float = 1.0,
    silhouettes: bool = True,
) -> ToolRender:
    """render_frames for (B, 10) pose parameters theta (kinematics.parametrization)."""
    return render_frames(theta_to_frames(theta), camera, sides, sigma, silhouettes)


def render_theta_split(
    theta: torch.Tensor,
    mask_camera: StereoCamera,
    feature_camera: StereoCamera | None,
    sides: tuple[str, ...] = ("left", "right"),
    sigma: float = 1.0,
    translation_keypoints: bool = False,
) -> ToolRender:
    """Silhouettes at `mask_camera`'s size, keypoints and lines at `feature_camera`'s (the full
    resolution, where detectors run; `mask_camera` when None); `translation_keypoints` adds the
    keypoints whose gradient reaches only theta[:, 0:3] (`ToolRender.translation_keypoints`)."""
    frames = theta_to_frames(theta)  # once for both cameras
    feature_camera = feature_camera or mask_camera
    feats = render_frames(frames, feature_camera, sides, silhouettes=False)
    ends = capsule_endpoints(frames)
    sil = soft_silhouettes(ends, capsule_radii(dtype=frames.dtype, device=frames.device), mask_camera, sides, sigma)
    moved = None
    if translation_keypoints:
        # every wrist frame sits at R p + t, so a frame's position moves one for one with t: the
        # detached frames plus t's own change carry exactly the translation's share of the gradient
        t = theta[:, 0:3]
        shift = torch.zeros_like(frames)
        shift[..., :3, 3] = (t - t.detach())[:, None, :]
        kp3 = keypoints_3d(frames.detach() + shift)
        moved = torch.stack([project_points(kp3, feature_camera, s) for s in sides], dim=1)
    return ToolRender(sil, feats.keypoints, feats.lines, moved)


def _face_materials() -> tuple[np.ndarray, np.ndarray]:
    colors = np.array([c.color for c in LND_CAPSULES], dtype=np.float64)
    shininess = np.array([c.shininess for c in LND_CAPSULES], dtype=np.float64)
    return colors, shininess


def hard_masks(frames, camera: StereoCamera, sides: tuple[str, ...] = ("left", "right")) -> np.ndarray:
    """(B, 6, 4, 4) wrist frames (torch or numpy, left camera frame) -> (B, C, H, W) uint8 masks."""
    ends, radii = _capsules_numpy(frames)
    out = np.zeros((ends.shape[0], len(sides), camera.height, camera.width), np.uint8)
    for b in range(ends.shape[0]):
        for c, side in enumerate(sides):
            out[b, c] = rasterize_capsules(ends[b], radii, camera, side)
    return out


def _capsules_numpy(frames) -> tuple[np.ndarray, np.ndarray]:
    frames = torch.as_tensor(frames.detach().cpu() if isinstance(frames, torch.Tensor) else frames, dtype=torch.float64)
    return capsule_endpoints(frames).numpy(), np.array([c.radius for c in LND_CAPSULES])


def shaded_images(
    frames,
    camera: StereoCamera,
    backgrounds: np.ndarray | None = None,
    sides: tuple[str, ...] = ("left", "right"),
) -> tuple[np.ndarray, np.ndarray]:
    """Phong-shaded stereo images of the instrument.

    Args:
        frames: (B, 6, 4, 4) wrist frames in the left camera frame.
        backgrounds: (C, H, W, 3) or (B, C, H, W, 3) uint8 BGR, or None for black.

    Returns:
        images (B, C, H, W, 3) uint8 BGR and masks (B, C, H, W) uint8.
    """
    ends, radii = _capsules_numpy(frames)
    frames = np.asarray(frames.detach().cpu() if isinstance(frames, torch.Tensor) else frames, dtype=np.float64)
    B, C = frames.shape[0], len(sides)
    images = np.zeros((B, C, camera.height, camera.width, 3), np.uint8)
    masks = np.zeros((B, C, camera.height, camera.width), np.uint8)
    colors, shininess = _face_materials()
    for b in range(B):
        verts, faces, part = lnd_mesh(frames[b])
        for c, side in enumerate(sides):
            bg = None
            if backgrounds is not None:
                bg = backgrounds[b, c] if backgrounds.ndim == 5 else backgrounds[c]
            shaded, _ = shade(verts, faces, colors[part], camera, side, bg, shininess=shininess[part])
            # The exact outline decides coverage; triangles only decide the colour inside it.
            mask = rasterize_capsules(ends[b], radii, camera, side)
            base = np.zeros_like(shaded) if bg is None else bg
            images[b, c] = np.where(mask[..., None] > 0, shaded, base)
            masks[b, c] = mask
    return images, masks
