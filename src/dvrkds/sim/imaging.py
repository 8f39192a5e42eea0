"""Endoscope images as a real stereo endoscope records them.

Per camera: the scenario's board seen through a homography, occluders and the instrument
Phong-shaded with per-pixel occlusion between them, the endoscope's light falloff, then the
rectified image is distorted into the raw (unrectified) image with the true calibration, blurred
slightly and given sensor noise. The rectified visible-tool mask is returned as ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dvrkds.camera import StereoCalibration
from dvrkds.render.hard import capsule_ray_depth, rasterize_capsules, shade
from dvrkds.sim.hard import HardLook, blur_tool, draw_metal_highlights, draw_wet_highlights, vignette_factor
from dvrkds.sim.scenarios import ScenarioLayout, board_homography
from dvrkds.tool import LND_CAPSULES, place_capsule_meshes

_SEGMENTS, _RINGS = 16, 3
_OCC_SEGMENTS, _OCC_RINGS = 8, 2


@dataclass
class CameraFrame:
    """One rendered camera image: raw (H, W, 3) BGR uint8 as recorded, and the rectified truth
    mask (H, W) uint8 of the visible instrument."""

    raw: np.ndarray
    mask: np.ndarray
    second_tool_px: int = 0  # pixels of the second instrument in view (hard scenarios)


@dataclass
class FrameExtras:
    """Per-frame inputs of the hard options: the second instrument's capsules (P, 2, 3) in the left
    camera frame, and our tool's image motion (2,) px during the exposure."""

    second_capsules: np.ndarray | None = None
    motion_px: np.ndarray | None = None


class StereoImager:
    """Renders raw stereo images of a scenario with a true camera.

    Args:
        layout: the scenario.
        calibration: the TRUE stereo calibration (raw intrinsics, distortion, rectification).
        rng: noise source.
        noise_std: sensor noise (grey levels).
        blur_sigma: optical blur (px).
        look: the hard options (sim.hard; None: none).

    reuse_background (class attribute): keep the board and occluders of the last frame of each side
    while their poses are unchanged (the same images; off only to measure it, bench/simulate.py).
    """

    reuse_background = True

    def __init__(self, layout: ScenarioLayout, calibration: StereoCalibration, rng: np.random.Generator,
                 noise_std: float = 3.0, blur_sigma: float = 0.7, look: HardLook | None = None) -> None:
        self.layout = layout
        self.look = look
        self.calibration = calibration
        self.camera = calibration.to_stereo_camera()
        self.rng = rng
        self.blur_sigma = blur_sigma
        H, W = self.camera.height, self.camera.width
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / (0.5 * (W * W + H * H) / 4)
        # endoscope light falloff as a uint8 gain (value / 200), applied with one saturating multiply
        gain = np.clip(1.1 - 0.35 * r2, 0.3, 1.1)
        if look is not None and look.appearance.vignetting:
            gain = gain * vignette_factor(H, W)
        self._vignette = np.repeat(np.round(gain * 200).astype(np.uint8)[..., None], 3, axis=-1)
        # sensor noise banks, split into positive and negative parts for saturating uint8 adds
        self._noise = []
        for _ in range(6):
            n = np.clip(np.round(rng.normal(0, noise_std, (H + 16, W + 16, 3))), -255, 255)
            self._noise.append((np.clip(n, 0, None).astype(np.uint8), np.clip(-n, 0, None).astype(np.uint8)))
        self._maps = {side: calibration.distortion_maps(side, cv2.CV_16SC2) for side in ("left", "right")}
        self._rays = {}
        self._behind: dict[str, tuple] = {}  # side -> (pose key, (image, occluder mask, occluder ends, radii))
        self.reused = 0  # renders that took the last frame's scene behind the instrument
        self._carried = any(occ.frame != "world" for occ in layout.occluders)  # occluders that move with the wrist
        tool_radii = np.array([c.radius for c in LND_CAPSULES])
        self._tool_radii = tool_radii
        self._tool_colors = np.array([c.color for c in LND_CAPSULES], np.float64)
        self._tool_shininess = np.array([c.shininess for c in LND_CAPSULES], np.float64)

    def _ray_grid(self) -> np.ndarray:
        if "grid" not in self._rays:
            cam = self.camera
            v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
            d = np.stack(((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)), axis=-1)
            self._rays["grid"] = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return self._rays["grid"]

    def occluder_capsules(self, T_cam_world: np.ndarray, T_cam_yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All occluders in the left camera frame: endpoints (P, 2, 3), radii (P,), colours (P, 3)."""
        ends, radii, colors = [], [], []
        for occ in self.layout.occluders:
            T = T_cam_world if occ.frame == "world" else T_cam_yaw
            e = occ.endpoints @ T[:3, :3].T + T[:3, 3]
            ends.append(e)
            radii.append(occ.radii)
            colors.append(np.tile(occ.color, (len(occ.radii), 1)))
        if not ends:
            return np.zeros((0, 2, 3)), np.zeros(0), np.zeros((0, 3))
        return np.concatenate(ends), np.concatenate(radii), np.concatenate(colors).astype(np.float64)

    def render(self, tool_capsules: np.ndarray, T_cam_world: np.ndarray, T_cam_yaw: np.ndarray, side: str,
               rng: np.random.Generator | None = None, extras: FrameExtras | None = None) -> CameraFrame:
        """Render one camera.

        Args:
            tool_capsules: (P, 2, 3) the instrument's capsules in the left camera frame
                (tool.capsule_endpoints), in LND_CAPSULES order.
            T_cam_world: (4, 4) world in the rectified left camera frame.
            T_cam_yaw: (4, 4) the wrist-yaw DH frame in the left camera frame (carried objects).
            side: 'left' or 'right'.
            rng: noise source for this frame (the imager's own when None).
            extras: this frame's second instrument and tool motion (hard options), or None.
        """
        rng = self.rng if rng is None else rng
        cam = self.camera
        H, W = cam.height, cam.width
        eye = cam.eye_offsets((side,))[0]
        # the scene behind the instrument: the same as the last frame's while the endoscope holds
        # still (and, with carried occluders, the wrist too); cv2 and shade write new arrays
        key = (T_cam_world.tobytes(), T_cam_yaw.tobytes() if self._carried else b"")
        if self.reuse_background and self._behind.get(side, (None,))[0] == key:
            image, occ_mask, occ_ends, occ_radii = self._behind[side][1]
            self.reused += 1
        else:
            T_side_world = T_cam_world.copy()
            T_side_world[:3, 3] -= eye
            Hm = board_homography(T_side_world, cam.K, self.layout.board_z)
            image = cv2.warpPerspective(self.layout.texture, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            if self.look is not None and self.look.wet is not None:
                image = draw_wet_highlights(image, self.look.wet, T_side_world, cam, self.layout.board_z)
            occ_ends, occ_radii, occ_colors = self.occluder_capsules(T_cam_world, T_cam_yaw)
            occ_mask = None
            if len(occ_radii):
                verts, faces, part = place_capsule_meshes(occ_ends, occ_radii, _OCC_SEGMENTS, _OCC_RINGS)
                image, _ = shade(verts, faces, occ_colors[part], cam, side, image, shininess=10.0)
                occ_mask = rasterize_capsules(occ_ends, occ_radii, cam, side) > 0
            self._behind[side] = (key, (image, occ_mask, occ_ends, occ_radii))
        second_px = 0
        if extras is not None and extras.second_capsules is not None:
            image, occ_mask, occ_ends, occ_radii, second_px = self._second_tool(
                image, occ_mask, occ_ends, occ_radii, extras.second_capsules, side)

        verts, faces, part = place_capsule_meshes(tool_capsules, self._tool_radii, _SEGMENTS, _RINGS)
        tool_img, tri_mask = shade(verts, faces, self._tool_colors[part], cam, side, image, shininess=self._tool_shininess[part])
        tool_mask = rasterize_capsules(tool_capsules, self._tool_radii, cam, side)
        visible = self._hidden(tool_capsules, tool_mask, occ_mask, occ_ends, occ_radii, eye)
        # the exact outline decides coverage: restore what the triangles painted outside it
        restore = cv2.bitwise_and(tri_mask, cv2.bitwise_not(visible))
        cv2.copyTo(image, restore, tool_img)
        if self.look is not None:
            if self.look.appearance.metal_highlights:
                tool_img = draw_metal_highlights(tool_img, tool_capsules, self._tool_radii, visible, cam, side)
            if self.look.appearance.motion_blur and extras is not None and extras.motion_px is not None:
                tool_img = blur_tool(tool_img, image, visible, extras.motion_px)
        rect = cv2.multiply(tool_img, self._vignette, scale=1.0 / 200.0)
        m1, m2 = self._maps[side]
        raw = cv2.remap(rect, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        if self.blur_sigma > 0:
            raw = cv2.GaussianBlur(raw, (0, 0), self.blur_sigma)
        pos, neg = self._noise[int(rng.integers(len(self._noise)))]
        oy, ox = (int(x) for x in rng.integers(0, 16, 2))
        raw = cv2.subtract(cv2.add(raw, pos[oy:oy + H, ox:ox + W]), neg[oy:oy + H, ox:ox + W])
        return CameraFrame(raw, visible, second_px)

    def _hidden(self, capsules: np.ndarray, mask: np.ndarray, occ_mask: np.ndarray | None, occ_ends: np.ndarray,
                occ_radii: np.ndarray, eye: np.ndarray) -> np.ndarray:
        """`mask` (H, W) of the instrument `capsules` (P, 2, 3) less what the occluders in front hide."""
        if occ_mask is None:
            return mask
        overlap = np.nonzero(occ_mask & (mask > 0))
        if not len(overlap[0]):
            return mask
        rays = self._ray_grid()[overlap]
        front = capsule_ray_depth(occ_ends - eye, occ_radii, rays) < capsule_ray_depth(capsules - eye, self._tool_radii, rays)
        visible = mask.copy()
        visible[overlap[0][front], overlap[1][front]] = 0
        return visible

    def _second_tool(self, image: np.ndarray, occ_mask: np.ndarray | None, occ_ends: np.ndarray, occ_radii: np.ndarray,
                     capsules: np.ndarray, side: str) -> tuple:
        """Paint the second instrument (grey like ours) over the scene behind our tool, behind the
        occluders in front of it, and make it an occluder of ours: (image, occluder mask, occluder
        ends, radii, its visible pixels)."""
        cam = self.camera
        eye = cam.eye_offsets((side,))[0]
        verts, faces, part = place_capsule_meshes(capsules, self._tool_radii, _SEGMENTS, _RINGS)
        img, tri = shade(verts, faces, self._tool_colors[part], cam, side, image, shininess=self._tool_shininess[part])
        visible = self._hidden(capsules, rasterize_capsules(capsules, self._tool_radii, cam, side), occ_mask, occ_ends, occ_radii, eye)
        cv2.copyTo(image, cv2.bitwise_and(tri, cv2.bitwise_not(visible)), img)
        occ = visible > 0 if occ_mask is None else (occ_mask | (visible > 0))
        return (img, occ, np.concatenate((occ_ends, capsules)), np.concatenate((occ_radii, self._tool_radii)),
                int(cv2.countNonZero(visible)))
