"""The pose-correction model, its losses and the gradient-descent baseline."""

from dvrkds.correction.losses import LossWeights, keypoint_loss, line_distance, mask_loss, shaft_loss, total_loss

__all__ = ["LossWeights", "keypoint_loss", "line_distance", "mask_loss", "shaft_loss", "total_loss"]
