"""Per-frame pose refinement by gradient descent through the renderer (the paper's baseline).

Adam on the self-supervised image loss over the 10 pose parameters. Parameters are optimised in
scaled units (1 mm for translations, about 1.15 degrees for angles) so that one learning rate
suits them all.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dvrkds.camera.model import StereoCamera
from dvrkds.correction.losses import LossWeights, total_loss
from dvrkds.kinematics.parametrization import THETA_DIM
from dvrkds.render.tool_render import ToolRender, render_theta_split

#: Optimisation unit of each theta component (m for translations, rad otherwise).
THETA_STEP_SCALE = (1e-3, 1e-3, 1e-3) + (2e-2,) * 7
#: How a frame's optimisation starts from the previous frame's result (`warm_start`).
WARM_STARTS = ("correction", "estimate")


def warm_start(theta_obs: torch.Tensor, previous_hat: torch.Tensor | None, previous_obs: torch.Tensor | None,
               how: str = "estimate") -> torch.Tensor:
    """The start of a frame's optimisation, (B, 10).

    Args:
        theta_obs: (B, 10) this frame's robot estimate.
        previous_hat, previous_obs: (B, 10) the previous frame's result and robot estimate, or None
            for a trajectory's first frame (which starts at theta_obs).
        how: "estimate", the paper's baseline: start at the previous frame's estimate itself (so
            the optimiser has to follow the robot's motion since); "correction": carry the previous
            frame's correction along with the robot's own motion, theta_obs + (previous_hat -
            previous_obs), a stronger start when the error changes slowly.
    """
    if how not in WARM_STARTS:
        raise ValueError(f"warm start must be one of {', '.join(WARM_STARTS)}, not {how!r}")
    if previous_hat is None:
        return theta_obs
    if how == "estimate":
        return previous_hat.to(theta_obs)
    return theta_obs + (previous_hat - previous_obs).to(theta_obs)


@dataclass
class RefineResult:
    """theta (B, 10) at the end (or when each sample met the stop loss), iterations (B,) used,
    loss (B,) at that point, and history: the mean loss per iteration of the samples still going."""

    theta: torch.Tensor
    iterations: torch.Tensor
    loss: torch.Tensor
    history: list[float]


def _rows(render: ToolRender, rows: torch.Tensor) -> ToolRender:
    """The samples `rows` (R,) of a batch's render."""
    return ToolRender(None if render.silhouettes is None else render.silhouettes[rows], render.keypoints[rows], render.lines[rows])


def refine_pose(
    theta_init: torch.Tensor,
    reference: ToolRender,
    camera: StereoCamera,
    sides: tuple[str, ...] = ("left", "right"),
    weights: LossWeights = LossWeights(mask=1.0, keypoints=0.05, shaft=0.5),
    iterations: int = 100,
    lr: float = 0.3,
    sigma: float = 1.0,
    stop_loss: float | None = None,
    cosine: bool = True,
    keypoint_weights: torch.Tensor | None = None,
    lines_valid: torch.Tensor | None = None,
    feature_camera: StereoCamera | None = None,
) -> RefineResult:
    """Refine poses so that their renders match reference masks, keypoints and lines.

    Args:
        theta_init: (B, 10) starting parameters.
        reference: its silhouettes (B, C, H, W) at `camera`'s resolution, keypoints (B, C, K, 2)
            and lines (B, C, 2, 2) in the same pixels.
        stop_loss: a sample stops (its theta is kept) once its loss is <= this value.
        feature_camera: where the reference keypoints and lines live (full resolution), when
            they are not at `camera`'s size.
        cosine: anneal the learning rate with a cosine schedule over `iterations`.

    Returns:
        RefineResult.
    """
    B = theta_init.shape[0]
    device = theta_init.device
    scale = torch.tensor(THETA_STEP_SCALE, dtype=theta_init.dtype, device=device)
    start = theta_init.detach()
    z = torch.zeros(B, THETA_DIM, dtype=theta_init.dtype, device=device, requires_grad=True)
    opt = torch.optim.Adam([z], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(iterations, 1), eta_min=lr * 0.01) if cosine else None
    best_theta = start.clone()
    used = torch.full((B,), iterations, dtype=torch.long)
    final_loss = torch.full((B,), float("inf"), dtype=theta_init.dtype)
    active = torch.ones(B, dtype=torch.bool)
    history: list[float] = []
    for it in range(iterations + 1):
        # only the frames still optimised are rendered: a batch costs what its unfinished frames do
        rows = torch.nonzero(active).squeeze(1)
        on = rows.to(device)
        theta = start[on] + scale * z[on]
        render = render_theta_split(theta, camera, feature_camera, sides, sigma,
                                    translation_keypoints=bool(weights.disparity) and len(sides) == 2)
        loss = total_loss(render, _rows(reference, on), weights, None if keypoint_weights is None else keypoint_weights[on],
                          None if lines_valid is None else lines_valid[on])
        history.append(float(loss.detach().mean()))
        with torch.no_grad():
            current = loss.detach().cpu()
            best_theta[on] = theta.detach()
            final_loss[rows] = current
            going = torch.ones(len(rows), dtype=torch.bool)
            if stop_loss is not None:
                going = current > stop_loss
                used[rows[~going]] = it
                active[rows[~going]] = False
        if it == iterations or not bool(active.any()):
            break
        opt.zero_grad()
        (loss * going.to(loss)).sum().backward()
        opt.step()
        if sched is not None:
            sched.step()
    return RefineResult(best_theta, used, final_loss, history)
