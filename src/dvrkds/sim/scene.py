"""A dVRK scene: one PSM with a Large Needle Driver, one ECM with a stereo endoscope.

Frames: world; each arm's RCM frame placed by its `base_pose` (T_world_rcm); the ECM tip (dVRK
camera frame, x left, y up); the rectified left camera `cam` (OpenCV), T_tip_cam away from the tip
(diag(-1, -1, 1, 1) for an ideal scope; a calibration adds a small offset). The base-to-base
transform is T_ecm_psm = inv(T_world_ecm) @ T_world_psm (PSM RCM in the ECM RCM frame).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dvrkds.camera.model import StereoCamera
from dvrkds.geometry import dvrk_to_opencv_camera, rot_y, rot_z
from dvrkds.kinematics.arms import ecm_fk, psm_rollbase, wrist_frames
from dvrkds.kinematics.parametrization import theta_from_joints
from dvrkds.labels.observation import camera_to_psm_rcm
from dvrkds.render.tool_render import ToolRender, hard_masks, render_frames, shaded_images
from dvrkds.sim.arm import Ecm, Psm

#: Default joint values: ECM scope inserted 5 cm; PSM inserted 12 cm with the jaw slightly open.
DEFAULT_ECM_Q = (0.0, 0.0, 0.05, 0.0)
DEFAULT_PSM_Q = (0.0, 0.0, 0.12, 0.8, 0.35, -0.25)
DEFAULT_JAW = 0.5


def psm_base_for_view(
    wrist_in_ecm: tuple[float, float, float] = (0.002, 0.010, -0.1607),
    tilt_deg: float = 65.0,
    heading_deg: float = 70.0,
    insertion: float = DEFAULT_PSM_Q[2],
) -> np.ndarray:
    """T_ecm_psm placing the PSM so that, at zero yaw/pitch and the given insertion, its wrist is at
    `wrist_in_ecm` (ECM RCM frame) with the shaft tilted `tilt_deg` from the ECM's -z (the view
    direction at zero ECM joints), heading `heading_deg` about z."""
    R = (rot_z(torch.tensor(math.radians(heading_deg), dtype=torch.float64))
         @ rot_y(torch.tensor(math.radians(tilt_deg), dtype=torch.float64))).numpy()
    rollbase = psm_rollbase(torch.tensor([[0.0, 0.0, insertion]], dtype=torch.float64))[0].numpy()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(wrist_in_ecm) - R @ rollbase[:3, 3]
    return T


class Scene:
    """One PSM, one ECM and the stereo endoscope at the ECM tip.

    Args:
        psm, ecm: the arms (their base poses place them in the world).
        camera: the rectified stereo pair.
        T_tip_cam: (4, 4) rectified left camera in the ECM tip frame.
        backgrounds: (2, H, W, 3) uint8 BGR backgrounds for shaded images (None: black).
    """

    def __init__(
        self,
        psm: Psm | None = None,
        ecm: Ecm | None = None,
        camera: StereoCamera | None = None,
        T_tip_cam: np.ndarray | None = None,
        backgrounds: np.ndarray | None = None,
    ) -> None:
        self.ecm = ecm if ecm is not None else Ecm(np.eye(4), DEFAULT_ECM_Q)
        self.psm = psm if psm is not None else Psm(self.ecm.base_pose @ psm_base_for_view(), DEFAULT_PSM_Q, jaw0=DEFAULT_JAW)
        self.camera = camera if camera is not None else StereoCamera()
        self.T_tip_cam = dvrk_to_opencv_camera() if T_tip_cam is None else np.asarray(T_tip_cam, dtype=np.float64)
        self.backgrounds = backgrounds
        self.ecm.scene = self

    # --- transforms -----------------------------------------------------------------------
    @property
    def T_ecm_psm(self) -> np.ndarray:
        """(4, 4) base-to-base transform: the PSM RCM frame in the ECM RCM frame."""
        return np.linalg.inv(self.ecm.base_pose) @ self.psm.base_pose

    def T_cam_psm_rcm(self, ecm_q: torch.Tensor, T_ecm_psm=None) -> torch.Tensor:
        """(B, 4) ECM joints -> (B, 4, 4) PSM RCM frame in the rectified left camera frame."""
        return camera_to_psm_rcm(ecm_q, self.T_ecm_psm if T_ecm_psm is None else T_ecm_psm, self.T_tip_cam)

    def wrist_frames(self, psm_q: torch.Tensor, jaw: torch.Tensor, ecm_q: torch.Tensor) -> torch.Tensor:
        """(B, 6), (B,), (B, 4) joints -> (B, 6, 4, 4) instrument wrist frames in the camera frame."""
        T = self.T_cam_psm_rcm(ecm_q) @ psm_rollbase(psm_q[:, :3], self.psm.tool)
        return wrist_frames(T, psm_q[:, 3:6], jaw, self.psm.tool)

    def theta(self, psm_q: torch.Tensor, jaw: torch.Tensor, ecm_q: torch.Tensor) -> torch.Tensor:
        """(B, 10) pose parameters (kinematics.parametrization) of a configuration batch."""
        return theta_from_joints(self.T_cam_psm_rcm(ecm_q), psm_q, jaw, self.psm.tool)

    def T_cam_eef(self, psm_q: torch.Tensor, jaw: torch.Tensor, ecm_q: torch.Tensor) -> torch.Tensor:
        """(B, 4, 4) end-effector (measured_cp frame) in the camera frame."""
        return self.wrist_frames(psm_q, jaw, ecm_q)[:, 3]

    def state(self, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The arms' current (psm_q (1, 6), jaw (1,), ecm_q (1, 4)) as tensors."""
        return (
            torch.as_tensor(self.psm.get_current_joint_position(), dtype=dtype)[None],
            torch.tensor([self.psm.get_current_jaw_position()], dtype=dtype),
            torch.as_tensor(self.ecm.get_current_joint_position(), dtype=dtype)[None],
        )

    def _frames(self, psm_q, jaw, ecm_q, dtype=torch.float64) -> torch.Tensor:
        cur = self.state(dtype)
        psm_q = cur[0] if psm_q is None else torch.as_tensor(psm_q, dtype=dtype)
        jaw = cur[1] if jaw is None else torch.as_tensor(jaw, dtype=dtype)
        ecm_q = cur[2] if ecm_q is None else torch.as_tensor(ecm_q, dtype=dtype)
        return self.wrist_frames(psm_q, jaw, ecm_q)

    # --- rendering ------------------------------------------------------------------------
    def render(
        self,
        psm_q=None,
        jaw=None,
        ecm_q=None,
        camera: StereoCamera | None = None,
        sides: tuple[str, ...] = ("left", "right"),
        sigma: float = 1.0,
        silhouettes: bool = True,
        dtype: torch.dtype = torch.float32,
    ) -> ToolRender:
        """Differentiable soft silhouettes, keypoints and shaft lines for a batch of joint values
        (the arms' current state when None), at `camera`'s resolution (default: full)."""
        frames = self._frames(psm_q, jaw, ecm_q).to(dtype)
        return render_frames(frames, camera or self.camera, sides, sigma, silhouettes)

    def masks(self, psm_q=None, jaw=None, ecm_q=None, camera=None, sides=("left", "right")) -> np.ndarray:
        """(B, C, H, W) uint8 hard masks of the instrument."""
        return hard_masks(self._frames(psm_q, jaw, ecm_q), camera or self.camera, sides)

    def images(self, psm_q=None, jaw=None, ecm_q=None, camera=None, sides=("left", "right"), backgrounds=None):
        """Shaded (B, C, H, W, 3) uint8 BGR images over the backgrounds, and (B, C, H, W) masks."""
        bg = self.backgrounds if backgrounds is None else backgrounds
        cam = camera or self.camera
        if bg is not None and bg.shape[-3:-1] != (cam.height, cam.width):
            import cv2

            bg = np.stack([cv2.resize(b, (cam.width, cam.height), interpolation=cv2.INTER_AREA) for b in bg.reshape(-1, *bg.shape[-3:])]).reshape(*bg.shape[:-3], cam.height, cam.width, 3)
        return shaded_images(self._frames(psm_q, jaw, ecm_q), cam, bg, sides)

    def render_images(self, width: int = 640, height: int = 480, sides=("left", "right")) -> np.ndarray:
        """(C, H, W, 3) shaded BGR images of the current state."""
        return self.images(camera=self.camera.resized(width, height), sides=sides)[0][0]

    def project_world_point(self, point_world: np.ndarray, normalised: bool = False) -> np.ndarray:
        """(3,) world point -> (2,) left-image pixel, or in [-1, 1] when normalised."""
        ecm_q = torch.as_tensor(self.ecm.get_current_joint_position())[None]
        T_world_cam = self.ecm.base_pose @ ecm_fk(ecm_q)[0].numpy() @ self.T_tip_cam
        p = np.linalg.inv(T_world_cam) @ np.append(point_world, 1.0)
        cam = self.camera
        uv = np.array([cam.fx * p[0] / p[2] + cam.cx, cam.fy * p[1] / p[2] + cam.cy])
        if normalised:
            return np.array([2.0 * uv[0] / (cam.width - 1) - 1.0, 2.0 * uv[1] / (cam.height - 1) - 1.0])
        return uv
