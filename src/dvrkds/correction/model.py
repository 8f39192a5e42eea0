"""The pose-correction network of the paper (section II.B).

A small Vision Transformer encodes the four stacked stereo masks (reference left/right and the
masks rendered from theta_obs), an MLP encodes the normalised keypoints and shaft lines (reference
and rendered) together with the normalised theta_obs, and a fusion MLP with Dropout and LayerNorm
maps both embeddings to 10 outputs; delta = k * tanh(out) with a learnable per-parameter k, and
theta_hat = theta_obs + delta. Mono variant: the left camera only (2 mask channels). Ablations:
no masks (no ViT), no keypoints, no edges.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from dvrkds.kinematics.parametrization import THETA_DIM

#: Scale of each theta component for normalising the network's inputs (m, rad).
THETA_SCALE = (0.05, 0.05, 0.15) + (math.pi,) * 6 + (1.5,)
#: Initial correction bounds k (m for translations, rad otherwise): the largest expected errors.
K_INIT = (0.01, 0.02, 0.02) + (math.radians(8.0),) * 3 + (math.radians(10.0),) * 3 + (math.radians(8.0),)


@dataclass
class ModelConfig:
    """Sizes and variants; every field lives in params.yaml under train.model."""

    image_width: int = 96
    image_height: int = 72
    patch: int = 12
    dim: int = 64
    depth: int = 3
    heads: int = 4
    mlp_hidden: int = 128
    fusion_hidden: int = 128
    dropout: float = 0.1
    stereo: bool = True
    use_masks: bool = True
    use_keypoints: bool = True
    use_edges: bool = True
    k_init: tuple[float, ...] = field(default_factory=lambda: K_INIT)

    @property
    def cameras(self) -> int:
        return 2 if self.stereo else 1

    def to_dict(self) -> dict:
        d = asdict(self)
        d["k_init"] = list(self.k_init)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        d = dict(d)
        if "k_init" in d:
            d["k_init"] = tuple(d["k_init"])
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown model config keys: {', '.join(sorted(unknown))}")
        return cls(**d)


class ViTEncoder(nn.Module):
    """Patch embedding + learnable position embedding + CLS token + transformer encoder."""

    def __init__(self, channels: int, cfg: ModelConfig) -> None:
        super().__init__()
        if cfg.image_width % cfg.patch or cfg.image_height % cfg.patch:
            raise ValueError("image size must be a multiple of the patch size")
        self.embed = nn.Conv2d(channels, cfg.dim, kernel_size=cfg.patch, stride=cfg.patch)
        n = (cfg.image_width // cfg.patch) * (cfg.image_height // cfg.patch)
        self.pos = nn.Parameter(torch.zeros(1, n + 1, cfg.dim))
        self.cls = nn.Parameter(torch.zeros(1, 1, cfg.dim))
        nn.init.trunc_normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(cfg.dim, cfg.heads, 2 * cfg.dim, cfg.dropout, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, dim)."""
        tokens = self.embed(x).flatten(2).transpose(1, 2)
        tokens = torch.cat((self.cls.expand(len(x), -1, -1), tokens), dim=1) + self.pos
        return self.norm(self.encoder(tokens)[:, 0])


def feature_vector(
    keypoints_ref: torch.Tensor,
    keypoints_obs: torch.Tensor,
    lines_ref: torch.Tensor,
    lines_obs: torch.Tensor,
    theta_obs: torch.Tensor,
    width: float,
    height: float,
    use_keypoints: bool = True,
    use_edges: bool = True,
) -> torch.Tensor:
    """Normalised numeric features for the MLP encoder.

    Args:
        keypoints_*: (B, C, K, 2) pixels; lines_*: (B, C, 2, 2) (theta, rho) in pixels;
        theta_obs: (B, 10); width, height: the image size those pixels refer to.

    Returns:
        (B, F): keypoints as (x / W - 0.5, y / H - 0.5) and their reference-minus-rendered
        differences in units of 2 % of the width (the small numbers that carry the error) and, in
        stereo, the left-minus-right difference of the x differences (the disparity change: depth) in
        units of 2 px, lines as
        (cos 2theta, sin 2theta, rho / diagonal) (continuous across the theta wrap),
        and their differences (`line_differences`), theta_obs / THETA_SCALE.
    """
    B = theta_obs.shape[0]
    parts = []
    if use_keypoints:
        size = torch.tensor([width, height], dtype=theta_obs.dtype, device=theta_obs.device)
        for kp in (keypoints_ref, keypoints_obs):
            parts.append((kp / size - 0.5).clamp(-3, 3).reshape(B, -1))
        diff = keypoints_ref - keypoints_obs
        parts.append((diff / (0.02 * width)).clamp(-10, 10).reshape(B, -1))
        if keypoints_ref.shape[1] == 2:  # stereo: the change of disparity, the depth cue, in px
            parts.append((diff[:, 0, :, 0] - diff[:, 1, :, 0]).clamp(-20, 20) / 2.0)
    if use_edges:
        diag = math.hypot(width, height)
        for ln in (lines_ref, lines_obs):
            th, rho = ln[..., 0], ln[..., 1]
            parts.append(torch.stack((torch.cos(2 * th), torch.sin(2 * th), rho / diag), dim=-1).reshape(B, -1))
        parts.append(line_differences(lines_ref, lines_obs).reshape(B, -1))
    scale = torch.tensor(THETA_SCALE, dtype=theta_obs.dtype, device=theta_obs.device)
    parts.append(theta_obs / scale)
    return torch.cat(parts, dim=-1)


def line_differences(lines_ref: torch.Tensor, lines_obs: torch.Tensor) -> torch.Tensor:
    """Reference-minus-rendered differences of the two shaft edges, (B, C, 2, 2) -> (B, C, 2, 2):
    per edge (dtheta in degrees, drho in units of 2 px), edges paired in whichever order is closer
    and each compared in whichever (theta, rho) ~ (theta - pi, -rho) form is closer, so that the
    numbers stay small and continuous. The change of the shaft's apparent width (the edges' rho
    apart) is the strongest single-camera depth cue, a few px per centimetre."""

    def diff(ref: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        dt = ref[..., 0] - obs[..., 0]
        dr = ref[..., 1] - obs[..., 1]
        dt_f = dt - torch.sign(dt) * math.pi
        dr_f = -ref[..., 1] - obs[..., 1]
        flip = dt_f.abs() + 0.01 * dr_f.abs() < dt.abs() + 0.01 * dr.abs()
        return torch.stack((torch.where(flip, dt_f, dt), torch.where(flip, dr_f, dr)), dim=-1)

    same, swapped = diff(lines_ref, lines_obs), diff(lines_ref.flip(-2), lines_obs)
    cost = lambda d: (d[..., 0].abs() + 0.01 * d[..., 1].abs()).sum(-1, keepdim=True)  # noqa: E731
    d = torch.where((cost(swapped) < cost(same))[..., None], swapped, same)
    return torch.stack((torch.rad2deg(d[..., 0]).clamp(-20, 20), (d[..., 1] / 2.0).clamp(-20, 20)), dim=-1)


class CorrectionNet(nn.Module):
    """theta_hat = theta_obs + k * tanh(f(masks, features)). See the module docstring."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        C = cfg.cameras
        K = 6
        n_features = THETA_DIM
        if cfg.use_keypoints:
            n_features += 3 * C * K * 2 + (K if C == 2 else 0)
        if cfg.use_edges:
            n_features += 2 * C * 2 * 3 + C * 2 * 2
        self.vit = ViTEncoder(2 * C, cfg) if cfg.use_masks else None
        self.mlp = nn.Sequential(nn.Linear(n_features, cfg.mlp_hidden), nn.GELU(), nn.Linear(cfg.mlp_hidden, cfg.mlp_hidden), nn.GELU())
        fused = cfg.mlp_hidden + (cfg.dim if cfg.use_masks else 0)
        self.fusion = nn.Sequential(
            nn.Linear(fused, cfg.fusion_hidden), nn.LayerNorm(cfg.fusion_hidden), nn.GELU(), nn.Dropout(cfg.dropout),
            nn.Linear(cfg.fusion_hidden, cfg.fusion_hidden), nn.LayerNorm(cfg.fusion_hidden), nn.GELU(), nn.Dropout(cfg.dropout),
            nn.Linear(cfg.fusion_hidden, THETA_DIM),
        )
        nn.init.zeros_(self.fusion[-1].weight)
        nn.init.zeros_(self.fusion[-1].bias)
        self.log_k = nn.Parameter(torch.log(torch.tensor(cfg.k_init, dtype=torch.float32)))

    @property
    def k(self) -> torch.Tensor:
        """(10,) correction bounds, positive."""
        return self.log_k.exp()

    def set_k_trainable(self, trainable: bool) -> None:
        self.log_k.requires_grad_(trainable)

    def forward(
        self,
        masks_ref: torch.Tensor,
        masks_obs: torch.Tensor,
        keypoints_ref: torch.Tensor,
        keypoints_obs: torch.Tensor,
        lines_ref: torch.Tensor,
        lines_obs: torch.Tensor,
        theta_obs: torch.Tensor,
        feature_size: tuple[float, float] | None = None,
    ) -> torch.Tensor:
        """Inputs for C cameras (the first C of what is given):

        masks_*: (B, C, H, W) in [0, 1] at the model's image size; keypoints_*: (B, C, K, 2) and
        lines_*: (B, C, 2, 2) in pixels of an image of `feature_size` (width, height; default the
        model's image size); theta_obs: (B, 10).

        Returns:
            (B, 10) theta_hat.
        """
        cfg, C = self.cfg, self.cfg.cameras
        width, height = feature_size or (cfg.image_width, cfg.image_height)
        feats = feature_vector(keypoints_ref[:, :C], keypoints_obs[:, :C], lines_ref[:, :C], lines_obs[:, :C],
                               theta_obs, width, height, cfg.use_keypoints, cfg.use_edges)
        h = [self.mlp(feats)]
        if self.vit is not None:
            h.insert(0, self.vit(torch.cat((masks_ref[:, :C], masks_obs[:, :C]), dim=1)))
        out = self.fusion(torch.cat(h, dim=-1))
        return theta_obs + self.k * torch.tanh(out)
