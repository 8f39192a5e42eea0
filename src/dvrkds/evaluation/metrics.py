"""Pose-error metrics of the paper (section II.G), per trajectory, then mean +/- std across them.

Translation (mm): RMSE per axis of T_cam_eef's position; the Euclidean RMSE (RMS of the error
vector's length); and the paper's "norm" column, which is the RMSE between the NORMS of the
predicted and true position vectors (a range error, dominated by depth) — both are reported,
labelled. NRMSE divides an RMSE by the range (max - min) of the true values over the trajectory.
Reduction = (RMSE_uncorrected - RMSE_corrected) / RMSE_uncorrected. Rotation (deg): RMSE of the
roll, pitch, yaw of the relative rotation R_true^T R_hat (Euler as in dvrkds.geometry), and of its
geodesic angle.
"""

from __future__ import annotations

import math

import numpy as np

AXES = ("x", "y", "z")


def _euler_rpy(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 3) roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    pitch = np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.stack((roll, pitch, yaw), axis=-1)


def geodesic_deg(R_hat: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """(N, 3, 3) pairs -> (N,) angle of R_true^T R_hat in degrees."""
    E = np.einsum("nji,njk->nik", R_true, R_hat)
    c = np.clip((np.trace(E, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(c))


def trajectory_metrics(T_hat: np.ndarray, T_true: np.ndarray) -> dict[str, float]:
    """Metrics of one trajectory.

    Args:
        T_hat, T_true: (N, 4, 4) predicted and true T_cam_eef (m).

    Returns:
        {rmse_x, rmse_y, rmse_z, rmse_euclidean, rmse_norm (mm), nrmse_x, nrmse_y, nrmse_z,
         nrmse_norm (%), rot_rmse_roll, rot_rmse_pitch, rot_rmse_yaw, rot_rmse_geodesic (deg)}.
    """
    p_hat, p_true = T_hat[:, :3, 3] * 1000.0, T_true[:, :3, 3] * 1000.0
    d = p_hat - p_true
    out: dict[str, float] = {}
    for i, a in enumerate(AXES):
        rmse = float(np.sqrt(np.mean(d[:, i] ** 2)))
        span = float(p_true[:, i].max() - p_true[:, i].min())
        out[f"rmse_{a}"] = rmse
        out[f"nrmse_{a}"] = 100.0 * rmse / span if span > 0 else math.nan
    out["rmse_euclidean"] = float(np.sqrt(np.mean((d**2).sum(-1))))
    n_hat, n_true = np.linalg.norm(p_hat, axis=-1), np.linalg.norm(p_true, axis=-1)
    out["rmse_norm"] = float(np.sqrt(np.mean((n_hat - n_true) ** 2)))
    span = float(n_true.max() - n_true.min())
    out["nrmse_norm"] = 100.0 * out["rmse_norm"] / span if span > 0 else math.nan
    E = np.einsum("nji,njk->nik", T_true[:, :3, :3], T_hat[:, :3, :3])
    rpy = np.degrees(_euler_rpy(E))
    for i, a in enumerate(("roll", "pitch", "yaw")):
        out[f"rot_rmse_{a}"] = float(np.sqrt(np.mean(rpy[:, i] ** 2)))
    out["rot_rmse_geodesic"] = float(np.sqrt(np.mean(geodesic_deg(T_hat[:, :3, :3], T_true[:, :3, :3]) ** 2)))
    return out


REDUCED = ("rmse_x", "rmse_y", "rmse_z", "rmse_euclidean", "rmse_norm", "rot_rmse_roll", "rot_rmse_pitch",
           "rot_rmse_yaw", "rot_rmse_geodesic")


def with_reduction(metrics: dict[str, float], uncorrected: dict[str, float]) -> dict[str, float]:
    """Add reduction_<metric> (%) against the same trajectory's uncorrected metrics."""
    out = dict(metrics)
    for k in REDUCED:
        base = uncorrected[k]
        out[f"reduction_{k}"] = 100.0 * (base - metrics[k]) / base if base > 0 else math.nan
    return out


def summarize(per_trajectory: list[dict[str, float]]) -> dict[str, tuple[float, float]]:
    """Mean and (population) std across trajectories of every metric."""
    keys = per_trajectory[0].keys()
    return {k: (float(np.mean([m[k] for m in per_trajectory])), float(np.std([m[k] for m in per_trajectory]))) for k in keys}
