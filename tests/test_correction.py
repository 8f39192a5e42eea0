"""The correction network's shapes and bounds, its variants, and that the self-supervised loss
trains it through the renderer."""

import torch

from dvrkds.correction.losses import LossWeights
from dvrkds.correction.model import CorrectionNet, ModelConfig
from dvrkds.correction.training import FitConfig, FrameBatch, corrector_loss, fit
from dvrkds.sim.rig import make_rig
from dvrkds.sim.sampler import SyntheticSampler


def _inputs(B, C, cfg):
    g = torch.Generator().manual_seed(0)
    H, W = cfg.image_height, cfg.image_width
    return (torch.rand(B, C, H, W, generator=g), torch.rand(B, C, H, W, generator=g),
            torch.rand(B, C, 6, 2, generator=g) * W, torch.rand(B, C, 6, 2, generator=g) * W,
            torch.rand(B, C, 2, 2, generator=g), torch.rand(B, C, 2, 2, generator=g), torch.randn(B, 10, generator=g) * 0.1)


def test_outputs_are_bounded_by_k_for_every_variant():
    for kw in ({}, {"stereo": False}, {"use_masks": False}, {"use_keypoints": False}, {"use_edges": False}):
        cfg = ModelConfig(**kw)
        model = CorrectionNet(cfg)
        torch.nn.init.normal_(model.fusion[-1].weight, std=10.0)  # saturate the tanh
        x = _inputs(3, 2, cfg)
        theta_hat = model(*x)
        assert theta_hat.shape == (3, 10)
        delta = (theta_hat - x[-1]).abs()
        assert bool((delta <= model.k + 1e-6).all())
        assert bool((delta > 0.5 * model.k).any())  # saturated outputs reach the bound


def test_zero_initialised_head_starts_at_the_observation():
    cfg = ModelConfig()
    model = CorrectionNet(cfg).eval()
    x = _inputs(2, 2, cfg)
    assert torch.allclose(model(*x), x[-1])


def test_loss_gradients_reach_the_network_and_k():
    cfg = ModelConfig()
    scene = make_rig("seen", 0).scene()
    s = SyntheticSampler(scene, cfg.image_width, cfg.image_height, seed=3)
    b = s.sample(4)
    batch = FrameBatch(b.masks, b.keypoints, b.lines, b.theta_obs, s.camera, feature_camera=s.feature_camera)
    model = CorrectionNet(cfg)
    torch.nn.init.normal_(model.fusion[-1].weight, std=0.01)
    loss, _ = corrector_loss(model, batch, LossWeights())
    loss.mean().backward()
    assert float(model.log_k.grad.abs().sum()) > 0
    assert float(model.vit.embed.weight.grad.abs().sum()) > 0
    assert float(model.mlp[0].weight.grad.abs().sum()) > 0


def test_tiny_training_reduces_the_self_supervised_loss():
    torch.manual_seed(0)
    cfg = ModelConfig(depth=1, dim=32, mlp_hidden=64, fusion_hidden=64, dropout=0.0)
    scene = make_rig("seen", 0).scene()

    def batches(n, seed):
        s = SyntheticSampler(scene, cfg.image_width, cfg.image_height, seed=seed)
        out = []
        for _ in range(n):
            b = s.sample(8)
            out.append(FrameBatch(b.masks, b.keypoints, b.lines, b.theta_obs, s.camera, theta_true=b.theta_true, feature_camera=s.feature_camera))
        return out

    train, val = batches(6, 1), batches(2, 2)
    model = CorrectionNet(cfg)
    with torch.no_grad():
        before = [float(corrector_loss(model, b, LossWeights(mask=1.0, keypoints=0.05, shaft=0.5))[0].mean()) for b in val]
    result = fit(model, lambda epoch: iter(train), lambda: iter(val),
                 FitConfig(epochs=4, lr=1e-3, patience=10, weights=LossWeights(mask=1.0, keypoints=0.05, shaft=0.5)))
    assert result.best_val < 0.8 * sum(before) / len(before)
    assert result.train_loss[-1] < result.train_loss[0]
