"""Stage lag: the video's lag behind the joints of one trajectory, estimated from its images and joints.

`lag_trajectory(ingest_dir, calib_dir, out_dir, name, settings, keypoints)` reads ingest/<traj>/
(`images_*.parquet`, `joints.parquet`, `tracker.parquet`), calib/<set>/ (left.yaml, right.yaml,
registration.yaml, tracker.yaml when there) and the trajectory's DeepLabCut files when the manifest names
them, and writes out_dir/`lag.json`:

- `estimate_ms`, `confidence`, `r2`, `r2_other`, `frames` (observed frames the best fit used), `sampled`:
  dvrkds.video_lag.estimate_lag of the observed views against the reference (dvrkds.stages.lag_signals;
  `observed` keypoints | centroids, `reference` tracker | joints);
- `spread_ms`: how far apart the estimates of the recording's two halves are (its precision);
- `video_lag_ms`: what `sync.lag: auto` applies: the estimate, or 0 when its confidence is below
  `lag.min_confidence` or its spread over `lag.max_spread_ms` (then `low_confidence` is true and a
  warning names the trajectory);
- `search_ms`, `curve_ms`, `curve_r2`: the coarse scan, for a plot.

Which signals: keypoints observed when DeepLabCut files exist (else mask centroids of up to
`lag.max_frames` images per camera, colour-only: a kinematic prior would need the lag), against the
tracker when the recording has one and its set a tracker.yaml (else the joints). With centroids the
reference is always the joints: the tracker gives only a few points of the tool, too few to explain a
mask's centroid.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dvrkds.errors import InputError
from dvrkds.params import Section
from dvrkds.stages.segment import HSV_KEYS
from dvrkds.stages.segment import Settings as SegmentSettings

LAG_FILE = "lag.json"
SIDES = ("left", "right")


@dataclass(frozen=True)
class Settings:
    """params.yaml `lag` (the search), the `segment` section's hsv thresholds (the colour-only masks),
    `features.min_likelihood` (DeepLabCut keypoints below it are not used) and
    `sync.max_interpolation_gap_s` (the reference is not interpolated across longer gaps)."""

    search_ms: tuple[float, float]
    coarse_step_ms: float
    exclusion_ms: float
    max_frames: int
    grid_hz: float
    min_confidence: float
    max_spread_ms: float
    max_gap_s: float
    min_likelihood: float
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
                   grid_hz=p.number("grid_hz", positive=True), min_confidence=p.number("min_confidence", minimum=0),
                   max_spread_ms=p.number("max_spread_ms", positive=True), max_gap_s=params.section("sync").number("max_interpolation_gap_s", positive=True),
                   min_likelihood=params.section("features").number("min_likelihood", minimum=0),
                   hsv={k: getattr(seg, k) for k in HSV_KEYS})


def lag_trajectory(ingest_dir: Path | str, calib_dir: Path | str, out_dir: Path | str, name: str, settings: Settings,
                   keypoints: dict[str, Path] | None = None) -> dict[str, Any]:
    """Estimate one trajectory's video lag and write lag.json (module docstring). keypoints: {side:
    DeepLabCut file} of the sides that have one. Returns the record."""
    # here, not at the top: sync reads lag.json through this module and needs none of this (torch among it)
    from dvrkds.camera import read_ros_stereo
    from dvrkds.stages.lag_signals import (TRACKER_KEYPOINTS, centroid_view, joint_reference, keypoint_view,
                                           tracker_reference)
    from dvrkds.stages.rectify import check_sizes, recorded_topics
    from dvrkds.stages.suj_table import resolve_registration
    from dvrkds.tool import KEYPOINT_NAMES
    from dvrkds.video_lag import estimate_lag, split_half_spread
    from dvrkds.vision.segmentation import HsvSegmenter

    ingest_dir, calib_dir, out = Path(ingest_dir), Path(calib_dir), Path(out_dir)
    cv2.setNumThreads(1)
    calib = read_ros_stereo(calib_dir)
    check_sizes(name, recorded_topics(ingest_dir), calib, calib_dir)  # the first stage to read the camera
    camera = calib.to_stereo_camera()
    keypoints = {s: Path(f) for s, f in (keypoints or {}).items() if s in SIDES}
    reference = tracker_reference(ingest_dir / "tracker.parquet", calib_dir / "tracker.yaml", camera, settings.grid_hz,
                                  settings.max_gap_s) if keypoints else None
    if keypoints:
        observed = "keypoints"
        names = TRACKER_KEYPOINTS if reference is not None else KEYPOINT_NAMES
        views = [keypoint_view(ingest_dir, f, calib_dir, s, settings.min_likelihood, names) for s, f in keypoints.items()]
    else:
        observed = "centroids"
        seg = HsvSegmenter(**settings.hsv)
        views = [centroid_view(ingest_dir, calib_dir, name, s, settings.max_frames, seg) for s in SIDES]
    source = "tracker"
    if reference is None:
        source = "joints"
        registration = resolve_registration(calib_dir / "registration.yaml", ingest_dir)
        reference = joint_reference(ingest_dir / "joints.parquet", registration, camera, settings.grid_hz, settings.max_gap_s)
    grid, ref = reference
    est = estimate_lag([v[:2] for v in views], grid, ref, settings.search_ms, settings.coarse_step_ms, settings.exclusion_ms)
    spread = split_half_spread([v[:2] for v in views], grid, ref, est.lag_ms, settings.exclusion_ms, settings.coarse_step_ms)
    low = est.confidence < settings.min_confidence or not spread <= settings.max_spread_ms
    rec = {
        "trajectory": name, "estimate_ms": round(est.lag_ms, 3), "confidence": round(est.confidence, 4),
        "video_lag_ms": 0.0 if low else round(est.lag_ms, 3), "low_confidence": bool(low),
        "observed": observed, "reference": source, "spread_ms": None if not np.isfinite(spread) else round(spread, 3),
        "max_spread_ms": settings.max_spread_ms,
        "min_confidence": settings.min_confidence, "r2": est.r2, "r2_other": est.r2_other, "frames": est.frames,
        "sampled": int(sum(len(v[0]) for v in views)), "images": int(sum(v[2] for v in views)), "search_ms": list(settings.search_ms),
        "curve_ms": [float(x) for x in est.curve_ms], "curve_r2": [None if not np.isfinite(x) else round(float(x), 5) for x in est.curve_r2],
    }
    if low:
        why = (f"confidence {est.confidence:.2f} < lag.min_confidence {settings.min_confidence:g}"
               if est.confidence < settings.min_confidence else
               f"its two halves disagree by {spread:.0f} ms > lag.max_spread_ms {settings.max_spread_ms:g}"
               if np.isfinite(spread) else "a half of the recording has too few frames")
        print(f"warning: trajectory {name}: the video lag estimate {est.lag_ms:.0f} ms is not reliable ({why}); "
              f"sync.lag auto keeps 0 ms (set sync.lag to a number of ms to override)", file=sys.stderr, flush=True)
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
