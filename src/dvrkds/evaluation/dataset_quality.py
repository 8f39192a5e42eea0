"""The dataset measured against the simulator's hidden truth (data/raw/<trajectory>/truth.parquet,
which only a simulated campaign has): the tracker labels' accuracy, the uncorrected observation's
hand-eye error (what the model must correct) and the segmentation's IoU against the true masks."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq

from dvrkds.dataset import ShardReader
from dvrkds.dataset.manifest import read_manifest

#: every this many frames of a trajectory, the left mask is compared with the true one
IOU_EVERY = 10


@dataclass
class DatasetQuality:
    label_error_m: np.ndarray  # (N,) |T_cam_eef_gt - truth| position error of the frames with gt_valid
    observation_error_m: np.ndarray  # (M, 3) T_cam_eef_obs - truth, per axis, every frame
    iou: np.ndarray  # (K,) left-mask IoU of every IOU_EVERY-th frame


def measure(root: Path) -> DatasetQuality:
    """The shards of the workspace `root` (data/shards) against the hidden truth of its campaign."""
    manifest = {r["trajectory"]: r for r in read_manifest(root / "data/raw/manifest.yaml")}
    reader = ShardReader(root / "data/shards")
    cols = ["trajectory", "stamp_ns", "T_cam_eef_gt", "T_cam_eef_obs", "gt_valid", "mask_left"]
    gt_err, obs_err, ious = [], [], []
    for b in reader.iter_batches(512, cols):
        for name in dict.fromkeys(b["trajectory"].tolist()):
            sel = b["trajectory"] == name
            truth = pq.read_table(root / "data/raw" / manifest[name]["truth"], columns=["stamp_ns", "T_cam_eef_true", "mask_left_true"])
            row = {int(s): i for i, s in enumerate(truth.column("stamp_ns").to_numpy())}
            idx = np.array([row[int(s)] for s in b["stamp_ns"][sel]])
            T_true = np.asarray(truth.column("T_cam_eef_true").to_pylist()).reshape(-1, 4, 4)[idx]
            valid = b["gt_valid"][sel].astype(bool)
            gt_err.append(np.linalg.norm(b["T_cam_eef_gt"][sel][valid][:, :3, 3] - T_true[valid][:, :3, 3], axis=1))
            obs_err.append(b["T_cam_eef_obs"][sel][:, :3, 3] - T_true[:, :3, 3])
            masks_true = truth.column("mask_left_true").to_pylist()
            for k in range(0, int(sel.sum()), IOU_EVERY):
                m = cv2.imdecode(np.frombuffer(b["mask_left"][sel][k], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
                t = cv2.imdecode(np.frombuffer(masks_true[idx[k]], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
                ious.append((m & t).sum() / max((m | t).sum(), 1))
    return DatasetQuality(np.concatenate(gt_err), np.concatenate(obs_err), np.asarray(ious, dtype=np.float64))


def measure_dataset(root: Path) -> list[str]:
    """The demo's lines: the shards' contents, then label, observation and mask accuracy against
    the hidden truth, each beside its target."""
    q = measure(root)
    info = json.loads((root / "data/shards/meta/info.json").read_text())
    reader = ShardReader(root / "data/shards")
    gt = q.label_error_m * 1000
    obs = q.observation_error_m * 1000
    obs = obs[np.isfinite(obs).all(1)]  # frames without joints at their instant have no observation
    counts = ", ".join(f"{k} {v['trajectories']} trajectories / {v['frames']} frames" for k, v in info["splits"].items() if v["frames"])
    return [f"shards: {reader.count()} stereo frames in {len(reader.files)} file(s) under data/shards: {counts}",
            f"tracker labels vs truth: translation RMSE {np.sqrt((gt ** 2).mean()):.2f} mm over {len(gt)} frames with gt_valid (target <= 0.5 mm)",
            "uncorrected observation vs truth (what the model must correct): RMS x {:.2f}, y {:.2f}, z {:.2f} mm over {} frames"
            .format(*np.sqrt((obs ** 2).mean(0)), len(obs)),
            f"segmentation (left, every {IOU_EVERY}th frame): mean IoU {np.mean(q.iou):.3f} against the true masks (target >= 0.90)"]
