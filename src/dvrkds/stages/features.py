"""Stage features: shaft edge lines of every mask and the DeepLabCut keypoints, in rectified pixels.

`features_trajectory(sync_dir, segment_dir, calib_dir, out_dir, keypoints, settings)` writes
out_dir/`features.parquet`, one row per pair of sync's frames.parquet, in its order:
pair_index int32 (sync's: the pair's index in the recording);
lines_left / lines_right fixed_size_list<float64>[4]: two edges (theta0, rho0, theta1, rho1) in
rectified px, HoughLines convention (x cos theta + y sin theta = rho, theta in [0, pi)), in
increasing rho; NaN when not valid; lines_valid_left / lines_valid_right bool;
keypoints_left / keypoints_right fixed_size_list<float64>[12]: six (x, y) rectified px in
`dvrkds.tool.KEYPOINT_NAMES` order (DeepLabCut raw-image detections undistorted and rectified with
calib/<set>/left.yaml, right.yaml); NaN where the DLC file has no row for the frame;
keypoint_conf_left / keypoint_conf_right fixed_size_list<float64>[6]: DLC likelihood, 0 where
flagged (likelihood below `min_likelihood`, or no detection); plus `qc.json`.

A DeepLabCut row is found by the image's frame number in its camera's recording (sync's
left_frame_index / right_frame_index), a mask by its pair_index: never by a row position.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.errors import InputError
from dvrkds.params import Section
from dvrkds.vision.dlc import dlc_keypoints, read_dlc
from dvrkds.vision.lines import shaft_lines
from dvrkds.vision.parallel import map_chunks


@dataclass(frozen=True)
class Settings:
    """params.yaml `features`: Canny thresholds and Hough votes of the shaft lines, and the DeepLabCut
    likelihood below which a keypoint gets confidence 0."""

    canny_low: float
    canny_high: float
    hough_threshold: int
    min_likelihood: float
    prior: bool  # the lines of theta_obs's projected shaft guide the search (labels' theta_obs)
    prior_offset_px: float
    max_width: int  # wider masks: lines searched at 1/k size (shaft_lines' max_width)

    @classmethod
    def from_params(cls, params: Section) -> "Settings":
        p = params.section("features")
        out = cls(canny_low=p.number("canny_low", minimum=0), canny_high=p.number("canny_high", minimum=0),
                  hough_threshold=p.integer("hough_threshold", minimum=1), min_likelihood=p.number("min_likelihood", minimum=0),
                  prior=p.boolean("prior"), prior_offset_px=p.number("prior_offset_px", positive=True),
                  max_width=p.integer("max_width", minimum=0))
        if out.canny_low > out.canny_high:
            raise InputError(f"params.yaml: features.canny_low ({out.canny_low:g}) is above features.canny_high ({out.canny_high:g})")
        if out.min_likelihood > 1:
            raise InputError(f"params.yaml: features.min_likelihood: {out.min_likelihood:g} is not a likelihood from 0 to 1")
        return out

    def hough(self) -> dict[str, Any]:
        """shaft_lines' keyword arguments."""
        return dict(canny_low=self.canny_low, canny_high=self.canny_high, hough_threshold=self.hough_threshold,
                    prior_offset_px=self.prior_offset_px, max_width=self.max_width)


def expected_lines(labels_dir: Path, camera) -> dict[int, np.ndarray]:
    """{pair: (2, 2, 2) (left, right) x two edges x (theta, rho)} of the shaft of each valid theta_obs
    (labels.parquet; the tool of labels' qc.json), projected in `camera` (a StereoCamera)."""
    from dvrkds.kinematics.tables import TOOLS
    from dvrkds.render.priors import prior_shaft_edges
    from dvrkds.stages.labels import labels_tool

    lab_path, qc_path = Path(labels_dir) / "labels.parquet", Path(labels_dir) / "qc.json"
    for path in (lab_path, qc_path):
        if not path.is_file():
            raise InputError(f"{path} is missing; run the labels stage first (features.prior is true)")
    lab = pq.read_table(lab_path, columns=["pair_index", "theta_obs", "obs_valid"])
    ok = np.asarray(lab["obs_valid"].to_pylist(), bool)
    if not ok.any():
        return {}
    pairs = np.asarray(lab["pair_index"].to_pylist())[ok]
    theta = np.asarray(lab["theta_obs"].to_pylist(), np.float64)[ok]
    lines = prior_shaft_edges(theta, TOOLS[labels_tool(qc_path)], camera)
    return {int(p): lines[i] for i, p in enumerate(pairs) if np.isfinite(lines[i]).all()}


def keypoint_files(record: dict, raw: Path, trajectory: str) -> dict[str, Path]:
    """{side: DeepLabCut file} of a manifest record's `keypoints` (paths relative to data/raw, `raw`);
    one line naming the trajectory when a named file does not exist or lies outside the trajectory's
    folder data/raw/<trajectory>/, the item dep that tracks it (stages.yaml)."""
    kp = record.get("keypoints") or {}
    files = {}
    folder = Path(os.path.realpath(Path(raw) / trajectory))
    for side in ("left", "right"):
        rel = kp.get(side) if isinstance(kp, dict) else None
        if rel:
            path = Path(raw) / str(rel)
            if Path(str(rel)).is_absolute() or folder not in Path(os.path.realpath(path)).parents:
                raise InputError(f"data/raw/manifest.yaml: trajectory {trajectory}: keypoints.{side} {rel} lies outside "
                                 f"data/raw/{trajectory}/; put the DeepLabCut files there (that folder is tracked)")
            if not path.is_file():
                raise InputError(f"data/raw/manifest.yaml: trajectory {trajectory}: keypoints.{side} file {path} does not exist")
            files[side] = path
    return files


def _fsl(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(values, np.float64).reshape(-1), pa.float64()), width)


def _lines_group(task: tuple) -> list[tuple]:
    """(masks.parquet, row group, Hough options, {pair: (2, 2, 2) expected lines (left, right)}) ->
    [(pair, left lines (4,), left valid, right lines, right valid)]."""
    src, g, hough, expected = task
    cv2.setNumThreads(1)
    t = pq.ParquetFile(src).read_row_group(g)
    out = []
    for p, a, b in zip(t["pair_index"].to_pylist(), t["mask_left"].to_pylist(), t["mask_right"].to_pylist()):
        row: list[Any] = [int(p)]
        for k, data in enumerate((a, b)):
            m = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
            e = expected.get(int(p))
            r = shaft_lines(m, **hough, expected=None if e is None else e[k])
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
                        keypoints: dict[str, Optional[Path]], settings: Settings,
                        labels_dir: Path | str | None = None) -> dict[str, Any]:
    """Shaft lines and rectified keypoints of one trajectory (see the module docstring), lines in
    the frame pool of `dvrkds.vision.parallel` when one was started. keypoints: {side: DeepLabCut
    file} for the sides that have one; labels_dir: the labels stage's folder (read when settings.prior)."""
    from dvrkds.camera import read_ros_stereo
    from dvrkds.tool import KEYPOINT_NAMES

    min_likelihood = settings.min_likelihood
    out = Path(out_dir)
    calib = read_ros_stereo(calib_dir)
    frames = pq.read_table(Path(sync_dir) / "frames.parquet", columns=["pair_index", "left_frame_index", "right_frame_index"])
    kps = {s: rectified_keypoints(keypoints.get(s), calib, s, frames[f"{s}_frame_index"].to_numpy(), min_likelihood, KEYPOINT_NAMES)
           for s in ("left", "right")}
    src = Path(segment_dir) / "masks.parquet"
    hough = settings.hough()
    expected: dict[int, np.ndarray] = {}
    if settings.prior:
        if labels_dir is None:
            raise InputError("params.yaml: features.prior is true, which needs the labels stage's folder of the trajectory")
        expected = expected_lines(Path(labels_dir), calib.to_stereo_camera())
    rows: list[tuple] = []
    for chunk in map_chunks(_lines_group, [(str(src), g, hough, expected) for g in range(pq.ParquetFile(src).num_row_groups)]):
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
    qc = {"pairs": n, "prior": settings.prior, "pairs_with_prior": len(expected),
          "lines_valid": {s: int(valid[s].sum()) for s in valid},
          "keypoints_flagged": {s: int((kps[s][1] == 0).sum()) for s in kps},
          "keypoint_files": {s: (str(keypoints.get(s)) if keypoints.get(s) else None) for s in ("left", "right")}}
    (out / "qc.json").write_text(json.dumps(qc, indent=1))
    return qc
