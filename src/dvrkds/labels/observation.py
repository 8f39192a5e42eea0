"""The noisy observation: the end-effector pose the robot believes, from its joint readings, the
forward kinematics and the registration's base-to-base transform (paper section II.C)."""

from __future__ import annotations

import numpy as np
import torch

from dvrkds.geometry import invert_transform
from dvrkds.kinematics.arms import ecm_fk, psm_rollbase, wrist_frames
from dvrkds.kinematics.parametrization import theta_from_joints
from dvrkds.kinematics.tables import TOOLS
from dvrkds.registration import Registration


def camera_to_psm_rcm(ecm_q: torch.Tensor, T_ecm_psm, T_ecmtip_cam) -> torch.Tensor:
    """(N, 4) ECM joints, base-to-base (4, 4) and camera offset (4, 4) -> (N, 4, 4) PSM RCM frame
    in the rectified left camera frame."""
    dtype = ecm_q.dtype
    T_ecm_cam = ecm_fk(ecm_q) @ torch.as_tensor(T_ecmtip_cam, dtype=dtype)
    return invert_transform(T_ecm_cam) @ torch.as_tensor(T_ecm_psm, dtype=dtype)


def T_cam_psm_rcm(ecm_q: torch.Tensor, registration: Registration) -> torch.Tensor:
    """(N, 4) ECM joints -> (N, 4, 4) PSM RCM frame in the camera frame, per a registration.yaml."""
    return camera_to_psm_rcm(ecm_q, registration.T_ecm_psm, registration.T_ecmtip_cam)


def observed_pose(psm_q, jaw, ecm_q, registration: Registration) -> tuple[np.ndarray, np.ndarray]:
    """Observation from joint readings.

    Args:
        psm_q: (N, 6), jaw: (N,), ecm_q: (N, 4) measured joints (array-like).
        registration: the calibration set's registration.yaml.

    Returns:
        T_cam_eef_obs (N, 4, 4) and theta_obs (N, 10), float64.
    """
    tool = TOOLS[registration.tool]
    psm = torch.as_tensor(np.array(psm_q, dtype=np.float64)).reshape(-1, 6)
    j = torch.as_tensor(np.array(jaw, dtype=np.float64)).reshape(-1)
    ecm = torch.as_tensor(np.array(ecm_q, dtype=np.float64)).reshape(-1, 4)
    T_cam_rcm = T_cam_psm_rcm(ecm, registration)
    T_rollbase = T_cam_rcm @ psm_rollbase(psm[:, :3], tool)
    T_eef = wrist_frames(T_rollbase, psm[:, 3:6], j, tool)[:, 3]
    theta = theta_from_joints(T_cam_rcm, psm, j, tool)
    return T_eef.numpy(), theta.numpy()
