"""Differentiable soft silhouettes of capsules, by exact ray-to-segment distances.

A pixel's ray from the camera centre hits a capsule (segment a-b, radius r) exactly when the
distance between the ray's line and the segment is <= r. That distance, minus r, converted to
pixels at the depth of the closest point, is a signed distance to the silhouette's boundary; a
sigmoid of it with width `sigma` (pixels) gives the soft occupancy, and capsules combine as a
probabilistic union 1 - prod(1 - occupancy) (the soft-rasteriser aggregation of Liu et al. 2019).
Everything is dot products between rays and segment ends, so one matmul per image does most of
the work and gradients reach the segment ends, hence every pose parameter and the camera.

Those are some twenty elementwise passes over (B, capsules, pixels) tensors, forward and as many
backward, so the silhouettes are most of a training step. `compile_silhouettes(True)` has
`torch.compile` fuse them (the train and evaluate stages turn it on, params.yaml
`train.compile`): `bench/render_compile.py` measures it side by side. Where compiling fails (no
C++ compiler, say), one warning line is printed and the eager functions are used.
"""

from __future__ import annotations

import sys
from typing import Callable

import torch

from dvrkds.camera.model import StereoCamera, camera_eye

_RAY_CACHE: dict[tuple, torch.Tensor] = {}


def pixel_rays(camera: StereoCamera, dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """(H * W, 3) unit ray directions through pixel centres (integer coordinates), row-major.
    Cached, except when the camera's intrinsics are tensors (then differentiable in them)."""
    differentiable = any(isinstance(x, torch.Tensor) for x in (camera.fx, camera.fy, camera.cx, camera.cy))
    key = (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy, dtype, str(device))
    rays = None if differentiable else _RAY_CACHE.get(key)
    if rays is None:
        v, u = torch.meshgrid(
            torch.arange(camera.height, dtype=torch.float64),
            torch.arange(camera.width, dtype=torch.float64),
            indexing="ij",
        )
        d = torch.stack(((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, torch.ones_like(u)), dim=-1)
        rays = (d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)).reshape(-1, 3).to(dtype=dtype, device=device)
        if not differentiable:
            if len(_RAY_CACHE) > 16:
                _RAY_CACHE.clear()
            _RAY_CACHE[key] = rays
    return rays


def capsule_signed_distance(
    endpoints: torch.Tensor, radii: torch.Tensor, rays: torch.Tensor, focal: float
) -> torch.Tensor:
    """Signed image-space distance (pixels) of every ray to every capsule's silhouette.

    Args:
        endpoints: (B, P, 2, 3) segment ends in the camera frame whose centre is the origin.
        radii: (P,) radii (m).
        rays: (N, 3) unit ray directions.
        focal: focal length (px) converting metres at unit depth to pixels.

    Returns:
        (B, P, N): negative inside the silhouette, positive outside.
    """
    a = endpoints[:, :, 0]  # (B, P, 3)
    u = endpoints[:, :, 1] - a
    ad = a @ rays.T  # (B, P, N)
    ud = u @ rays.T
    na = torch.linalg.vector_norm(a, dim=-1, keepdim=True)  # (B, P, 1)
    nu2 = (u * u).sum(-1, keepdim=True)
    nu = torch.sqrt(nu2.clamp(min=1e-20))
    au = (a * u).sum(-1, keepdim=True)
    # Components orthogonal to each ray; the factored forms avoid float32 cancellation.
    a_perp2 = ((na - ad) * (na + ad)).clamp(min=0.0)
    u_perp2 = ((nu - ud) * (nu + ud)).clamp(min=1e-16)
    au_perp = au - ad * ud
    s = (-au_perp / u_perp2).clamp(0.0, 1.0)
    dist2 = (a_perp2 + s * (2.0 * au_perp + s * u_perp2)).clamp(min=1e-14)
    depth = (ad + s * ud).clamp(min=1e-3)
    return (torch.sqrt(dist2) - radii[:, None]) * (focal / depth)


def silhouette_occupancy(
    endpoints: torch.Tensor, radii: torch.Tensor, rays: torch.Tensor, focal: float, sigma: float
) -> torch.Tensor:
    """Soft occupancy of the union of capsules seen from the origin.

    Args:
        endpoints: (B, P, 2, 3) segment ends relative to the camera centre; radii: (P,);
        rays: (N, 3); focal: px; sigma: boundary width (px).

    Returns:
        (B, N) occupancy in [0, 1].
    """
    sd = capsule_signed_distance(endpoints, radii, rays, focal)
    # log(1 - occupancy) summed over capsules = union; logsigmoid keeps it stable.
    log_empty = torch.nn.functional.logsigmoid(sd / sigma).sum(dim=1)
    return -torch.expm1(log_empty)


_Occupancy = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, float, float], torch.Tensor]
_compiled: _Occupancy | None = None  # None: eager
_compiled_checked = False  # whether the compiled function has run once (and so compiles here)


def compile_silhouettes(enabled: bool) -> None:
    """Whether `soft_silhouettes` runs a `torch.compile`d `silhouette_occupancy` (for this process).

    The first call of each input shape kind compiles (tens of seconds cold, a few seconds from
    torch's on-disk cache); the results equal the eager ones to float rounding."""
    global _compiled, _compiled_checked
    if not enabled:
        _compiled, _compiled_checked = None, False
    elif _compiled is None:
        _compiled = torch.compile(silhouette_occupancy, dynamic=True)
        _compiled_checked = False


def silhouettes_compiled() -> bool:
    return _compiled is not None


def _occupancy(endpoints: torch.Tensor, radii: torch.Tensor, rays: torch.Tensor, focal: float, sigma: float) -> torch.Tensor:
    global _compiled, _compiled_checked
    if _compiled is None:
        return silhouette_occupancy(endpoints, radii, rays, focal, sigma)
    if _compiled_checked:
        return _compiled(endpoints, radii, rays, focal, sigma)
    try:
        out = _compiled(endpoints, radii, rays, focal, sigma)
    except Exception as exc:  # noqa: BLE001 - a compiler missing or failing; the eager call below re-raises input errors
        out = silhouette_occupancy(endpoints, radii, rays, focal, sigma)
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        print(f"warning: torch.compile of the soft silhouettes failed ({type(exc).__name__}: {reason}); "
              f"rendering without it (params.yaml train.compile: false skips the attempt)", file=sys.stderr, flush=True)
        _compiled = None
        return out
    _compiled_checked = True
    return out


def soft_silhouettes(
    endpoints: torch.Tensor,
    radii: torch.Tensor,
    camera: StereoCamera,
    sides: tuple[str, ...] = ("left", "right"),
    sigma: float = 1.0,
) -> torch.Tensor:
    """Soft silhouettes of capsules in one or both rectified images.

    Args:
        endpoints: (B, P, 2, 3) capsule segments in the left camera frame (m).
        radii: (P,) radii (m).
        camera: the stereo pair, at the resolution to render.
        sides: cameras to render, in order.
        sigma: boundary width in pixels (sharpness = 1 / sigma); small sigma approaches the hard mask.

    Returns:
        (B, C, H, W) occupancy in [0, 1], C = len(sides).
    """
    rays = pixel_rays(camera, endpoints.dtype, endpoints.device)
    radii = radii.to(endpoints)
    out = []
    for side in sides:
        eye = camera_eye(camera, side, endpoints)
        out.append(_occupancy(endpoints - eye, radii, rays, camera.fx, sigma))
    B = endpoints.shape[0]
    return torch.stack(out, dim=1).reshape(B, len(sides), camera.height, camera.width)
