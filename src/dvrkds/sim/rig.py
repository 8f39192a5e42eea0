"""A simulated lab set-up: the true geometry of a configuration and what its calibration files say.

A rig holds the truth (base-to-base transform, camera offset, the physical stereo camera,
tracker placement and marker offsets) and the nominal values a lab would have written to
calib/<set>/ (a registration off by a realistic amount, a camera calibration slightly off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dvrkds.camera import (
    DVRK_SD_LEFT_DISTORTION,
    DVRK_SD_LEFT_INTRINSICS,
    DVRK_SD_RIGHT_DISTORTION,
    DVRK_SD_RIGHT_INTRINSICS,
    DVRK_SD_SIZE,
    StereoCalibration,
    stereo_calibration_from_physical,
    write_ros_stereo,
)
from dvrkds.geometry import dvrk_to_opencv_camera
from dvrkds.kinematics.arms import ecm_fk
from dvrkds.registration import Registration, TrackerCalibration
from dvrkds.sim.arm import Ecm, Psm
from dvrkds.sim.scene import DEFAULT_ECM_Q, DEFAULT_JAW, DEFAULT_PSM_Q, Scene, psm_base_for_view


def _rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    R = {"x": [[1, 0, 0], [0, c, -s], [0, s, c]], "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]], "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]
    T = np.eye(4)
    T[:3, :3] = R
    return T


@dataclass
class Rig:
    """Truth and nominal calibration of one configuration ('seen' or 'novel')."""

    name: str
    T_ecm_psm_true: np.ndarray
    T_ecm_psm_nominal: np.ndarray
    T_tip_cam_true: np.ndarray
    T_tip_cam_nominal: np.ndarray
    camera_true: StereoCalibration
    camera_nominal: StereoCalibration
    psm_q0: np.ndarray
    ecm_q0: np.ndarray
    jaw0: float
    T_world_tracker: np.ndarray
    T_tip_marker: np.ndarray  # ECM marker in the ECM tip frame
    T_jaw_marker: dict[str, np.ndarray]  # jaw markers in their jaw frames

    def scene(self) -> Scene:
        """The TRUE scene (ECM RCM = world)."""
        return Scene(
            psm=Psm(self.T_ecm_psm_true, self.psm_q0, jaw0=self.jaw0),
            ecm=Ecm(np.eye(4), self.ecm_q0),
            camera=self.camera_true.to_stereo_camera(),
            T_tip_cam=self.T_tip_cam_true,
        )

    def registration(self) -> Registration:
        return Registration(self.T_ecm_psm_nominal, self.T_tip_cam_nominal)

    def tracker_calibration(self) -> TrackerCalibration:
        T_marker_cam = np.linalg.inv(self.T_tip_marker) @ self.T_tip_cam_true
        return TrackerCalibration(
            T_marker_cam,
            {k: np.linalg.inv(v) for k, v in self.T_jaw_marker.items()},
            {"ecm": "ecm_tip", "jaw_1": "jaw_1", "jaw_2": "jaw_2"},
        )

    def write_calibration(self, directory: Path) -> None:
        """calib/<set>/: left.yaml, right.yaml, registration.yaml, tracker.yaml (nominal values)."""
        directory.mkdir(parents=True, exist_ok=True)
        write_ros_stereo(directory, self.camera_nominal)
        self.registration().write(directory / "registration.yaml")
        self.tracker_calibration().write(directory / "tracker.yaml")

    def T_world_cam(self, ecm_q: np.ndarray) -> np.ndarray:
        """(T, 4) true ECM joints -> (T, 4, 4) true rectified left camera in the world."""
        return ecm_fk(torch.as_tensor(ecm_q, dtype=torch.float64)).numpy() @ self.T_tip_cam_true


def scale_intrinsics(intrinsics: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(fx, fy, cx, cy) of the 640x480 SD scope -> those of a `size` (W, H) sensor with the same optics:
    one scale, min(W / 640, H / 480), so that the SD field of view stays whole (for 16:9 the
    vertical one stays and the horizontal one widens), and the principal point kept at the same
    place relative to the image centre."""
    (W, H), (w0, h0) = size, DVRK_SD_SIZE
    s = min(W / w0, H / h0)
    fx, fy, cx, cy = intrinsics
    return np.array([fx * s, fy * s, (cx + 0.5 - w0 / 2) * s + W / 2 - 0.5, (cy + 0.5 - h0 / 2) * s + H / 2 - 0.5])


def _physical_camera(rng: np.random.Generator, spread: float,
                     size: tuple[int, int] = DVRK_SD_SIZE) -> tuple[StereoCalibration, StereoCalibration]:
    """(true, nominal) stereo calibrations of a `size` (W, H) sensor; `spread` scales how far this
    endoscope is from the reference dVRK SD scope (the same draws at any size)."""
    def jitter(values, rel, absolute):
        v = np.array(values, dtype=np.float64)
        return v * (1 + rel * rng.standard_normal(v.shape)) + absolute * rng.standard_normal(v.shape)

    li = jitter(DVRK_SD_LEFT_INTRINSICS, 0.004 * spread, 0.0) + np.r_[0, 0, 2.0 * spread * rng.standard_normal(2)]
    ri = jitter(DVRK_SD_RIGHT_INTRINSICS, 0.004 * spread, 0.0) + np.r_[0, 0, 2.0 * spread * rng.standard_normal(2)]
    ld = np.array(DVRK_SD_LEFT_DISTORTION) + np.r_[0.01 * spread * rng.standard_normal(2), 0, 0, 0]
    rd = np.array(DVRK_SD_RIGHT_DISTORTION) + np.r_[0.01 * spread * rng.standard_normal(2), 0, 0, 0]
    if tuple(size) != DVRK_SD_SIZE:
        li, ri = scale_intrinsics(li, size), scale_intrinsics(ri, size)
    W, H = size
    true = stereo_calibration_from_physical(W, H, left_intrinsics=li, right_intrinsics=ri, left_distortion=ld, right_distortion=rd)
    # What the lab's calibration found: focal lengths within ~0.05 %, principal points within ~0.12 px.
    li_n = li * (1 + 0.0005 * rng.standard_normal(4)) * np.r_[1, 1, 0, 0] + np.r_[0, 0, li[2:] + 0.12 * rng.standard_normal(2)]
    ri_n = ri * (1 + 0.0005 * rng.standard_normal(4)) * np.r_[1, 1, 0, 0] + np.r_[0, 0, ri[2:] + 0.12 * rng.standard_normal(2)]
    ld_n = ld + np.r_[0.003 * rng.standard_normal(2), 0, 0, 0]
    rd_n = rd + np.r_[0.003 * rng.standard_normal(2), 0, 0, 0]
    nominal = stereo_calibration_from_physical(W, H, left_intrinsics=li_n, right_intrinsics=ri_n, left_distortion=ld_n, right_distortion=rd_n)
    return true, nominal


def registration_error(T_ecm_psm: np.ndarray, ecm_q0: np.ndarray, T_tip_cam: np.ndarray, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """The nominal base-to-base transform a lab's registration would give: the truth moved by an
    error defined in the camera frame at the initial ECM pose, of the size the paper's data
    implies (about 2 mm in x and 11-12 mm in y and z, RMS: the uncorrected errors its Table I
    implies, each axis's corrected RMSE / (1 - its error reduction); Yang and Chua, "Real-time
    Capable Learning-based Visual Tool Pose Correction via Differentiable Simulation"): mostly a
    tilt about the camera's x axis and an offset along the view."""
    T_ecm_cam0 = ecm_fk(torch.as_tensor(ecm_q0, dtype=torch.float64)[None])[0].numpy() @ T_tip_cam
    sign = lambda: float(rng.choice([-1.0, 1.0]))  # noqa: E731
    rot = _rot("x", scale * sign() * rng.uniform(4.5, 6.0)) @ _rot("y", scale * rng.normal(0, 0.2)) @ _rot("z", scale * rng.normal(0, 0.5))
    rot[:3, 3] = scale * np.array([rng.normal(0, 0.0004), sign() * rng.uniform(0.001, 0.003), sign() * rng.uniform(0.008, 0.011)])
    return T_ecm_cam0 @ rot @ np.linalg.inv(T_ecm_cam0) @ T_ecm_psm


def make_rig(name: str, seed: int, size: tuple[int, int] = DVRK_SD_SIZE) -> Rig:
    """The 'seen' configuration, or a 'novel' one (other base-to-base transform, other initial
    joints, a recalibrated camera), its endoscope's images `size` (W, H) (scale_intrinsics)."""
    rng = np.random.default_rng(seed)
    novel = name != "seen"
    if novel:
        T_ecm_psm = psm_base_for_view(wrist_in_ecm=(-0.008, 0.006, -0.155), tilt_deg=58.0, heading_deg=-35.0)
        psm_q0 = np.array(DEFAULT_PSM_Q) + np.array([0.04, -0.03, 0.0, -0.5, -0.2, 0.3])
        ecm_q0 = np.array(DEFAULT_ECM_Q) + np.array([0.03, 0.05, 0.0, 0.1])
        camera_true, camera_nominal = _physical_camera(rng, spread=2.5, size=size)
    else:
        T_ecm_psm = psm_base_for_view()
        psm_q0, ecm_q0 = np.array(DEFAULT_PSM_Q), np.array(DEFAULT_ECM_Q)
        camera_true, camera_nominal = _physical_camera(rng, spread=1.0, size=size)
    # The rectified left camera sits in the ECM tip frame turned by the rectification rotation
    # and offset by the scope's optics: the nominal offset is the ideal one.
    R_rect = camera_true.left.R  # rectified <- raw left
    T_tip_raw = dvrk_to_opencv_camera() @ _rot("z", rng.normal(0, 0.3)) @ _rot("x", rng.normal(0, 0.3))
    T_tip_raw[:3, 3] = rng.normal(0, 0.0005, 3)
    T_raw_rect = np.eye(4)
    T_raw_rect[:3, :3] = R_rect.T
    T_tip_cam_true = T_tip_raw @ T_raw_rect
    T_tip_cam_nominal = dvrk_to_opencv_camera()
    T_ecm_psm_nominal = registration_error(T_ecm_psm, ecm_q0, T_tip_cam_nominal, rng, scale=1.25 if novel else 1.0)
    T_world_tracker = _rot("x", 180 + rng.normal(0, 5)) @ _rot("z", rng.uniform(-30, 30))
    T_world_tracker[:3, 3] = [rng.normal(0.0, 0.05), rng.normal(0.3, 0.05), rng.normal(0.6, 0.05)]
    T_tip_marker = _rot("y", 20.0)
    T_tip_marker[:3, 3] = [0.0, 0.02, -0.08]  # on the scope, 8 cm behind the tip
    T_jaw_marker = {}
    for k, sign in (("jaw_1", 1.0), ("jaw_2", -1.0)):
        T = _rot("z", sign * 10.0)
        T[:3, 3] = [sign * 0.004, 0.002, 0.0]
        T_jaw_marker[k] = T
    return Rig(name, T_ecm_psm, T_ecm_psm_nominal, T_tip_cam_true, T_tip_cam_nominal, camera_true, camera_nominal,
               psm_q0, ecm_q0, DEFAULT_JAW, T_world_tracker, T_tip_marker, T_jaw_marker)


#: Ranges of `random_scene`'s placements (uniform): they span the seen and the novel setups'
#: kind of variation (tilt, heading, wrist position in the view, initial joints) without being them.
RANDOM_TILT_DEG = (50.0, 70.0)
RANDOM_HEADING_DEG = (-70.0, 90.0)
RANDOM_WRIST_IN_ECM = ((-0.012, 0.012), (-0.004, 0.016), (-0.170, -0.150))
RANDOM_PSM_Q_SPREAD = np.array([0.06, 0.06, 0.0, 0.7, 0.3, 0.4])
RANDOM_ECM_Q_SPREAD = np.array([0.05, 0.07, 0.0, 0.15])


def random_scene(rng: np.random.Generator, camera_seed: int = 0) -> Scene:
    """A scene with a randomly placed PSM and initial joints (domain randomisation for synthetic
    pretraining, so that the network learns to read the images rather than one setup's bias), the
    camera of the seen rig (`camera_seed`) and the nominal camera mounting."""
    T_ecm_psm = psm_base_for_view(wrist_in_ecm=tuple(rng.uniform(lo, hi) for lo, hi in RANDOM_WRIST_IN_ECM),
                                  tilt_deg=float(rng.uniform(*RANDOM_TILT_DEG)), heading_deg=float(rng.uniform(*RANDOM_HEADING_DEG)))
    psm_q0 = np.array(DEFAULT_PSM_Q) + rng.uniform(-1, 1, 6) * RANDOM_PSM_Q_SPREAD
    ecm_q0 = np.array(DEFAULT_ECM_Q) + rng.uniform(-1, 1, 4) * RANDOM_ECM_Q_SPREAD
    base = make_rig("seen", camera_seed)
    return Scene(psm=Psm(T_ecm_psm, psm_q0, jaw0=DEFAULT_JAW), ecm=Ecm(np.eye(4), ecm_q0),
                 camera=base.camera_true.to_stereo_camera(), T_tip_cam=dvrk_to_opencv_camera())
