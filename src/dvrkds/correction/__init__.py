"""The pose-correction model, its losses and the gradient-descent baseline."""

from dvrkds.correction.gradient_descent import THETA_STEP_SCALE, RefineResult, refine_pose
from dvrkds.correction.losses import (LossWeights, disparity_loss, keypoint_loss, line_distance, mask_loss, shaft_loss,
                                      total_loss)

__all__ = [
    "LossWeights", "RefineResult", "THETA_STEP_SCALE", "disparity_loss", "keypoint_loss", "line_distance", "mask_loss",
    "refine_pose", "shaft_loss", "total_loss",
]
