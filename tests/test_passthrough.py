"""The passthrough matrix: how much of a theta_obs offset a corrector keeps in its estimate."""

import numpy as np
import pytest
import torch

from dvrkds.correction.model import CorrectionNet, ModelConfig
from dvrkds.correction.training import FrameBatch
from dvrkds.evaluation.passthrough import passthrough_matrix
from dvrkds.sim.rig import make_rig
from dvrkds.sim.sampler import SyntheticSampler

CFG = ModelConfig(depth=1, dim=16, mlp_hidden=16, fusion_hidden=16, dropout=0.0)


@pytest.fixture(scope="module")
def batch() -> FrameBatch:
    s = SyntheticSampler(make_rig("seen", 0).scene(), CFG.image_width, CFG.image_height, seed=5)
    b = s.sample(3)
    return FrameBatch(b.masks, b.keypoints, b.lines, b.theta_obs, s.camera, feature_camera=s.feature_camera)


class CoupledPrior(CorrectionNet):
    """Keeps theta_obs but lets half its y offset into z (a coupling learnt from correlated errors)."""

    def forward(self, *inputs, feature_size=None):
        theta_obs = inputs[6]
        out = theta_obs.clone()
        out[:, 2] = theta_obs[:, 2] + 0.5 * theta_obs[:, 1]
        return out


class ImageReader(CorrectionNet):
    """Returns a translation that does not depend on theta_obs (as if read from the images)."""

    def forward(self, *inputs, feature_size=None):
        theta_obs = inputs[6]
        out = theta_obs.clone()
        out[:, 0:3] = torch.tensor([0.01, -0.02, 0.15])
        return out


def test_a_network_at_its_zero_initialised_head_passes_the_whole_offset(batch):
    J = passthrough_matrix(CorrectionNet(CFG), batch, step_m=0.004)
    np.testing.assert_allclose(J, np.eye(3), atol=1e-4)


def test_rows_are_the_estimate_and_columns_the_offset(batch):
    J = passthrough_matrix(CoupledPrior(CFG), batch)
    expected = np.eye(3)
    expected[2, 1] = 0.5  # theta_hat z moves with theta_obs y, not the other way round
    np.testing.assert_allclose(J, expected, atol=1e-4)


def test_a_corrector_that_ignores_theta_obs_passes_nothing(batch):
    np.testing.assert_allclose(passthrough_matrix(ImageReader(CFG), batch), np.zeros((3, 3)), atol=1e-4)


def test_the_step_must_be_positive(batch):
    with pytest.raises(ValueError, match="step_m must be positive"):
        passthrough_matrix(ImageReader(CFG), batch, step_m=0.0)
