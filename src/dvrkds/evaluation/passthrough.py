"""How much of an error in theta_obs a corrector passes through to its estimate.

A corrector that reads the correction from the images returns the same theta_hat whatever offset
is added to theta_obs (the references do not move): its passthrough matrix is zero. One that has
learnt a set-up's constant error and ignores the images adds that constant to any theta_obs: its
matrix is the identity. Off-diagonal terms are couplings learnt from the training errors (a y
offset that moves the depth estimate, say). Label-free: only theta_obs is perturbed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from dvrkds.correction.model import CorrectionNet
from dvrkds.correction.training import FrameBatch, predict

#: theta's camera-to-PSM translation (m), the parameters the passthrough is measured on.
TRANSLATION = slice(0, 3)


def passthrough_matrix(model: CorrectionNet, batch: FrameBatch, step_m: float = 0.005, sigma: float = 1.0) -> np.ndarray:
    """d theta_hat[0:3] / d theta_obs[0:3] by central differences of +/- `step_m`, mean over the batch.

    Args:
        model: the corrector (put in eval mode).
        batch: the frames (B samples); their references are left as they are.
        step_m: the offset added to each translation component of theta_obs (m).

    Returns:
        (3, 3): row i, column j is the change of theta_hat[i] per unit offset of theta_obs[j]
        (0: the images decide; 1 on the diagonal: the offset passes through).
    """
    if step_m <= 0:
        raise ValueError(f"passthrough: step_m must be positive, got {step_m}")
    model.eval()
    J = np.zeros((3, 3))
    with torch.no_grad():
        for j in range(3):
            d = torch.zeros(batch.theta_obs.shape[-1], dtype=batch.theta_obs.dtype)
            d[j] = step_m
            up = predict(model, replace(batch, theta_obs=batch.theta_obs + d), sigma)[:, TRANSLATION]
            down = predict(model, replace(batch, theta_obs=batch.theta_obs - d), sigma)[:, TRANSLATION]
            J[:, j] = ((up - down).double() / (2 * step_m)).mean(0).numpy()
    return J
