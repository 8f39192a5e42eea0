"""Batched, differentiable modified-DH forward kinematics in torch."""

from __future__ import annotations

import torch

from dvrkds.kinematics.tables import ChainTable, DHLink


def dh_transforms(links: tuple[DHLink, ...], q: torch.Tensor) -> torch.Tensor:
    """Per-link transforms T_{i-1,i} for joint values q.

    Args:
        links: n links of a modified-DH chain.
        q: (B, n) joint values (rad, m).

    Returns:
        (B, n, 4, 4): RotX(alpha) TransX(a) RotZ(theta) TransZ(d) for every link.
    """
    dtype, device = q.dtype, q.device
    revolute = torch.tensor([link.joint_type == "revolute" for link in links], device=device)
    alpha = torch.tensor([link.alpha for link in links], dtype=dtype, device=device)
    a = torch.tensor([link.a for link in links], dtype=dtype, device=device)
    theta0 = torch.tensor([link.theta for link in links], dtype=dtype, device=device)
    d0 = torch.tensor([link.d for link in links], dtype=dtype, device=device)
    offset = torch.tensor([link.offset for link in links], dtype=dtype, device=device)
    moved = q + offset
    theta = torch.where(revolute, moved, theta0.expand_as(q))
    d = torch.where(revolute, d0.expand_as(q), moved)
    ct, st = torch.cos(theta), torch.sin(theta)
    ca, sa = torch.cos(alpha).expand_as(q), torch.sin(alpha).expand_as(q)
    zero, one = torch.zeros_like(q), torch.ones_like(q)
    rows = (
        ct, -st, zero, a.expand_as(q),
        st * ca, ct * ca, -sa, -sa * d,
        st * sa, ct * sa, ca, ca * d,
        zero, zero, zero, one,
    )
    return torch.stack(rows, dim=-1).reshape(*q.shape, 4, 4)


def chain_frames(table: ChainTable, q: torch.Tensor) -> torch.Tensor:
    """Every link frame of a chain in its base frame.

    Args:
        table: the chain.
        q: (B, n) joint values.

    Returns:
        (B, n + 1, 4, 4): frames 1..n (after each joint), then the tip (last frame @ tip offset).
    """
    local = dh_transforms(table.links, q)
    frames = [local[:, 0]]
    for i in range(1, local.shape[1]):
        frames.append(frames[-1] @ local[:, i])
    tip = torch.as_tensor(table.tip, dtype=q.dtype, device=q.device)
    frames.append(frames[-1] @ tip)
    return torch.stack(frames, dim=1)


def chain_fk(table: ChainTable, q: torch.Tensor) -> torch.Tensor:
    """(B, n) joint values -> (B, 4, 4) tip pose in the chain's base (RCM) frame."""
    local = dh_transforms(table.links, q)
    T = local[:, 0]
    for i in range(1, local.shape[1]):
        T = T @ local[:, i]
    return T @ torch.as_tensor(table.tip, dtype=q.dtype, device=q.device)
