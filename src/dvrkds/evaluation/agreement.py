"""How far `dvrkds correct`'s poses lie from the evaluate stage's predictions of the same frames.

`dvrkds correct` passes each rectified image through the rectify stage's JPEG, as the offline path
read it, so the two should agree; a live Corrector does not, and differs by what a re-encoded pixel
moves the masks and lines. `agreement` measures either per frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from dvrkds.errors import InputError

#: issue 29's bounds on the position difference (mm)
MEDIAN_MM, MAX_MM = 0.1, 0.5


@dataclass(frozen=True)
class Agreement:
    """Per-frame differences over the frames both hold (mm, degrees)."""

    frames: int
    median_mm: float
    max_mm: float
    median_deg: float
    max_deg: float

    def line(self) -> str:
        met = self.median_mm <= MEDIAN_MM and self.max_mm <= MAX_MM
        return (f"{self.frames} frames: position median {self.median_mm:.3f} mm, max {self.max_mm:.3f} mm; rotation median "
                f"{self.median_deg:.3f} deg, max {self.max_deg:.3f} deg (bound: median <= {MEDIAN_MM} mm, max <= {MAX_MM} mm: "
                f"{'met' if met else 'NOT met'})")


def pose_differences(T_a: np.ndarray, T_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4, 4) x 2 -> (position distance (N,) m, geodesic angle (N,) rad) between paired poses."""
    d = np.linalg.norm(T_a[:, :3, 3] - T_b[:, :3, 3], axis=1)
    R = np.einsum("nji,njk->nik", T_a[:, :3, :3], T_b[:, :3, :3])
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return d, np.arccos(cos)


def corrected_poses(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamp_ns (N,), T_cam_eef (N, 4, 4)) of a corrected bag's `/ARM/corrected/measured_cp`."""
    from dvrkds.bags import open_bag, pose_table, stack_column
    from dvrkds.geometry import quat_to_matrix

    with open_bag(bag) as b:
        topics = [t for t in b.topics if t.endswith("/corrected/measured_cp") and "/local/" not in t]
        if len(topics) != 1:
            raise InputError(f"{bag}: expected one /ARM/corrected/measured_cp topic (a `dvrkds correct` output), found {topics}")
        table = pose_table(b, topics[0])
    T = np.tile(np.eye(4), (len(table), 1, 1))
    if len(table):
        T[:, :3, :3] = quat_to_matrix(stack_column(table, "quaternion"))
        T[:, :3, 3] = stack_column(table, "position")
    return table["stamp_ns"].to_numpy(np.int64), T


def predicted_poses(predictions: Path, trajectory: str) -> tuple[np.ndarray, np.ndarray]:
    """(stamp_ns (N,), T_cam_eef_hat (N, 4, 4)) of one trajectory in an evaluate predictions file."""
    t = pq.read_table(predictions, columns=["trajectory", "stamp_ns", "T_cam_eef_hat"]).to_pandas()
    t = t[t.trajectory == trajectory]
    if t.empty:
        raise InputError(f"{predictions}: no predictions of {trajectory}; give a trajectory of that split")
    return t.stamp_ns.to_numpy(np.int64), np.stack([np.asarray(v, np.float64).reshape(4, 4) for v in t.T_cam_eef_hat])


def agreement(bag: Path, predictions: Path, trajectory: str) -> Agreement:
    """The differences between a corrected bag and the predictions of `trajectory`, on the stamps both
    hold; InputError when they share none."""
    s_bag, T_bag = corrected_poses(bag)
    s_pred, T_pred = predicted_poses(predictions, trajectory)
    common, i, j = np.intersect1d(s_bag, s_pred, return_indices=True)
    if len(common) == 0:
        raise InputError(f"{bag}: none of its stamps are in {predictions} for {trajectory}; correct that trajectory")
    d, a = pose_differences(T_bag[i], T_pred[j])
    return Agreement(len(common), float(np.median(d)) * 1e3, float(d.max()) * 1e3, float(np.degrees(np.median(a))),
                     float(np.degrees(a.max())))
