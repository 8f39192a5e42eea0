"""The kinematic priors of the vision steps, rendered from observations: where each image should
show the tool (its silhouette, for segmentation) and its shaft (the two edge lines, for the shaft
lines). One implementation for the segment and features stages and the live `Corrector`."""

from __future__ import annotations

import numpy as np
import torch

from dvrkds.camera.model import StereoCamera
from dvrkds.kinematics.parametrization import theta_to_frames
from dvrkds.render.tool_render import hard_masks
from dvrkds.tool import shaft_lines

SIDES = ("left", "right")


def _frames(theta: np.ndarray, tool) -> torch.Tensor:
    return theta_to_frames(torch.as_tensor(np.asarray(theta, np.float64).reshape(-1, 10)), tool)


def prior_silhouettes(theta: np.ndarray, tool, camera: StereoCamera) -> np.ndarray:
    """(N, 10) theta_obs of a tool (`dvrkds.kinematics.tables.TOOLS` entry) -> (N, 2, H, W) uint8
    0/255 silhouettes (left, right) in `camera`'s rectified pixels, occluders ignored."""
    return hard_masks(_frames(theta, tool), camera)


def prior_shaft_edges(theta: np.ndarray, tool, camera: StereoCamera) -> np.ndarray:
    """(N, 10) theta_obs -> (N, 2, 2, 2) float64: per pair, side (left, right), the two shaft edges
    (theta, rho) in `camera`'s rectified pixels; non-finite where the shaft is not in view."""
    frames = _frames(theta, tool)
    return torch.stack([shaft_lines(frames, camera, s) for s in SIDES], 1).numpy()
