"""Stage sync: stereo pairs at `sync.rate_hz`, the joints interpolated at the kept pairs' stamps.

`sync_trajectory(ingest_dir, lag_dir, out_dir, settings)` reads ingest/<traj>/ (under data/interim)
(`images_*.parquet` stamps only, `joints.parquet`) and lag/<traj>/lag.json, and writes out_dir/:

- `frames.parquet`: one row per kept stereo pair, in stamp order: pair_index (the pair's index among
  ALL stereo pairs of the recording, so at 15 Hz from a 30 Hz camera 0, 2, 4, ...: every later stage
  keys its rows by it), stamp_ns (left header stamp), right_stamp_ns, left_frame_index,
  right_frame_index (rows of the ingest images tables, in recording order; = DeepLabCut rows),
  joints_stamp_ns (the same instant on the joints' and tracker's clock: stamp_ns minus the video lag),
  psm_q fixed_size_list<float64>[6], jaw float64, ecm_q fixed_size_list<float64>[4] (rad / m, the
  MEASURED joints linearly interpolated at joints_stamp_ns from the 100 Hz streams), joints_valid bool.
  An instant outside a stream, or between two samples more than `max_interpolation_gap_s` apart, is
  not interpolated (no extrapolation past gaps): its joints are NaN and joints_valid is False.
  The lag (`sync.lag`): `auto` applies the lag stage's `video_lag_ms` (its estimate, or 0 when that had
  low confidence), a number applies that many ms (0: none).
- `qc.json`: rate_hz, pairs (kept) of stereo_pairs (found), left / right frames without a partner
  (counts and frame indices), the left-right stamp offset (median / max, ms), invalid joint rows per
  stream, and the lag applied (video_lag_ms, lag_source auto | fixed, the lag stage's estimate_ms,
  confidence and low_confidence).

Pairing (`pair_stereo`): left and right frames are matched one-to-one by header stamp, each left
frame with the nearest right frame within the tolerance, scanning both sorted streams once.
Resampling (`pairs_at_rate`): for each point of a grid at rate_hz starting at the first pair's stamp,
the pair nearest to it within half a grid period is kept, each pair once at most. A 60 Hz camera
gives 30 Hz pairs at rate 30; a 30 Hz camera keeps every pair at 30 and every other pair at 15; 25 Hz
video keeps every pair at 30 (a grid point between two frames 40 ms apart has none within 16.7 ms).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.errors import InputError
from dvrkds.params import Section
from dvrkds.stages.lag import read_lag
from dvrkds.timeseries import resample

JOINT_WIDTH = {"psm": 6, "jaw": 1, "ecm": 4}
TIE_NS = 1_000  # pairs_at_rate: closer than this to half a grid period counts as halfway


@dataclass(frozen=True)
class Settings:
    """params.yaml `sync`: the output rate (Hz), the left-right stamp tolerance (ms) and the longest
    joint-sample gap interpolated across (s)."""

    rate_hz: float
    stereo_tolerance_ms: float
    max_interpolation_gap_s: float
    lag_ms: float | None  # None: auto (the lag stage's)

    @classmethod
    def from_params(cls, params: Section) -> "Settings":
        p = params.section("sync")
        raw = p.get("lag")
        if raw == "auto":
            lag = None
        elif isinstance(raw, (int, float)) and not isinstance(raw, bool) and np.isfinite(raw):
            lag = float(raw)
        else:
            raise InputError(f"params.yaml: sync.lag: {raw!r} is neither auto nor a number of ms")
        return cls(rate_hz=p.number("rate_hz", positive=True), stereo_tolerance_ms=p.number("stereo_tolerance_ms", minimum=0),
                   max_interpolation_gap_s=p.number("max_interpolation_gap_s", positive=True), lag_ms=lag)


def pair_stereo(left_ns: np.ndarray, right_ns: np.ndarray, tolerance_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Match sorted left and right stamps one-to-one: (left indices, right indices) of the pairs.

    A left frame takes the nearest unmatched right frame within tolerance_ns; a right frame that is
    nearer to the next left frame is left for it.
    """
    left_ns = np.asarray(left_ns, np.int64)
    right_ns = np.asarray(right_ns, np.int64)
    li, ri = [], []
    j, m = 0, len(right_ns)
    for i, t in enumerate(left_ns):
        while j < m and right_ns[j] < t - tolerance_ns:
            j += 1
        if j >= m:
            break
        # candidates j, j+1 (nearest to t)
        k = j
        if k + 1 < m and abs(int(right_ns[k + 1]) - int(t)) < abs(int(right_ns[k]) - int(t)):
            k += 1
        if abs(int(right_ns[k]) - int(t)) > tolerance_ns:
            continue
        # the next left frame may be nearer to this right frame
        if i + 1 < len(left_ns) and abs(int(left_ns[i + 1]) - int(right_ns[k])) < abs(int(t) - int(right_ns[k])):
            continue
        li.append(i)
        ri.append(k)
        j = k + 1
    return np.asarray(li, np.int64), np.asarray(ri, np.int64)


def pairs_at_rate(stamps_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """The pairs kept at rate_hz: indices into the sorted pair stamps (N,) -> (K,) increasing.

    Grid point k is at stamps_ns[0] + k / rate_hz, up to half a period past the last stamp; each
    takes the pair nearest to it (the earlier on a tie) when that pair is within half a period. A
    pair halfway between two grid points (to TIE_NS) belongs to neither, so exact clocks do not go
    either way on nanosecond rounding; and a pair is kept once at most.
    """
    stamps = np.asarray(stamps_ns, np.int64)
    n = len(stamps)
    if n == 0:
        return np.zeros(0, np.int64)
    period = 1e9 / float(rate_hz)
    count = int(np.floor((int(stamps[-1]) - int(stamps[0])) / period + 0.5)) + 1
    grid = stamps[0] + np.round(np.arange(count) * period).astype(np.int64)
    hi = np.searchsorted(stamps, grid, side="left")  # the first pair at or after each grid point
    lo, hic = np.clip(hi - 1, 0, n - 1), np.minimum(hi, n - 1)
    take_lo = (hi >= n) | ((hi > 0) & (grid - stamps[lo] <= stamps[hic] - grid))
    nearest = np.where(take_lo, lo, hic)
    within = np.abs(stamps[nearest] - grid) < period / 2 - TIE_NS
    return np.unique(nearest[within])


def _fsl(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(values, np.float64).reshape(-1), pa.float64()), width)


def applied_lag(lag_dir: Path | str | None, settings: Settings) -> dict[str, Any]:
    """The lag sync applies and where it comes from: {video_lag_ms, lag_source, estimate_ms, confidence,
    low_confidence} (the estimate's fields None without a lag record)."""
    if settings.lag_ms is None and lag_dir is None:
        raise InputError("params.yaml: sync.lag is auto, which needs the lag stage's record (data/interim/lag/<trajectory>)")
    rec = read_lag(lag_dir) if lag_dir is not None and (settings.lag_ms is None or (Path(lag_dir) / "lag.json").is_file()) else {}
    out = {"estimate_ms": rec.get("estimate_ms"), "confidence": rec.get("confidence"), "low_confidence": rec.get("low_confidence")}
    if settings.lag_ms is None:
        return {"video_lag_ms": float(rec["video_lag_ms"]), "lag_source": "auto", **out}
    return {"video_lag_ms": settings.lag_ms, "lag_source": "fixed", **out}


def sync_trajectory(ingest_dir: Path | str, lag_dir: Path | str | None, out_dir: Path | str, settings: Settings) -> dict[str, Any]:
    """Pair, keep the pairs at settings.rate_hz and interpolate the joints at their instants (see the
    module docstring; lag_dir None: no lag record, only with a fixed sync.lag). Returns the QC record."""
    src, out = Path(ingest_dir), Path(out_dir)
    lag = applied_lag(lag_dir, settings)
    lag_ns = int(round(lag["video_lag_ms"] * 1e6))
    stamps = {}
    for side in ("left", "right"):
        path = src / f"images_{side}.parquet"
        if not path.exists():
            raise InputError(f"{path} is missing; run the ingest stage first")
        t = pq.read_table(path, columns=["frame_index", "stamp_ns"])
        stamps[side] = (t["frame_index"].to_numpy(), t["stamp_ns"].to_numpy())
    jt = pq.read_table(src / "joints.parquet", columns=["role", "stamp_ns", "position"]).to_pandas()
    tol = int(round(settings.stereo_tolerance_ms * 1e6))
    li_all, ri_all = pair_stereo(stamps["left"][1], stamps["right"][1], tol)
    kept = pairs_at_rate(stamps["left"][1][li_all], settings.rate_hz)  # indices among all pairs
    li, ri = li_all[kept], ri_all[kept]
    at = stamps["left"][1][li]
    joints_at = at - lag_ns
    res: dict[str, np.ndarray] = {}
    valid = np.ones(len(at), bool)
    invalid_counts = {}
    max_gap_s = settings.max_interpolation_gap_s
    for role, width in JOINT_WIDTH.items():
        rows = jt[jt["role"] == role]
        if len(rows) == 0:
            raise InputError(f"{src / 'joints.parquet'}: no {role} joint rows; re-run ingest")
        vals = np.stack([np.asarray(v, np.float64) for v in rows["position"]])
        if vals.shape[1] != width:
            raise InputError(f"{src / 'joints.parquet'}: {role} positions have {vals.shape[1]} values, expected {width}")
        v, ok = resample(rows["stamp_ns"].to_numpy(np.int64), vals, joints_at, int(round(max_gap_s * 1e9)))
        res[role] = v
        valid &= ok
        invalid_counts[role] = int((~ok).sum())
    out.mkdir(parents=True, exist_ok=True)
    n = len(at)
    table = pa.table({
        "pair_index": pa.array(kept, pa.int32()),
        "stamp_ns": pa.array(at, pa.int64()),
        "right_stamp_ns": pa.array(stamps["right"][1][ri], pa.int64()),
        "left_frame_index": pa.array(stamps["left"][0][li], pa.int32()),
        "right_frame_index": pa.array(stamps["right"][0][ri], pa.int32()),
        "joints_stamp_ns": pa.array(joints_at, pa.int64()),
        "psm_q": _fsl(res["psm"], 6),
        "jaw": pa.array(res["jaw"][:, 0], pa.float64()),
        "ecm_q": _fsl(res["ecm"], 4),
        "joints_valid": pa.array(valid, pa.bool_()),
    })
    pq.write_table(table, out / "frames.parquet", compression="zstd")
    um_l = np.setdiff1d(np.arange(len(stamps["left"][1])), li_all)
    um_r = np.setdiff1d(np.arange(len(stamps["right"][1])), ri_all)
    off = (stamps["right"][1][ri] - at) / 1e6 if n else np.zeros(0)
    qc = {
        "pairs": n, "stereo_pairs": int(len(li_all)), "rate_hz": settings.rate_hz,  # kept, of all found
        "left_frames": int(len(stamps["left"][1])), "right_frames": int(len(stamps["right"][1])),
        "unmatched_left": int(len(um_l)), "unmatched_right": int(len(um_r)),
        "unmatched_left_frames": stamps["left"][0][um_l].tolist()[:200],
        "unmatched_right_frames": stamps["right"][0][um_r].tolist()[:200],
        "stereo_offset_ms": {"median": float(np.median(off)) if n else None, "max_abs": float(np.abs(off).max()) if n else None},
        "tolerance_ms": settings.stereo_tolerance_ms, "max_interpolation_gap_s": max_gap_s,
        "joints_invalid": invalid_counts, "pairs_joints_invalid": int((~valid).sum()),
        **lag,
    }
    (out / "qc.json").write_text(json.dumps(qc, indent=1))
    return qc
