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
    e = np.roll(poly, -1, axis=0) - poly
    area2 = (poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]).sum()
    n = np.stack((-e[:, 1], e[:, 0]), axis=-1) * (1.0 if area2 >= 0 else -1.0)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n_prev = np.roll(n, 1, axis=0)
    denom = np.maximum(1.0 + (n * n_prev).sum(-1, keepdims=True), 1e-3)
    return poly + delta * (n + n_prev) / denom


def sphere_outline(centre: np.ndarray, radius: float, samples: int = 48) -> np.ndarray:
    """(3,) sphere centre (camera frame, eye at the origin) -> (samples, 3) points of the circle where
    the tangent cone from the eye touches the sphere; they project onto the sphere's image ellipse."""
    dist2 = float(centre @ centre)
    k = max(1.0 - radius * radius / dist2, 1e-9)
    c = centre * k
    rho = radius * np.sqrt(k)
    axis = centre / np.sqrt(dist2)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    phi = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    return c + rho * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)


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
    eye = camera.eye_offsets((side,))[0]
    polys = []
    for (a, b), r in zip(endpoints - eye, radii):
        pts = np.concatenate((sphere_outline(a, r, samples), sphere_outline(b, r, samples)))
        z = np.maximum(pts[:, 2], 1e-4)
        px = np.stack((camera.fx * pts[:, 0] / z + camera.cx, camera.fy * pts[:, 1] / z + camera.cy), axis=-1)
        hull = cv2.convexHull(px.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        polys.append(hull)
    return polys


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
    colors = np.clip(colors, 0, 255).astype(np.uint8)
    tri = np.round(px[faces[keep]] * _SCALE).astype(np.int32)
    for i in np.argsort(-centroid[:, 2]):
        c = colors[i]
        cv2.fillConvexPoly(image, tri[i], (int(c[0]), int(c[1]), int(c[2])), cv2.LINE_8, _SHIFT)
        cv2.fillConvexPoly(mask, tri[i], 255, cv2.LINE_8, _SHIFT)
    return image, mask
