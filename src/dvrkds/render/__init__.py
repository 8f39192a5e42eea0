"""Soft silhouettes (differentiable), hard masks, shaded images, projected keypoints and lines."""

from dvrkds.render.hard import capsule_polygons, rasterize_capsules, rasterize_mask, shade
from dvrkds.render.soft import capsule_signed_distance, pixel_rays, soft_silhouettes
from dvrkds.render.tool_render import ToolRender, hard_masks, render_frames, render_theta, render_theta_split, shaded_images

__all__ = [
    "ToolRender", "capsule_polygons", "capsule_signed_distance", "rasterize_capsules", "hard_masks", "pixel_rays", "rasterize_mask",
    "render_frames", "render_theta", "render_theta_split", "shade", "shaded_images", "soft_silhouettes",
]
