"""The base-to-base transform from the dVRK setup joints (SUJ) and its robust mean over a recording.

The dVRK's SUJ component (sawIntuitiveResearchKit, mtsIntuitiveResearchKitSUJ) gives each arm's
base (RCM) frame in the patient cart's frame, `T_cart_base` (its `local/measured_cp`; for the
reference arm, the ECM, `measured_cp` is the same pose). A PSM's base frame in the ECM's is then
`inv(T_cart_ecm) @ T_cart_psm`. A PSM's `measured_cp` is instead given in the ECM tip frame
(`inv(T_cart_ecm @ T_ecm_tip) @ T_cart_psm`), which moves with the ECM joints: `T_ecm_tip @ it` is
the same base-to-base transform. docs/data.md (Calibration sets) gives the sources.
"""

from __future__ import annotations

import numpy as np

from dvrkds.geometry import so3_exp, so3_log


def base_to_base(T_cart_ecm: np.ndarray, T_cart_psm: np.ndarray) -> np.ndarray:
    """(N, 4, 4) ECM base and (N, 4, 4) PSM base in the cart frame -> (N, 4, 4) T_ecm_psm."""
    return np.linalg.inv(np.asarray(T_cart_ecm, np.float64)) @ np.asarray(T_cart_psm, np.float64)


def robust_mean_transform(T: np.ndarray, iterations: int = 20) -> np.ndarray:
    """(N, 4, 4) samples of one rigid transform -> (4, 4): the per-axis median of the translations
    and the geodesic (L1) median of the rotations (Weiszfeld iterations from the chordal mean), so a
    few outliers (a sample taken while an arm was clutched) do not pull it."""
    T = np.asarray(T, np.float64).reshape(-1, 4, 4)
    if len(T) == 0:
        raise ValueError("robust_mean_transform: no samples")
    R = T[:, :3, :3]
    # chordal mean: the rotation nearest (Frobenius) to the sum of the samples
    U, _, Vt = np.linalg.svd(R.sum(0))
    mean = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    for _ in range(iterations):
        v = so3_log(np.swapaxes(mean, -1, -2)[None] @ R)  # (N, 3) residuals in the mean's frame
        d = np.linalg.norm(v, axis=1)
        w = 1.0 / np.maximum(d, 1e-12)
        step = (v * w[:, None]).sum(0) / w.sum()
        mean = mean @ so3_exp(step[None])[0]
        if np.linalg.norm(step) < 1e-14:
            break
    out = np.eye(4)
    out[:3, :3] = mean
    out[:3, 3] = np.median(T[:, :3, 3], axis=0)
    return out


def deviation(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(N, 4, 4) samples against (4, 4) `T_ref` -> (largest translation offset in mm, largest
    rotation angle in degrees)."""
    T = np.asarray(T, np.float64).reshape(-1, 4, 4)
    if len(T) == 0:
        return 0.0, 0.0
    dt = np.linalg.norm(T[:, :3, 3] - T_ref[:3, 3], axis=1).max() * 1000.0
    da = np.linalg.norm(so3_log(T_ref[:3, :3].T[None] @ T[:, :3, :3]), axis=1).max()
    return float(dt), float(np.degrees(da))
