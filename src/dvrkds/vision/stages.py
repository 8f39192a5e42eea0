"""The per-trajectory work of the segment and features stages.

segment -> out_dir/`masks.parquet`: pair_index int32, mask_left, mask_right (binary: PNG of a
single-channel 0/255 mask in rectified pixels), rows in pair order; plus `qc.json` (back-end,
pairs, empty masks per side, mean tool area).

features -> out_dir/`features.parquet`: pair_index int32;
lines_left / lines_right fixed_size_list<float64>[4]: two edges (theta0, rho0, theta1, rho1) in
rectified px, HoughLines convention (x cos theta + y sin theta = rho, theta in [0, pi)), in
increasing rho; NaN when not valid; lines_valid_left / lines_valid_right bool;
keypoints_left / keypoints_right fixed_size_list<float64>[12]: six (x, y) rectified px in
`dvrkds.tool.KEYPOINT_NAMES` order (DeepLabCut raw-image detections undistorted and rectified with
calib/<set>/left.yaml, right.yaml); NaN where the DLC file has no row for the frame;
keypoint_conf_left / keypoint_conf_right fixed_size_list<float64>[6]: DLC likelihood, 0 where
flagged (likelihood below `min_likelihood`, or no detection); plus `qc.json`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.errors import InputError
from dvrkds.vision.dlc import dlc_keypoints, read_dlc
from dvrkds.vision.lines import shaft_lines
from dvrkds.vision.parallel import map_chunks
from dvrkds.vision.segmentation import make_segmenter

# single-channel 8-bit PNG, fast: no PNG row filter (masks are flat), zlib level 1 (~0.7 ms, ~3 KB)
PNG_MASK = [cv2.IMWRITE_PNG_COMPRESSION, 1] + ([cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE] if hasattr(cv2, "IMWRITE_PNG_FILTER") else [])
MASK_SCHEMA = pa.schema([("pair_index", pa.int32()), ("mask_left", pa.binary()), ("mask_right", pa.binary())])
_SEGMENTERS: dict[str, Any] = {}  # per worker process, by back-end configuration


def _fsl(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(values, np.float64).reshape(-1), pa.float64()), width)


def _segment_group(task: tuple) -> list[tuple[int, bytes, bytes, int, int]]:
    """(images.parquet, row group, back-end, options) -> [(pair, left PNG, right PNG, left area, right area)]."""
    src, g, backend, options = task
    cv2.setNumThreads(1)
    key = json.dumps([backend, options], sort_keys=True, default=str)
    if key not in _SEGMENTERS:
        _SEGMENTERS[key] = make_segmenter(backend, **options)
    seg = _SEGMENTERS[key]
    t = pq.ParquetFile(src).read_row_group(g)
    out = []
    for p, a, b in zip(t["pair_index"].to_pylist(), t["image_left"].to_pylist(), t["image_right"].to_pylist()):
        row: list[Any] = [int(p)]
        areas = []
        for side, data in (("left", a), ("right", b)):
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(f"{src}: pair {p}: the {side} rectified image cannot be decoded; re-run rectify")
            m = seg.segment(img, side, int(p))
            areas.append(int(cv2.countNonZero(m)))
            row.append(cv2.imencode(".png", m, PNG_MASK)[1].tobytes())
        out.append((*row, *areas))
    return out


def segment_trajectory(rectify_dir: Path | str, out_dir: Path | str, backend: str = "hsv", trajectory: str = "",
                       sam2_checkpoint: str = "", masks_dir: str = "", **hsv) -> dict[str, Any]:
    """Masks of every pair of one trajectory (see the module docstring), in the frame pool of
    `dvrkds.vision.parallel` when one was started. Returns the QC record."""
    src = Path(rectify_dir) / "images.parquet"
    out = Path(out_dir)
    options: dict[str, Any] = dict(trajectory=trajectory, sam2_checkpoint=sam2_checkpoint, masks_dir=masks_dir, **hsv)
    make_segmenter(backend, **options)  # fail early (and once) on a bad back-end configuration
    out.mkdir(parents=True, exist_ok=True)
    n_groups = pq.ParquetFile(src).num_row_groups
    pairs, empty, area = 0, {"left": 0, "right": 0}, []
    with pq.ParquetWriter(out / "masks.parquet", MASK_SCHEMA, compression="none") as w:
        for rows in map_chunks(_segment_group, [(str(src), g, backend, options) for g in range(n_groups)]):
            cols = list(zip(*rows)) if rows else [[]] * 5
            w.write_table(pa.table([pa.array(c, f.type) for c, f in zip(cols[:3], MASK_SCHEMA)], schema=MASK_SCHEMA))
            pairs += len(rows)
            for r in rows:
                empty["left"] += r[3] == 0
                empty["right"] += r[4] == 0
                area += [r[3], r[4]]
    qc = {"backend": backend, "pairs": pairs, "empty_masks": empty, "mean_area_px": float(np.mean(area)) if area else None}
    (out / "qc.json").write_text(json.dumps(qc, indent=1))
    return qc


def _lines_group(task: tuple) -> list[tuple]:
    """(masks.parquet, row group, Hough options) -> [(pair, left lines (4,), left valid, right lines, right valid)]."""
    src, g, hough = task
    cv2.setNumThreads(1)
    t = pq.ParquetFile(src).read_row_group(g)
    out = []
    for p, a, b in zip(t["pair_index"].to_pylist(), t["mask_left"].to_pylist(), t["mask_right"].to_pylist()):
        row: list[Any] = [int(p)]
        for data in (a, b):
            m = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
            r = shaft_lines(m, **hough)
            row += [r.lines.reshape(-1), r.valid]
        out.append(tuple(row))
    return out


def rectified_keypoints(dlc_path: Optional[Path], calib, side: str, frame_index: np.ndarray, min_likelihood: float,
                        names) -> tuple[np.ndarray, np.ndarray]:
    """(N, K*2) rectified keypoints and (N, K) confidences for the images `frame_index` of one camera."""
    n, k = len(frame_index), len(names)
    kp = np.full((n, k, 2), np.nan)
    conf = np.zeros((n, k))
    if dlc_path is None:
        return kp.reshape(n, -1), conf
    df = read_dlc(dlc_path)
    xy, like = dlc_keypoints(df, names)
    pos = {int(f): i for i, f in enumerate(df.index)}
    rows = np.array([pos.get(int(f), -1) for f in frame_index])
    have = rows >= 0
    if have.any():
        raw = xy[rows[have]].reshape(-1, 2)
        ok = np.all(np.isfinite(raw), axis=1)
        rect = np.full_like(raw, np.nan)
        if ok.any():
            rect[ok] = calib.rectify_points(raw[ok], side)
        kp[have] = rect.reshape(-1, k, 2)
        lk = like[rows[have]]
        lk = np.where(np.isfinite(lk) & np.all(np.isfinite(kp[have]), axis=2), lk, 0.0)
        conf[have] = np.where(lk >= min_likelihood, lk, 0.0)
    return kp.reshape(n, -1), conf


def features_trajectory(sync_dir: Path | str, segment_dir: Path | str, calib_dir: Path | str, out_dir: Path | str,
                        keypoints: Optional[dict[str, Optional[Path]]] = None, min_likelihood: float = 0.6,
                        canny_low: float = 50, canny_high: float = 150, hough_threshold: int = 20) -> dict[str, Any]:
    """Shaft lines and rectified keypoints of one trajectory (see the module docstring), lines in
    the frame pool of `dvrkds.vision.parallel` when one was started."""
    from dvrkds.camera.calibration import read_ros_stereo
    from dvrkds.tool import KEYPOINT_NAMES

    out = Path(out_dir)
    calib = read_ros_stereo(calib_dir)
    frames = pq.read_table(Path(sync_dir) / "frames.parquet", columns=["pair_index", "left_frame_index", "right_frame_index"])
    keypoints = keypoints or {}
    kps = {s: rectified_keypoints(keypoints.get(s), calib, s, frames[f"{s}_frame_index"].to_numpy(), min_likelihood, KEYPOINT_NAMES)
           for s in ("left", "right")}
    src = Path(segment_dir) / "masks.parquet"
    hough = dict(canny_low=canny_low, canny_high=canny_high, hough_threshold=hough_threshold)
    rows: list[tuple] = []
    for chunk in map_chunks(_lines_group, [(str(src), g, hough) for g in range(pq.ParquetFile(src).num_row_groups)]):
        rows += chunk
    pairs = frames["pair_index"].to_numpy()
    by_pair = {r[0]: r for r in rows}
    missing = [int(p) for p in pairs if int(p) not in by_pair]
    if missing:
        raise InputError(f"{src}: no masks for pairs {missing[:5]}...; re-run segment")
    rows = [by_pair[int(p)] for p in pairs]
    n = len(rows)
    lines = {s: np.array([r[1 + 2 * i] for r in rows]).reshape(n, 4) for i, s in enumerate(("left", "right"))}
    valid = {s: np.array([r[2 + 2 * i] for r in rows], bool) for i, s in enumerate(("left", "right"))}
    out.mkdir(parents=True, exist_ok=True)
    table = pa.table({
        "pair_index": pa.array(pairs, pa.int32()),
        "lines_left": _fsl(lines["left"], 4), "lines_right": _fsl(lines["right"], 4),
        "lines_valid_left": pa.array(valid["left"]), "lines_valid_right": pa.array(valid["right"]),
        "keypoints_left": _fsl(kps["left"][0], 12), "keypoints_right": _fsl(kps["right"][0], 12),
        "keypoint_conf_left": _fsl(kps["left"][1], 6), "keypoint_conf_right": _fsl(kps["right"][1], 6),
    })
    pq.write_table(table, out / "features.parquet", compression="zstd")
    qc = {"pairs": n,
          "lines_valid": {s: int(valid[s].sum()) for s in valid},
          "keypoints_flagged": {s: int((kps[s][1] == 0).sum()) for s in kps},
          "keypoint_files": {s: (str(keypoints.get(s)) if keypoints.get(s) else None) for s in ("left", "right")}}
    (out / "qc.json").write_text(json.dumps(qc, indent=1))
    return qc
