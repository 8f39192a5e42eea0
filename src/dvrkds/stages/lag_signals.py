"""The lag stage's signals (dvrkds.stages.lag): what the images show of the tool's motion, and the reference
motion on the joints' clock, read from ingest's tables.

Observed, per camera (a "view" of dvrkds.video_lag):
- `keypoint_view`: the DeepLabCut keypoints of the recording's files (rectified), when the manifest names
  them: the same points the reference projects;
- `centroid_view` otherwise: the centroid of the colour-only mask of each sampled rectified image.
Reference:
- `tracker_reference`, when the recording has tracker poses and the set a tracker.yaml: the end effector's
  origin and the two jaw tips of the tracked jaw frames, projected. The tracker sees the actual motion;
- `joint_reference` otherwise: the tool's six keypoints projected from the measured joints. Joint readings
  trail the motion where a joint moves slowly (backlash), so this estimate includes that lag too.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import torch

from dvrkds.camera import read_ros_stereo
from dvrkds.errors import InputError
from dvrkds.kinematics.arms import psm_rollbase, wrist_frames
from dvrkds.kinematics.tables import TOOLS
from dvrkds.labels.ground_truth import ground_truth, streams_from_table
from dvrkds.labels.observation import T_cam_psm_rcm
from dvrkds.registration import Registration, TrackerCalibration
from dvrkds.stages.features import rectified_keypoints
from dvrkds.stages.rectify import decode
from dvrkds.timeseries import resample
from dvrkds.tool import KEYPOINT_NAMES, LND_KEYPOINTS, keypoints_3d
from dvrkds.video_lag import mask_centroid
from dvrkds.vision.segmentation import HsvSegmenter

#: the keypoints the tracker reference has (the end effector's origin is the wrist-yaw axis centre)
TRACKER_KEYPOINTS = ("wrist_yaw", "jaw_1_tip", "jaw_2_tip")


def centroid_view(ingest_dir: Path, calib_dir: Path, name: str, side: str, max_frames: int,
                       segmenter: HsvSegmenter) -> tuple[np.ndarray, np.ndarray, int]:
    """Stamps (N,) and rectified mask centroids (N, 2) of up to max_frames images of one camera spread over
    the recording (NaN: no mask), and the number of its images recorded."""
    path = Path(ingest_dir) / f"images_{side}.parquet"
    if not path.is_file():
        raise InputError(f"{path} is missing; run the ingest stage first")
    pf = pq.ParquetFile(path)
    calib = read_ros_stereo(calib_dir)
    cam = calib.camera(side)
    m1, m2 = calib.rectification_maps(side, cv2.CV_16SC2)
    total = pf.metadata.num_rows
    stride = max(1, int(np.ceil(total / max_frames)))
    stamps, cents, row = [], [], 0
    for g in range(pf.num_row_groups):
        t = pf.read_row_group(g, columns=["stamp_ns", "data"])
        st, data = t["stamp_ns"].to_numpy(), t["data"].to_pylist()
        for k in range(len(st)):
            if (row + k) % stride == 0:
                try:
                    img = decode(data[k])
                except ValueError:
                    continue  # ingest keeps only decodable images; a bad one here is skipped, not fatal
                if img.shape[:2] != (cam.height, cam.width):
                    raise InputError(f"trajectory {name}: the {side} images are {img.shape[1]}x{img.shape[0]}, "
                                     f"calib/{Path(calib_dir).name}/{side}.yaml says {cam.width}x{cam.height}; use the "
                                     "calibration set of this camera (the manifest's field calibration)")
                rect = cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                stamps.append(int(st[k]))
                cents.append(mask_centroid(segmenter.segment(rect, side, row + k)))
        row += len(st)
    return np.asarray(stamps, np.int64), np.asarray(cents, np.float64).reshape(len(stamps), -1), total


def _pinhole(points: np.ndarray, camera) -> np.ndarray:
    """(G, K, 3) points in the rectified left camera frame -> (G, 2K) pixels (u0, v0, u1, v1, ...)."""
    z = np.where(points[..., 2] > 1e-3, points[..., 2], np.nan)
    uv = np.stack((camera.fx * points[..., 0] / z + camera.cx, camera.fy * points[..., 1] / z + camera.cy), -1)
    return uv.reshape(len(points), -1)


def _grid(t0: int, t1: int, grid_hz: float) -> np.ndarray:
    return t0 + np.round(np.arange(0, (t1 - t0) / 1e9, 1.0 / grid_hz) * 1e9).astype(np.int64)


def joint_reference(joints_path: Path, registration: Registration, camera, grid_hz: float,
                   max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A uniform grid (G,) of the joints' clock and the tool's keypoints projected from the measured joints
    there (G, 2K) in rectified pixels (NaN: joints not interpolated)."""
    jt = pq.read_table(joints_path, columns=["role", "stamp_ns", "position"]).to_pandas()
    streams = {}
    for role in ("psm", "jaw", "ecm"):
        rows = jt[jt["role"] == role]
        if len(rows) == 0:
            raise InputError(f"{joints_path}: no {role} joint rows; re-run ingest")
        streams[role] = (rows["stamp_ns"].to_numpy(np.int64), np.stack([np.asarray(v, np.float64) for v in rows["position"]]))
    grid = _grid(int(streams["psm"][0][0]), int(streams["psm"][0][-1]), grid_hz)
    vals, ok = {}, np.ones(len(grid), bool)
    for role, (st, v) in streams.items():
        vals[role], good = resample(st, v, grid, int(round(max_gap_s * 1e9)))
        ok &= good
    tool = TOOLS[registration.tool]
    psm, ecm = torch.as_tensor(np.nan_to_num(vals["psm"])), torch.as_tensor(np.nan_to_num(vals["ecm"]))
    jaw = torch.as_tensor(np.nan_to_num(vals["jaw"][:, 0]))
    frames = wrist_frames(T_cam_psm_rcm(ecm, registration) @ psm_rollbase(psm[:, :3], tool), psm[:, 3:6], jaw, tool)
    feats = _pinhole(keypoints_3d(frames).numpy(), camera)
    feats[~ok] = np.nan
    return grid, feats


def keypoint_view(ingest_dir: Path, dlc_file: Path, calib_dir: Path, side: str, min_likelihood: float,
                  names: tuple[str, ...] = KEYPOINT_NAMES) -> tuple[np.ndarray, np.ndarray, int]:
    """Stamps (N,) of one camera's recorded images and their DeepLabCut keypoints `names` in rectified
    pixels (N, 2K) (NaN below min_likelihood or without a row), and the number of images."""
    t = pq.read_table(Path(ingest_dir) / f"images_{side}.parquet", columns=["frame_index", "stamp_ns"])
    calib = read_ros_stereo(calib_dir)
    kp, conf = rectified_keypoints(dlc_file, calib, side, t["frame_index"].to_numpy(), min_likelihood, KEYPOINT_NAMES)
    kp = kp.reshape(len(kp), len(KEYPOINT_NAMES), 2)
    kp[conf <= 0] = np.nan
    pick = [KEYPOINT_NAMES.index(n) for n in names]
    return t["stamp_ns"].to_numpy().astype(np.int64), kp[:, pick].reshape(len(kp), -1), len(kp)


def tracker_reference(tracker_path: Path, tracker_yaml: Path, camera, grid_hz: float,
                      max_gap_s: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A uniform grid (G,) over the tracker's span and TRACKER_KEYPOINTS from its raw poses (interpolated)
    projected there (G, 6) (NaN: a marker's gap over max_gap_s); None without tracker poses or tracker.yaml."""
    if not Path(tracker_yaml).is_file() or not Path(tracker_path).is_file():
        return None
    table = pq.read_table(tracker_path)
    if table.num_rows == 0:
        return None
    calib = TrackerCalibration.read(tracker_yaml)
    streams = streams_from_table(table, calib, source=str(tracker_path))
    t0 = max(int(s.stamp_ns[0]) for s in streams.values())
    t1 = min(int(s.stamp_ns[-1]) for s in streams.values())
    if t1 - t0 < 1e9:
        return None
    grid = _grid(t0, t1, grid_hz)
    gt = ground_truth(streams, calib, grid, None, max_gap_s, smooth=False, source=str(tracker_path))
    tips = {k.name: np.array([*k.offset, 1.0]) for k in LND_KEYPOINTS}
    T1, T2 = gt.T_cam_jaw
    pts = np.stack([gt.T_cam_eef[:, :3, 3], (T1 @ tips["jaw_1_tip"])[:, :3], (T2 @ tips["jaw_2_tip"])[:, :3]], 1)
    feats = _pinhole(pts, camera)
    feats[~gt.valid] = np.nan
    return grid, feats
