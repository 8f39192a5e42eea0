"""SurRoL-like arms (med-air/SurRoL's `Arm`, `Psm`, `Ecm` method names and semantics) on our
differentiable kinematics. Joint values are numpy arrays (rad, m); poses are 4x4 numpy arrays.
`get_current_position()` is the tip pose in the arm's RCM frame with the tool offset applied, as
in SurRoL and the dVRK's `local/measured_cp`; `base_pose` places the RCM frame in the world.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dvrkds.errors import JointLimitError, UnreachableError
from dvrkds.geometry import rotation_angle
from dvrkds.kinematics.chain import chain_fk
from dvrkds.kinematics.tables import LARGE_NEEDLE_DRIVER_400006, ChainTable, ToolTable, ecm_table, psm_table


def _rotation_error(R_target: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """(3, 3), (3, 3) -> (3,) rotation vector of R_target @ R^T (the orientation error in the base)."""
    E = R_target @ R.T
    angle = rotation_angle(E)
    axis = torch.stack((E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]))
    s = torch.sin(angle)
    if float(angle) < 1e-9:
        return axis / 2.0
    if float(s) < 1e-6:  # near pi: use the symmetric part
        M = (E + torch.eye(3, dtype=E.dtype)) / 2.0
        k = int(torch.argmax(torch.diagonal(M)))
        v = M[:, k] / torch.sqrt(M[k, k].clamp(min=1e-12))
        return v * angle
    return axis * (angle / (2.0 * s))


class Arm:
    """A serial dVRK arm.

    Args:
        table: the DH chain.
        base_pose: (4, 4) T_world_rcm.
        q0: initial joints (within limits).
    """

    def __init__(self, table: ChainTable, base_pose: np.ndarray | None = None, q0=None) -> None:
        self.table = table
        self.base_pose = np.eye(4) if base_pose is None else np.array(base_pose, dtype=np.float64)
        self.lower = table.lower
        self.upper = table.upper
        self._q = np.zeros(len(table.links)) if q0 is None else np.array(q0, dtype=np.float64)
        self._check_limits(self._q)

    # --- joints ---------------------------------------------------------------------------
    def get_joint_number(self) -> int:
        return len(self.table.links)

    def _check_limits(self, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.get_joint_number(),):
            raise JointLimitError(f"{self.table.name}: expected {self.get_joint_number()} joint values, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise JointLimitError(f"{self.table.name}: joint values must be finite, got {q.tolist()}")
        for value, lo, hi, link in zip(q, self.lower, self.upper, self.table.links):
            if value < lo - 1e-12 or value > hi + 1e-12:
                raise JointLimitError(
                    f"{self.table.name} joint '{link.name}' = {value:.6g} is outside its limits [{lo:.6g}, {hi:.6g}]"
                )

    def reset_joint(self, q) -> None:
        """Set the joints directly (limits checked)."""
        q = np.asarray(q, dtype=np.float64)
        self._check_limits(q)
        self._q = q.copy()

    def move_joint(self, q) -> None:
        """Move to joint values q (limits checked, a JointLimitError names the joint otherwise)."""
        self.reset_joint(q)

    def dmove_joint(self, dq) -> None:
        """Move by joint increments dq."""
        self.move_joint(self._q + np.asarray(dq, dtype=np.float64))

    def get_current_joint_position(self) -> np.ndarray:
        return self._q.copy()

    # --- Cartesian ------------------------------------------------------------------------
    def forward_kinematics(self, q) -> np.ndarray:
        """(n,) joints -> (4, 4) tip pose in the RCM frame."""
        qt = torch.as_tensor(np.asarray(q, dtype=np.float64))[None]
        return chain_fk(self.table, qt)[0].numpy()

    def get_current_position(self) -> np.ndarray:
        """(4, 4) tip pose in the RCM frame, tool offset applied."""
        return self.forward_kinematics(self._q)

    def get_world_pose(self) -> np.ndarray:
        """(4, 4) tip pose in the world frame."""
        return self.base_pose @ self.get_current_position()

    def inverse_kinematics(
        self,
        pose: np.ndarray,
        q_init=None,
        position_tolerance: float = 1e-6,
        rotation_tolerance: float = 1e-6,
        damping: float = 1e-3,
        max_iterations: int = 200,
        restarts: int = 8,
        seed: int = 0,
    ) -> np.ndarray:
        """Joint values reaching a tip pose in the RCM frame, by damped least squares.

        The Jacobian of (position, orientation error) is taken by autograd through the chain;
        each step is dq = J^T (J J^T + lambda^2 I)^-1 e, clamped to the joint limits. If the first
        start does not converge, random starts within the limits are tried.

        Raises:
            UnreachableError: no start converged within the joint limits.
        """
        target = torch.as_tensor(np.asarray(pose, dtype=np.float64))
        rng = np.random.default_rng(seed)
        starts = [self._q if q_init is None else np.asarray(q_init, dtype=np.float64)]
        starts += [rng.uniform(self.lower, self.upper) for _ in range(restarts)]
        lower, upper = torch.as_tensor(self.lower), torch.as_tensor(self.upper)
        best = (math.inf, math.inf, None)
        n = self.get_joint_number()

        def pose_of(q):
            return chain_fk(self.table, q[None])[0]

        for start in starts:
            q = torch.as_tensor(np.clip(start, self.lower, self.upper))
            for _ in range(max_iterations):
                T = pose_of(q)
                e_p = target[:3, 3] - T[:3, 3]
                e_r = _rotation_error(target[:3, :3], T[:3, :3])
                ep, er = float(torch.linalg.vector_norm(e_p)), float(torch.linalg.vector_norm(e_r))
                if ep + er < best[0] + best[1]:
                    best = (ep, er, q.clone())
                if ep <= position_tolerance and er <= rotation_tolerance:
                    return q.numpy().copy()
                J = torch.autograd.functional.jacobian(lambda x: _pose_vector(pose_of(x), T), q)
                e = torch.cat((e_p, e_r))
                A = J @ J.T + (damping**2) * torch.eye(6, dtype=J.dtype)
                dq = J.T @ torch.linalg.solve(A, e)
                q = torch.minimum(torch.maximum(q + dq[:n], lower), upper)
        raise UnreachableError(
            f"{self.table.name}: target pose is out of reach within the joint limits "
            f"(closest found: {best[0] * 1000:.3f} mm and {math.degrees(best[1]):.3f} deg away)"
        )

    def move(self, pose: np.ndarray) -> np.ndarray:
        """Move the tip to a pose (4, 4) in the RCM frame; returns the joint values reached."""
        q = self.inverse_kinematics(pose)
        self.move_joint(q)
        return q


def _pose_vector(T: torch.Tensor, T_ref: torch.Tensor) -> torch.Tensor:
    """(4, 4) -> (6,) position and small-angle orientation relative to T_ref, for the Jacobian."""
    dR = T[:3, :3] @ T_ref[:3, :3].T.detach()
    w = 0.5 * torch.stack((dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]))
    return torch.cat((T[:3, 3], w))


class Psm(Arm):
    """Patient Side Manipulator with a Large Needle Driver (400006 by default)."""

    def __init__(self, base_pose=None, q0=None, tool: ToolTable = LARGE_NEEDLE_DRIVER_400006, jaw0: float = 0.0) -> None:
        self.tool = tool
        super().__init__(psm_table(tool), base_pose, q0)
        self._jaw = 0.0
        self.move_jaw(jaw0)

    def move_jaw(self, angle: float) -> None:
        angle = float(angle)
        if not math.isfinite(angle) or angle < self.tool.jaw_min - 1e-12 or angle > self.tool.jaw_max + 1e-12:
            raise JointLimitError(
                f"PSM jaw = {angle:.6g} is outside its limits [{self.tool.jaw_min:.6g}, {self.tool.jaw_max:.6g}]"
            )
        self._jaw = angle

    def open_jaw(self, angle: float = math.radians(40.0)) -> None:
        self.move_jaw(angle)

    def close_jaw(self) -> None:
        self.move_jaw(0.0)

    def get_current_jaw_position(self) -> float:
        return self._jaw


class Ecm(Arm):
    """Endoscopic Camera Manipulator with a straight (or +/-30 degree) scope."""

    def __init__(self, base_pose=None, q0=None, scope_angle_deg: float = 0.0) -> None:
        super().__init__(ecm_table(scope_angle_deg), base_pose, q0)
        self.scene = None  # set by Scene, for render_image / get_centroid_proj

    def render_image(self, width: int = 640, height: int = 480) -> np.ndarray:
        """(height, width, 3) uint8 RGB image of the scene from the left camera (SurRoL's API)."""
        if self.scene is None:
            raise RuntimeError("this ECM is not part of a Scene")
        image = self.scene.render_images(width=width, height=height, sides=("left",))[0]
        return image[..., ::-1].copy()

    def get_centroid_proj(self, pos) -> np.ndarray:
        """World point (3,) -> (2,) normalised image coordinates in [-1, 1] of the left camera."""
        if self.scene is None:
            raise RuntimeError("this ECM is not part of a Scene")
        return self.scene.project_world_point(np.asarray(pos, dtype=np.float64), normalised=True)
