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


def prior_frames(theta: np.ndarray, tool) -> torch.Tensor:
    """(N, 10) theta_obs of a tool (`dvrkds.kinematics.tables.TOOLS` entry) -> (N, 6, 4, 4) its wrist
    frames in the left camera frame: what both priors are rendered from."""
    return theta_to_frames(torch.as_tensor(np.asarray(theta, np.float64).reshape(-1, 10)), tool)


def prior_silhouettes(theta: np.ndarray | None, tool, camera: StereoCamera, sides: tuple[str, ...] = SIDES,
                      frames: torch.Tensor | None = None) -> np.ndarray:
    """(N, 10) theta_obs (or its `prior_frames`) -> (N, len(sides), H, W) uint8 0/255 silhouettes in
    `camera`'s rectified pixels, occluders ignored."""
    return hard_masks(prior_frames(theta, tool) if frames is None else frames, camera, sides)


def prior_shaft_edges(theta: np.ndarray | None, tool, camera: StereoCamera, frames: torch.Tensor | None = None) -> np.ndarray:
    """(N, 10) theta_obs (or its `prior_frames`) -> (N, 2, 2, 2) float64: per pair, side (left,
    right), the two shaft edges (theta, rho) in `camera`'s rectified pixels; non-finite where the shaft
    is not in view."""
    frames = prior_frames(theta, tool) if frames is None else frames
    return torch.stack([shaft_lines(frames, camera, s) for s in SIDES], 1).numpy()
