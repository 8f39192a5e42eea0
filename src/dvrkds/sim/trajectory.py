"""Teleoperation-like motion: minimum-jerk moves between random targets, control alternating
between the PSM and the ECM as in the paper (section II.C), jaw opening and closing, the end
effector kept in the field of view and every joint within its limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dvrkds.sim.scene import Scene
from dvrkds.tool import capsule_endpoints, keypoints_3d


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk profile s(tau) and ds/dtau for tau in [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau) ** 2
    return s, ds


@dataclass
class Segment:
    t0: float
    t1: float
    start: np.ndarray  # (11,) psm 6, jaw, ecm 4
    end: np.ndarray


class Trajectory:
    """Piecewise minimum-jerk joint motion, evaluated at any times.

    Layout of a state vector: psm (6), jaw (1), ecm (4).
    """

    def __init__(self, segments: list[Segment]) -> None:
        self.segments = segments
        self._t0 = np.array([s.t0 for s in segments])

    @property
    def duration(self) -> float:
        return self.segments[-1].t1

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) times (s) -> states (N, 11) and their time derivatives (N, 11)."""
        t = np.asarray(t, dtype=np.float64)
        idx = np.clip(np.searchsorted(self._t0, t, side="right") - 1, 0, len(self.segments) - 1)
        t0 = self._t0[idx]
        t1 = np.array([s.t1 for s in self.segments])[idx]
        a = np.stack([s.start for s in self.segments])[idx]
        b = np.stack([s.end for s in self.segments])[idx]
        dur = np.maximum(t1 - t0, 1e-9)
        s, ds = min_jerk((t - t0) / dur)
        return a + (b - a) * s[:, None], (b - a) * (ds / dur)[:, None]


#: Half-ranges of random targets around the nominal joints.
PSM_TARGET_RANGE = np.array([0.22, 0.18, 0.02, 1.4, 0.9, 0.9])
ECM_TARGET_RANGE = np.array([0.08, 0.06, 0.012, 0.12])


def in_view(scene: Scene, states: np.ndarray, margin_px: float = 30.0, depth=(0.05, 0.17)) -> bool:
    """True when every keypoint of every state (N, 11) is inside the left and right images with
    a margin, at a plausible depth."""
    psm = torch.as_tensor(states[:, :6])
    jaw = torch.as_tensor(states[:, 6])
    ecm = torch.as_tensor(states[:, 7:11])
    frames = scene.wrist_frames(psm, jaw, ecm)
    kp = keypoints_3d(frames).numpy()  # (N, K, 3)
    z = kp[..., 2]
    if np.any(z < depth[0]) or np.any(z > depth[1]):
        return False
    cam = scene.camera
    for shift in (0.0, cam.baseline):
        u = cam.fx * (kp[..., 0] - shift) / z + cam.cx
        v = cam.fy * kp[..., 1] / z + cam.cy
        if np.any(u < margin_px) or np.any(u > cam.width - margin_px) or np.any(v < margin_px) or np.any(v > cam.height - margin_px):
            return False
    # the shaft must enter from outside the wrist region (no view straight down the shaft)
    ends = capsule_endpoints(frames[:1])[0, 0].numpy()
    axis = ends[1] - ends[0]
    return abs(axis[2]) / np.linalg.norm(axis) < 0.9


def generate_trajectory(
    scene: Scene,
    duration: float,
    rng: np.random.Generator,
    psm_nominal: np.ndarray,
    ecm_nominal: np.ndarray,
    jaw_nominal: float = 0.5,
    psm_share: float = 0.65,
) -> Trajectory:
    """Random teleoperation for `duration` seconds starting at the nominal joints (which must be
    in view of `scene`'s true camera)."""
    psm_lo, psm_hi = scene.psm.lower + 1e-3, scene.psm.upper - 1e-3
    ecm_lo, ecm_hi = scene.ecm.lower + 1e-3, scene.ecm.upper - 1e-3
    state = np.concatenate((psm_nominal, [jaw_nominal], ecm_nominal)).astype(np.float64)
    segments: list[Segment] = []
    t = 0.0
    mover = "psm"
    while t < duration:
        length = float(rng.uniform(1.2, 3.0))
        target = state.copy()
        for _ in range(40):
            cand = state.copy()
            if mover == "psm":
                cand[:6] = np.clip(psm_nominal + rng.uniform(-1, 1, 6) * PSM_TARGET_RANGE, psm_lo, psm_hi)
                cand[6] = 0.0 if rng.uniform() < 0.3 else float(rng.uniform(0.1, 1.1))
            else:
                cand[7:] = np.clip(ecm_nominal + rng.uniform(-1, 1, 4) * ECM_TARGET_RANGE, ecm_lo, ecm_hi)
            path = state + (cand - state) * np.linspace(0, 1, 6)[:, None]
            if in_view(scene, path):
                target = cand
                break
        segments.append(Segment(t, t + length, state.copy(), target.copy()))
        # a short pause now and then, as an operator does
        state = target
        t += length
        if rng.uniform() < 0.3:
            pause = float(rng.uniform(0.2, 0.8))
            segments.append(Segment(t, t + pause, state.copy(), state.copy()))
            t += pause
        mover = "psm" if rng.uniform() < psm_share else "ecm"
    return Trajectory(segments)
