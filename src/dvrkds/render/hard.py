"""Hard masks and shaded images, rasterised with OpenCV (not differentiable).

Hard masks of capsules are exact convex outlines (`rasterize_capsules`); hard masks and shaded
images of any triangle mesh are also available. Triangles are projected with the rectified pinhole model, back faces culled, and filled with
sub-pixel precision (cv2.fillConvexPoly with 4 fractional bits). Shaded images use the painter's
algorithm (far triangles first) with per-face Phong lighting from a light at the camera centre,
as an endoscope's light guide is.
"""

from __future__ import annotations

import cv2
import numpy as np

from dvrkds.camera.model import StereoCamera

_SHIFT = 4
_SCALE = 1 << _SHIFT
# cv2.fillConvexPoly rounds vertices to whole pixels and fills inclusively, which dilates a
# polygon by about half a pixel; insetting every triangle by this much makes the filled pixels
# those whose centres lie inside the triangle (to within rounding).
_INSET_PX = 0.5


def inset_polygon(poly: np.ndarray, delta: float = _INSET_PX) -> np.ndarray:
    """Move every edge of a convex (M, 2) polygon inwards by delta pixels (either winding)."""
    m = len(poly)
    nxt = np.r_[1:m, 0]
    prv = np.r_[m - 1, 0:m - 1]
    e = poly[nxt] - poly
    area2 = (poly[:, 0] * poly[nxt, 1] - poly[nxt, 0] * poly[:, 1]).sum()
    n = np.stack((-e[:, 1], e[:, 0]), axis=-1) * (1.0 if area2 >= 0 else -1.0)
    n /= np.maximum(np.sqrt((n * n).sum(-1, keepdims=True)), 1e-12)
    n_prev = n[prv]
    denom = np.maximum(1.0 + (n * n_prev).sum(-1, keepdims=True), 1e-3)
    return poly + delta * (n + n_prev) / denom


def sphere_outlines(centres: np.ndarray, radii: np.ndarray, samples: int = 48) -> np.ndarray:
    """(S, 3) sphere centres (camera frame, eye at the origin) and (S,) radii -> (S, samples, 3)
    points of the circles where the tangent cones from the eye touch the spheres; they project
    onto the spheres' image ellipses."""
    dist2 = (centres * centres).sum(-1, keepdims=True)
    k = np.maximum(1.0 - (radii[:, None] ** 2) / dist2, 1e-9)
    c = centres * k
    rho = radii[:, None] * np.sqrt(k)
    axis = centres / np.sqrt(dist2)
    helper = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(axis, e1)
    phi = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    ring = np.cos(phi)[None, :, None] * e1[:, None] + np.sin(phi)[None, :, None] * e2[:, None]
    return c[:, None] + rho[:, :, None] * ring


def capsule_polygons(
    endpoints: np.ndarray, radii: np.ndarray, camera: StereoCamera, side: str = "left", samples: int = 48
) -> list[np.ndarray]:
    """Exact image outlines of capsules, as convex polygons in pixels.

    A capsule is the convex hull of its two end spheres; a perspective view of a convex body in
    front of the camera is the convex hull of the views of its parts, so each capsule's silhouette
    is the convex hull of two sphere ellipses, sampled on their tangent circles.

    Args:
        endpoints: (P, 2, 3) segment ends in the left camera frame; radii: (P,).

    Returns:
        P arrays (M, 2) of hull vertices (pixels).
    """
    if len(radii) == 0:
        return []
    eye = camera.eye_offsets((side,))[0]
    P = len(radii)
    pts = sphere_outlines((endpoints - eye).reshape(-1, 3), np.repeat(radii, 2), samples).reshape(P, 2 * samples, 3)
    z = np.maximum(pts[..., 2], 1e-4)
    px = np.stack((camera.fx * pts[..., 0] / z + camera.cx, camera.fy * pts[..., 1] / z + camera.cy), axis=-1)
    return [cv2.convexHull(p.astype(np.float32)).reshape(-1, 2).astype(np.float64) for p in px]


def rasterize_capsules(endpoints: np.ndarray, radii: np.ndarray, camera: StereoCamera, side: str = "left") -> np.ndarray:
    """(P, 2, 3) capsules in the left camera frame -> (H, W) uint8 hard mask, 255 where a pixel
    centre lies inside a capsule's silhouette (to within 1/16 px)."""
    mask = np.zeros((camera.height, camera.width), np.uint8)
    for poly in capsule_polygons(endpoints, radii, camera, side):
        pts = np.round(inset_polygon(poly) * _SCALE).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 255, cv2.LINE_8, _SHIFT)
    return mask


def _project(vertices: np.ndarray, camera: StereoCamera, side: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) left-frame vertices -> (V, 2) pixels and (V, 3) vertices in that camera's frame."""
    eye = camera.eye_offsets((side,))[0]
    v = vertices - eye
    z = np.maximum(v[:, 2], 1e-4)
    px = np.stack((camera.fx * v[:, 0] / z + camera.cx, camera.fy * v[:, 1] / z + camera.cy), axis=-1)
    return px, v


def _front_faces(v_cam: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Faces whose outward normal points towards the camera centre: (indices, normals, centroids)."""
    p0, p1, p2 = v_cam[faces[:, 0]], v_cam[faces[:, 1]], v_cam[faces[:, 2]]
    normal = np.cross(p1 - p0, p2 - p0)
    centroid = (p0 + p1 + p2) / 3.0
    front = (normal * centroid).sum(-1) < 0.0
    keep = np.nonzero(front & (centroid[:, 2] > 1e-3))[0]
    n = normal[keep]
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-18)
    return keep, n, centroid[keep]


def rasterize_mask(vertices: np.ndarray, faces: np.ndarray, camera: StereoCamera, side: str = "left") -> np.ndarray:
    """Hard silhouette of a closed mesh.

    Args:
        vertices: (V, 3) in the left camera frame (m). faces: (F, 3) counter-clockwise outward.

    Returns:
        (H, W) uint8 mask, 255 on the mesh.
    """
    mask = np.zeros((camera.height, camera.width), np.uint8)
    px, v_cam = _project(vertices, camera, side)
    keep, _, _ = _front_faces(v_cam, faces)
    tri = np.round(px[faces[keep]] * _SCALE).astype(np.int32)
    for t in tri:
        cv2.fillConvexPoly(mask, t, 255, cv2.LINE_8, _SHIFT)
    return mask


def shade(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_colors: np.ndarray,
    camera: StereoCamera,
    side: str = "left",
    background: np.ndarray | None = None,
    ambient: float = 0.25,
    diffuse: float = 0.75,
    specular: float = 0.5,
    shininess: np.ndarray | float = 20.0,
    light_falloff_m: float | None = 0.12,
) -> tuple[np.ndarray, np.ndarray]:
    """Phong-shaded image of a mesh over a background, and its hard mask.

    Args:
        vertices: (V, 3) left-frame vertices; faces: (F, 3); face_colors: (F, 3) BGR in 0..255.
        background: (H, W, 3) uint8 BGR (black when None).
        shininess: scalar or (F,) Phong exponent per face.
        light_falloff_m: intensity scales as (falloff / depth)^2, clipped at 1.5 (None: no falloff).

    Returns:
        image (H, W, 3) uint8 BGR, mask (H, W) uint8.
    """
    H, W = camera.height, camera.width
    image = np.zeros((H, W, 3), np.uint8) if background is None else background.copy()
    mask = np.zeros((H, W), np.uint8)
    px, v_cam = _project(vertices, camera, side)
    keep, normal, centroid = _front_faces(v_cam, faces)
    to_eye = -centroid / np.linalg.norm(centroid, axis=-1, keepdims=True)
    n_dot_l = np.clip((normal * to_eye).sum(-1), 0.0, 1.0)
    # Light and viewer coincide, so the reflection of the light about n meets the eye at 2(n.l)^2 - 1.
    r_dot_v = np.clip(2.0 * n_dot_l**2 - 1.0, 0.0, 1.0)
    shin = shininess if np.isscalar(shininess) else np.asarray(shininess)[keep]
    gain = 1.0
    if light_falloff_m:
        gain = np.clip((light_falloff_m / centroid[:, 2]) ** 2, 0.0, 1.5)
    colors = face_colors[keep] * ((ambient + diffuse * n_dot_l) * gain)[:, None]
    colors = colors + 255.0 * (specular * r_dot_v**shin * gain)[:, None]
    order = np.argsort(-centroid[:, 2])
    tri = np.round(px[faces[keep]] * _SCALE).astype(np.int32)[order]
    # skip triangles entirely outside the image
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    inside = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < W * _SCALE) & (lo[:, 1] < H * _SCALE)
    colors = np.clip(colors, 0, 255).astype(np.uint8)[order][inside].tolist()
    fill = cv2.fillConvexPoly
    for t, c in zip(tri[inside], colors):
        fill(image, t, c, cv2.LINE_8, _SHIFT)
        fill(mask, t, 255, cv2.LINE_8, _SHIFT)
    return image, mask


def capsule_ray_depth(endpoints: np.ndarray, radii: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Distance along each ray (from the origin) to its first hit with any capsule.

    Args:
        endpoints: (P, 2, 3) capsule segments in the ray frame; radii: (P,).
        rays: (N, 3) unit directions.

    Returns:
        (N,) distance (m), inf where the ray misses every capsule.
    """
    if len(radii) == 0 or len(rays) == 0:
        return np.full(len(rays), np.inf)
    a, b = endpoints[:, 0], endpoints[:, 1]  # (P, 3)
    r2 = (radii * radii)[None]
    best = np.full((len(rays), len(radii)), np.inf)
    for c in (a, b):  # end spheres
        dc = rays @ c.T  # (N, P)
        disc = dc * dc - ((c * c).sum(-1) - r2)
        t = dc - np.sqrt(np.maximum(disc, 0.0))
        best = np.where((disc >= 0) & (t > 0), np.minimum(best, t), best)
    axis = b - a
    length = np.maximum(np.linalg.norm(axis, axis=-1), 1e-12)
    u = axis / length[:, None]
    du = rays @ u.T
    da = rays @ a.T
    au = (a * u).sum(-1)[None]
    A = np.maximum(1.0 - du * du, 1e-12)
    B = -2.0 * (da - du * au)
    C = (a * a).sum(-1)[None] - au * au - r2
    disc = B * B - 4 * A * C
    t = (-B - np.sqrt(np.maximum(disc, 0.0))) / (2 * A)
    s = t * du - au
    ok = (disc >= 0) & (t > 0) & (s >= 0) & (s <= length[None])
    best = np.where(ok, np.minimum(best, t), best)
    return best.min(axis=1)
