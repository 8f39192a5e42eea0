"""From Parquet shards to model-ready frames: masks decoded once and resized to the model's image
size (kept as uint8), keypoints, lines and theta_obs as float32, grouped by calibration set (one
rectified camera per batch)."""

from __future__ import annotations

import dataclasses
import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

from dvrkds.camera.model import StereoCamera
from dvrkds.correction.frame import frame_batch, resize_mask
from dvrkds.correction.training import FrameBatch
from dvrkds.dataset.reader import ShardReader
from dvrkds.errors import InputError

COLUMNS = ["trajectory", "scenario", "calib_set", "frame_index", "stamp_ns", "theta_obs", "T_cam_eef_obs",
           "T_cam_eef_gt", "jaw_gt", "gt_valid", "keypoints_left", "keypoints_right", "keypoint_conf_left",
           "keypoint_conf_right", "lines_left", "lines_right", "lines_valid_left", "lines_valid_right",
           "mask_left", "mask_right"]


def camera_from_projection(P_left, P_right, width: int, height: int) -> StereoCamera:
    """The rectified pair of a calibration set from its 3x4 projection matrices."""
    P_left, P_right = np.asarray(P_left, dtype=float).reshape(3, 4), np.asarray(P_right, dtype=float).reshape(3, 4)
    return StereoCamera(int(width), int(height), float(P_left[0, 0]), float(P_left[1, 1]), float(P_left[0, 2]),
                        float(P_left[1, 2]), float(-P_right[0, 3] / P_right[0, 0]))


@dataclass
class FrameSet:
    """Frames of some trajectories, in shard order, at the model's image size."""

    trajectory: np.ndarray  # (N,) str
    scenario: np.ndarray
    calib_set: np.ndarray
    frame_index: np.ndarray
    stamp_ns: np.ndarray
    masks: np.ndarray  # (N, 2, H, W) uint8 0..255
    keypoints: np.ndarray  # (N, 2, 6, 2) full-resolution px
    keypoint_conf: np.ndarray  # (N, 2, 6)
    lines: np.ndarray  # (N, 2, 2, 2)
    lines_valid: np.ndarray  # (N, 2)
    theta_obs: np.ndarray  # (N, 10)
    T_obs: np.ndarray  # (N, 4, 4)
    T_gt: np.ndarray  # (N, 4, 4)
    gt_valid: np.ndarray  # (N,)
    cameras: dict[str, StereoCamera]  # full resolution, per calibration set

    def __len__(self) -> int:
        return len(self.trajectory)

    def subset(self, keep: np.ndarray) -> "FrameSet":
        fields = {k: (v[keep] if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return FrameSet(**fields)

    def trajectories(self) -> list[str]:
        return list(dict.fromkeys(self.trajectory.tolist()))

    def batch(self, idx: np.ndarray, width: int, height: int, min_conf: float = 0.0) -> FrameBatch:
        """A FrameBatch of rows idx (all of one calibration set)."""
        sets = set(self.calib_set[idx].tolist())
        if len(sets) != 1:
            raise ValueError(f"a batch mixes calibration sets {sorted(sets)}")
        full = self.cameras[sets.pop()]
        return frame_batch(self.masks[idx], self.keypoints[idx], self.keypoint_conf[idx], self.lines[idx],
                           self.lines_valid[idx], self.theta_obs[idx], full, width, height, min_conf)

    def batches(self, batch_size: int, width: int, height: int, shuffle: bool = False, seed: int = 0,
                fraction: float = 1.0) -> Iterator[FrameBatch]:
        """Batches grouped by calibration set; shuffled (and subsampled to `fraction`) for training."""
        rng = np.random.default_rng(seed)
        for name in sorted(set(self.calib_set.tolist())):
            idx = np.flatnonzero(self.calib_set == name)
            if shuffle:
                idx = rng.permutation(idx)
                idx = idx[: max(1, int(round(len(idx) * fraction)))]
            for start in range(0, len(idx), batch_size):
                yield self.batch(idx[start:start + batch_size], width, height)

    def frame_step(self) -> np.ndarray:
        """(N,) the frame-index step of each row's trajectory: the median difference of its sorted
        frame indices (1 when sync kept every pair, 2 at half the camera rate, ...)."""
        step = np.ones(len(self.frame_index), np.int64)
        for name in np.unique(self.trajectory):
            rows = np.flatnonzero(self.trajectory == name)
            d = np.diff(np.sort(self.frame_index[rows]))
            d = d[d > 0]
            step[rows] = max(1, int(np.median(d))) if len(d) else 1
        return step

    def pair_block(self) -> np.ndarray:
        """(N,) which adjacent pair (see `adjacent_pairs`) a row can belong to: frame_index // (2 step)."""
        return self.frame_index // (2 * self.frame_step())

    def adjacent_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows (first (P,), second (P,)) of the pairs of adjacent frames: a frame and the next frame
        that sync kept of the same trajectory (frame_index + its step), the first at an even multiple
        of the step. The pairs do not overlap, so a per-pair draw can be made per `pair_block`."""
        order = np.lexsort((self.frame_index, self.trajectory))
        a, b = order[:-1], order[1:]
        step = self.frame_step()[a]
        keep = (self.trajectory[a] == self.trajectory[b]) & (self.frame_index[b] == self.frame_index[a] + step) \
            & ((self.frame_index[a] // step) % 2 == 0)
        return a[keep], b[keep]

    def pair_batches(self, batch_size: int, width: int, height: int, seed: int = 0) -> Iterator[FrameBatch]:
        """Shuffled training batches of `adjacent_pairs`: batch_size // 2 first frames, then their
        second frames in the same order (`FrameBatch.paired`); frames without a partner are left
        out. Grouped by calibration set (a trajectory has one)."""
        rng = np.random.default_rng(seed)
        first, second = self.adjacent_pairs()
        half = max(1, batch_size // 2)
        for name in sorted(set(self.calib_set.tolist())):
            on = self.calib_set[first] == name
            a, b = first[on], second[on]
            order = rng.permutation(len(a))
            for start in range(0, len(a), half):
                pick = order[start:start + half]
                yield dataclasses.replace(self.batch(np.concatenate([a[pick], b[pick]]), width, height), paired=True)


def decode_masks(batch: dict, width: int, height: int, where: object = "shards") -> np.ndarray:
    """(N, 2, height, width) uint8: the PNG masks of a shard batch (mask_left, mask_right; with
    trajectory and frame_index for the error), decoded and area-resized to the model's size."""
    out = np.empty((len(batch["mask_left"]), 2, height, width), np.uint8)
    for i in range(len(out)):
        for c, side in enumerate(("left", "right")):
            img = cv2.imdecode(np.frombuffer(batch[f"mask_{side}"][i], np.uint8), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputError(f"{where}: trajectory {batch['trajectory'][i]} frame {batch['frame_index'][i]}: mask_{side} "
                                 f"is not a decodable PNG; re-run the segment and shards stages (dvrkds run shards)")
            out[i, c] = resize_mask(img, width, height)
    return out


def load_frames(root, split, width: int, height: int, scenario=None, trajectory=None, threads: int | None = None) -> FrameSet:
    """Read the shards of `split` into a FrameSet with masks at width x height; the masks are
    decoded in `threads` threads (None: up to 4, as many as there are CPUs)."""
    reader = ShardReader(root, split=split, scenario=scenario, trajectory=trajectory)
    info = reader.info
    cameras = {name: camera_from_projection(c["P_left"], c["P_right"], c["width"], c["height"])
               for name, c in info.get("calibration_sets", {}).items() if "P_left" in c}
    parts: dict[str, list] = {k: [] for k in COLUMNS}
    masks = []
    # OpenCV releases the GIL while it decodes and resizes: one batch of frames a thread
    with ThreadPoolExecutor(threads or max(1, min(4, os.cpu_count() or 1))) as pool:
        pending: deque = deque()
        for b in reader.iter_batches(256, COLUMNS):
            for k in COLUMNS:
                if not k.startswith("mask_"):
                    parts[k].append(b[k])
            pending.append(pool.submit(decode_masks, b, width, height, root))
            if len(pending) > 8:  # a bounded number of encoded batches in memory
                masks.append(pending.popleft().result())
        masks += [p.result() for p in pending]
    cat = {k: np.concatenate(v) for k, v in parts.items() if v}
    missing = sorted(set(cat["calib_set"].tolist()) - set(cameras))
    if missing:
        raise InputError(f"{root}/meta/info.json: no camera matrices for calibration set(s) {', '.join(missing)}")
    frames = FrameSet(
        trajectory=cat["trajectory"].astype(str), scenario=cat["scenario"].astype(str), calib_set=cat["calib_set"].astype(str),
        frame_index=cat["frame_index"], stamp_ns=cat["stamp_ns"], masks=np.concatenate(masks),
        keypoints=np.stack((cat["keypoints_left"], cat["keypoints_right"]), axis=1).astype(np.float32),
        keypoint_conf=np.stack((cat["keypoint_conf_left"], cat["keypoint_conf_right"]), axis=1).astype(np.float32),
        lines=np.stack((cat["lines_left"], cat["lines_right"]), axis=1).astype(np.float32),
        lines_valid=np.stack((cat["lines_valid_left"], cat["lines_valid_right"]), axis=1).astype(bool),
        theta_obs=cat["theta_obs"].astype(np.float32), T_obs=cat["T_cam_eef_obs"], T_gt=cat["T_cam_eef_gt"],
        gt_valid=cat["gt_valid"].astype(bool), cameras=cameras,
    )
    # a frame without an observation (no joints at its instant: the recording's ends, a gap, a video lag
    # that moves the instant past the joints) has nothing to correct and nothing to train on
    observed = np.isfinite(frames.theta_obs).all(1)
    return frames if observed.all() else frames.subset(observed)
