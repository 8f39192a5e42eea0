"""Self-supervised image losses of the paper (section II.E): mask, keypoints, shaft lines; and one
of ours, the keypoints' stereo disparity, which states the instrument's depth (`disparity_loss`).

All take batched renders and references for C cameras and return one value per sample, so that
callers can average (training) or stop per frame (gradient-descent baseline).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


def mask_loss(silhouettes: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Mask MSE plus the absolute difference of areas (paper eq. 4), per pixel.

    The paper sums over pixels; dividing by the pixel count keeps the weights independent of
    the rendering resolution.

    Args:
        silhouettes: (B, C, H, W) soft silhouettes in [0, 1].
        reference: (B, C, H, W) reference masks in [0, 1].

    Returns:
        (B,) loss, averaged over cameras.
    """
    n = silhouettes.shape[-1] * silhouettes.shape[-2]
    mse = ((silhouettes - reference) ** 2).flatten(2).sum(-1) / n
    area = (silhouettes.flatten(2).sum(-1) - reference.flatten(2).sum(-1)).abs() / n
    return (mse + area).mean(dim=1)


def keypoint_loss(keypoints: torch.Tensor, reference: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Mean Euclidean distance between rendered and reference keypoints (paper eq. 5), pixels.

    Args:
        keypoints, reference: (B, C, K, 2).
        weights: (B, C, K) in [0, 1] (e.g. 0 for low-likelihood detections), or None.

    Returns:
        (B,) loss.
    """
    missing = ~torch.isfinite(reference).all(-1)  # (B, C, K): no detection (NaN in the shards)
    reference = torch.where(missing[..., None], keypoints.detach(), reference)  # NaN-free, so no NaN gradients
    d = torch.sqrt(((keypoints - reference) ** 2).sum(-1) + 1e-12)
    if weights is None:
        if not missing.any():
            return d.mean(dim=(1, 2))
        weights = torch.ones_like(d)
    weights = torch.where(missing, torch.zeros_like(weights), weights)
    return (d * weights).sum(dim=(1, 2)) / weights.sum(dim=(1, 2)).clamp(min=1e-6)


def disparity_loss(keypoints: torch.Tensor, reference: torch.Tensor, weights: torch.Tensor | None = None,
                   deadband: float = 0.0) -> torch.Tensor:
    """Absolute difference of the keypoints' mean stereo disparity, pixels (not in the paper).

    Depth moves a keypoint in the two rectified images in opposite directions by half the change
    of disparity, so the keypoint loss sees 1 mm of depth about twenty times less than 1 mm across
    the view; this term states the depth of the instrument on its own. The disparities are
    averaged over the keypoints before the difference is taken, so that a detector's noise on
    each keypoint (a few pixels) averages out, and the term asks for the instrument's depth, not
    for the depth differences between its keypoints (its orientation).

    Args:
        keypoints, reference: (B, 2, K, 2), left and right camera of a rectified pair.
        weights: (B, 2, K) in [0, 1], or None; a keypoint counts with the smaller of its two.
        deadband: px of the mean disparity's difference that cost nothing (the loss is
            max(|difference| - deadband, 0)): within the detector's noise, the other terms set the depth.

    Returns:
        (B,) loss (zero for a batch of one camera, or a frame without a keypoint seen in both).
    """
    if keypoints.shape[1] < 2:
        return keypoints.new_zeros(keypoints.shape[0])
    disparity = keypoints[:, 0, :, 0] - keypoints[:, 1, :, 0]
    ref = reference[:, 0, :, 0] - reference[:, 1, :, 0]
    missing = ~torch.isfinite(ref)
    w = torch.ones_like(disparity) if weights is None else torch.minimum(weights[:, 0], weights[:, 1]).to(disparity)
    w = torch.where(missing, torch.zeros_like(w), w)
    change = disparity - torch.where(missing, disparity.detach(), ref)
    difference = ((change * w).sum(-1) / w.sum(-1).clamp(min=1e-6)).abs()
    return (difference - deadband).clamp(min=0.0)


def line_distance(lines: torch.Tensor, reference: torch.Tensor, gamma: float = 0.01) -> torch.Tensor:
    """Distance between (theta, rho) lines, |dtheta|_pi + gamma |drho| (paper eq. 6).

    A line (theta, rho) is also (theta - pi, -rho); theta near 0 and near pi are compared through
    whichever form is closer, so the distance has no jump where theta wraps.

    Args:
        lines, reference: (..., 2) as (theta, rho), theta in [0, pi).

    Returns:
        (...) distance.
    """
    dt = lines[..., 0] - reference[..., 0]
    direct = dt.abs() + gamma * (lines[..., 1] - reference[..., 1]).abs()
    wrapped_dt = dt - torch.sign(dt) * math.pi
    flipped = wrapped_dt.abs() + gamma * (lines[..., 1] + reference[..., 1]).abs()
    return torch.minimum(direct, flipped)


def shaft_loss(
    lines: torch.Tensor, reference: torch.Tensor, gamma: float = 0.01, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean distance of the two shaft edges, matched in whichever order is closer.

    Args:
        lines, reference: (B, C, 2, 2): two edges of (theta, rho) per camera.
        valid: (B, C) bool/float, 0 where the reference edges were not detected.

    Returns:
        (B,) loss.
    """
    missing = ~torch.isfinite(reference).flatten(2).all(-1)  # (B, C): no edges (NaN in the shards)
    reference = torch.where(missing[..., None, None], lines.detach(), reference)
    if missing.any():
        valid = (~missing).to(lines) * (1.0 if valid is None else valid.to(lines))
    same = line_distance(lines, reference, gamma).mean(-1)
    swapped = line_distance(lines, reference.flip(-2), gamma).mean(-1)
    per_camera = torch.minimum(same, swapped)  # (B, C)
    if valid is None:
        return per_camera.mean(-1)
    valid = valid.to(per_camera)
    return (per_camera * valid).sum(-1) / valid.sum(-1).clamp(min=1e-6)


@dataclass(frozen=True)
class LossWeights:
    """w of paper eq. 3, gamma of eq. 6, and the weight and dead band (px) of the disparity term (not the paper's)."""

    mask: float = 1.0
    keypoints: float = 0.01
    shaft: float = 0.1
    gamma: float = 0.01
    disparity: float = 0.0  # stereo keypoint disparity (`disparity_loss`); 0: the paper's loss
    disparity_deadband: float = 0.0  # px of mean disparity difference the disparity term ignores


def total_loss(render, reference, weights: LossWeights = LossWeights(), keypoint_weights=None, lines_valid=None) -> torch.Tensor:
    """(B,) w . [mask, keypoints, shaft, disparity] for a `render.ToolRender` against a reference ToolRender-like
    object (its `silhouettes` holding the reference masks); terms whose weight is 0 are skipped. The
    disparity term is taken on the render's `translation_keypoints` when it has them (so that it
    moves only the translation), else on its keypoints."""
    total = torch.zeros(render.keypoints.shape[0], dtype=render.keypoints.dtype, device=render.keypoints.device)
    if weights.mask and render.silhouettes is not None:
        total = total + weights.mask * mask_loss(render.silhouettes, reference.silhouettes)
    if weights.keypoints:
        total = total + weights.keypoints * keypoint_loss(render.keypoints, reference.keypoints, keypoint_weights)
    if weights.shaft:
        total = total + weights.shaft * shaft_loss(render.lines, reference.lines, weights.gamma, lines_valid)
    if weights.disparity:
        kp = render.keypoints if render.translation_keypoints is None else render.translation_keypoints
        total = total + weights.disparity * disparity_loss(kp, reference.keypoints, keypoint_weights, weights.disparity_deadband)
    return total


def temporal_consistency(correction: torch.Tensor, next_correction: torch.Tensor, scale: torch.Tensor,
                         dims: int = 10) -> torch.Tensor:
    """How much the network's correction changes between adjacent frames of a trajectory (not an
    image loss and not the paper's: a training regulariser, `train.consistency`).

    The registration error behind the correction is nearly the same 33 ms later, while the noise of
    the detected features is drawn afresh, so this penalises the share of a correction that follows
    one frame's noise. Inference stays per frame.

    Args:
        correction, next_correction: (P, 10) theta_hat - theta_obs of the first and second frames of
            P pairs.
        scale: (10,) the unit of each component (the baseline's: 1 mm, about 1.15 degrees).
        dims: the leading components compared (3: the camera-to-PSM translation only).

    Returns:
        (P,) the squared difference, summed over the components, in those units.
    """
    d = (correction[:, :dims] - next_correction[:, :dims]) / scale[:dims].to(correction)
    return (d * d).sum(-1)
