"""Stage lag: the video's lag behind the joints of one trajectory, estimated from its images and joints.

`lag_trajectory(ingest_dir, calib_dir, out_dir, name, settings)` reads ingest/<traj>/ (`images_left.parquet`,
`joints.parquet`) and calib/<set>/ (left.yaml, right.yaml, registration.yaml) and writes out_dir/`lag.json`:

- `estimate_ms`, `confidence`, `r2`, `r2_other`, `frames` (sampled images with a mask the best fit used),
  `sampled`: dvrkds.video_lag.estimate_lag on up to `lag.max_frames` images per camera spread evenly over the
  recording;
- `video_lag_ms`: what `sync.lag: auto` applies: the estimate, or 0 when its confidence is below
  `lag.min_confidence` (then `low_confidence` is true and a warning names the trajectory);
- `search_ms`, `curve_ms`, `curve_r2`: the coarse scan, for a plot.

The observed signal is the centroid of the hsv back-end's colour-only masks (the `segment` section's
thresholds: no kinematic prior, which needs the lag) of the rectified left and right images. The
reference is the tool's keypoints projected from the measured joints (forward kinematics, the set's
registration, the rectified camera) on a `lag.grid_hz` grid of the joints' clock. It needs no tracker,
and it measures the video against the joint READINGS: a slow joint's reading trails the motion by about
half its backlash over its speed, which the estimate includes (docs/data.md, "Video lag").
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow.parquet as pq
import torch

from dvrkds.camera import read_ros_stereo
from dvrkds.errors import InputError
from dvrkds.kinematics.arms import psm_rollbase, wrist_frames
from dvrkds.kinematics.tables import TOOLS
from dvrkds.labels.observation import T_cam_psm_rcm
from dvrkds.params import Section
from dvrkds.registration import Registration
from dvrkds.stages.rectify import decode
from dvrkds.stages.segment import HSV_KEYS
from dvrkds.stages.segment import Settings as SegmentSettings
from dvrkds.timeseries import resample
from dvrkds.stages.suj_table import resolve_registration
from dvrkds.tool import keypoints_3d
from dvrkds.video_lag import estimate_lag, mask_centroid
from dvrkds.vision.segmentation import HsvSegmenter

LAG_FILE = "lag.json"


@dataclass(frozen=True)
class Settings:
    """params.yaml `lag` (the search), the `segment` section's hsv thresholds (the colour-only masks) and
    `sync.max_interpolation_gap_s` (joints are not interpolated across longer gaps)."""

    search_ms: tuple[float, float]
    coarse_step_ms: float
    exclusion_ms: float
    max_frames: int
    grid_hz: float
    min_confidence: float
    max_gap_s: float
    hsv: dict[str, Any]

    @classmethod
    def from_params(cls, params: Section) -> "Settings":
        p = params.section("lag")
        lo, hi = p.numbers("search_ms", length=2)
        if not lo < hi:
            raise InputError(f"params.yaml: lag.search_ms: need [low, high] with low < high, got [{lo:g}, {hi:g}]")
        seg = SegmentSettings.from_params(params)
        return cls(search_ms=(lo, hi), coarse_step_ms=p.number("coarse_step_ms", positive=True),
                   exclusion_ms=p.number("exclusion_ms", positive=True), max_frames=p.integer("max_frames", minimum=30),
                   grid_hz=p.number("grid_hz", positive=True),
                   min_confidence=p.number("min_confidence", minimum=0),
                   max_gap_s=params.section("sync").number("max_interpolation_gap_s", positive=True),
                   hsv={k: getattr(seg, k) for k in HSV_KEYS})


def observed_centroids(ingest_dir: Path, calib_dir: Path, name: str, side: str, max_frames: int,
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


def joint_features(joints_path: Path, registration: Registration, camera, grid_hz: float,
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


def lag_trajectory(ingest_dir: Path | str, calib_dir: Path | str, out_dir: Path | str, name: str,
                   settings: Settings) -> dict[str, Any]:
    """Estimate one trajectory's video lag and write lag.json (module docstring). Returns its record."""
    ingest_dir, calib_dir, out = Path(ingest_dir), Path(calib_dir), Path(out_dir)
    cv2.setNumThreads(1)
    registration = resolve_registration(calib_dir / "registration.yaml", ingest_dir)
    seg = HsvSegmenter(**settings.hsv)
    views = [observed_centroids(ingest_dir, calib_dir, name, side, settings.max_frames, seg) for side in ("left", "right")]
    camera = read_ros_stereo(calib_dir).to_stereo_camera()
    grid, kinematic = joint_features(ingest_dir / "joints.parquet", registration, camera, settings.grid_hz, settings.max_gap_s)
    est = estimate_lag([v[:2] for v in views], grid, kinematic, settings.search_ms, settings.coarse_step_ms, settings.exclusion_ms)
    low = est.confidence < settings.min_confidence
    rec = {
        "trajectory": name, "estimate_ms": round(est.lag_ms, 3), "confidence": round(est.confidence, 4),
        "video_lag_ms": 0.0 if low else round(est.lag_ms, 3), "low_confidence": bool(low),
        "min_confidence": settings.min_confidence, "r2": est.r2, "r2_other": est.r2_other, "frames": est.frames,
        "sampled": int(sum(len(v[0]) for v in views)), "images": int(sum(v[2] for v in views)), "search_ms": list(settings.search_ms),
        "curve_ms": [float(x) for x in est.curve_ms], "curve_r2": [None if not np.isfinite(x) else round(float(x), 5) for x in est.curve_r2],
    }
    if low:
        print(f"warning: trajectory {name}: video lag estimate {est.lag_ms:.0f} ms has low confidence "
              f"({est.confidence:.2f} < lag.min_confidence {settings.min_confidence:g}); sync.lag auto keeps 0 ms "
              f"(set sync.lag to a number of ms to override)", file=sys.stderr, flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / LAG_FILE).write_text(json.dumps(rec, indent=1))
    return rec


def read_lag(lag_dir: Path | str) -> dict[str, Any]:
    """lag.json of one trajectory (module docstring); one line when missing or unreadable."""
    path = Path(lag_dir) / LAG_FILE
    if not path.is_file():
        raise InputError(f"{path} is missing; run the lag stage first")
    try:
        rec = json.loads(path.read_text())
        float(rec["video_lag_ms"]), float(rec["estimate_ms"])
    except (ValueError, KeyError, TypeError):
        raise InputError(f"{path}: not a lag record (video_lag_ms, estimate_ms); re-run the lag stage") from None
    return rec
