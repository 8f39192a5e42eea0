"""Writing the shards: per trajectory, join sync, segment, features and labels on pair_index (sync's
index of the pair in the recording, so rows of a resampled recording keep their frame numbers), then
pack trajectories (one row group each) into `{split}-{index:05d}-of-{count:05d}.parquet` files of
about `target_mb`, and write meta/info.json and meta/stats.json.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dvrkds.dataset.schema import FEATURES, NUMERIC, SCHEMA_VERSION, SHARD_PATTERN, feature_info, shard_name, shard_schema
from dvrkds.dataset.splits import SPLITS
from dvrkds.errors import InputError


@dataclass
class TrajectorySource:
    """Where one trajectory's pieces are (the upstream stages' per-trajectory folders)."""

    name: str
    scenario: str
    configuration: str
    calib_set: str
    split: str
    sync: Path
    segment: Path
    features: Path
    labels: Path
    rectify: Path | None = None

    def files(self, include_images: bool) -> list[Path]:
        out = [self.sync / "frames.parquet", self.segment / "masks.parquet", self.features / "features.parquet",
               self.labels / "labels.parquet"]
        if include_images:
            out.append((self.rectify or Path("?")) / "images.parquet")
        return out


def _read(path: Path, columns: list[str]) -> pa.Table:
    if not path.is_file():
        raise InputError(f"{path}: file not found; run the stage that writes it")
    try:
        t = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001
        raise InputError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0]})") from None
    missing = [c for c in columns if c not in t.column_names]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    return t.select(columns)


def _align(t: pa.Table, pairs: np.ndarray, path: Path) -> pa.Table:
    """Rows of t (with pair_index) in the order of `pairs`; a missing pair is an error."""
    idx = t.column("pair_index").to_numpy().astype(np.int64)
    pos = {int(p): i for i, p in enumerate(idx)}
    missing = [int(p) for p in pairs if int(p) not in pos]
    if missing:
        raise InputError(f"{path}: no row for pair_index {missing[0]} ({len(missing)} missing); re-run its stage")
    return t.take(pa.array([pos[int(p)] for p in pairs], pa.int64()))


def _lag_info(sync_dir: Path) -> dict:
    """meta/info.json's lag fields of one trajectory, from sync's qc.json: video_lag_ms (applied), lag_source
    (auto | fixed) and the lag stage's estimate, confidence and low-confidence flag (None without them)."""
    path = Path(sync_dir) / "qc.json"
    qc = json.loads(path.read_text()) if path.is_file() else {}
    return {"video_lag_ms": qc.get("video_lag_ms"), "lag_source": qc.get("lag_source"), "lag_estimate_ms": qc.get("estimate_ms"),
            "lag_confidence": qc.get("confidence"), "lag_low_confidence": qc.get("low_confidence")}


def trajectory_table(src: TrajectorySource, include_images: bool) -> pa.Table:
    """One trajectory's rows in the shard schema, in pair order."""
    frames_p, masks_p, feats_p, labels_p = src.files(False)
    frames = _read(frames_p, ["pair_index", "stamp_ns", "left_frame_index", "right_frame_index", "psm_q", "jaw", "ecm_q", "joints_valid"])
    pairs = frames.column("pair_index").to_numpy().astype(np.int64)
    masks = _align(_read(masks_p, ["pair_index", "mask_left", "mask_right"]), pairs, masks_p)
    fcols = ["pair_index"] + [f"{k}_{s}" for k in ("lines", "lines_valid", "keypoints", "keypoint_conf") for s in ("left", "right")]
    feats = _align(_read(feats_p, fcols), pairs, feats_p)
    labels = _align(_read(labels_p, ["pair_index", "T_cam_eef_gt", "jaw_gt", "gt_valid", "T_cam_eef_obs", "theta_obs"]), pairs, labels_p)
    n = len(pairs)
    cols = {
        "trajectory": pa.array([src.name] * n, pa.string()),
        "scenario": pa.array([src.scenario] * n, pa.string()),
        "configuration": pa.array([src.configuration] * n, pa.string()),
        "calib_set": pa.array([src.calib_set] * n, pa.string()),
        "frame_index": frames.column("pair_index"),
    }
    for name in ("left_frame_index", "right_frame_index", "stamp_ns", "psm_q", "jaw", "ecm_q", "joints_valid"):
        cols[name] = frames.column(name)
    for name in ("T_cam_eef_obs", "theta_obs", "T_cam_eef_gt", "jaw_gt", "gt_valid"):
        cols[name] = labels.column(name)
    for name in fcols[1:]:
        cols[name] = feats.column(name)
    cols["mask_left"], cols["mask_right"] = masks.column("mask_left"), masks.column("mask_right")
    if include_images:
        images_p = src.files(True)[-1]
        images = _align(_read(images_p, ["pair_index", "image_left", "image_right"]), pairs, images_p)
        cols["image_left"], cols["image_right"] = images.column("image_left"), images.column("image_right")
    schema = shard_schema(include_images)
    arrays = []
    for f in schema:
        col = cols[f.name]
        try:
            arrays.append(col.cast(f.type))
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            raise InputError(f"trajectory {src.name}: column {f.name} cannot be stored as {f.type} ({exc})") from None
    return pa.Table.from_arrays(arrays, schema=schema)


class _Stats:
    """Running per-element min / max / mean / std / count of the numeric columns (NaN ignored)."""

    def __init__(self) -> None:
        self.acc: dict[str, list[np.ndarray]] = {}

    def add(self, table: pa.Table) -> None:
        for name in NUMERIC:
            col = table.column(name)
            if pa.types.is_fixed_size_list(col.type):
                width = col.type.list_size
                vals = pc.list_flatten(col.combine_chunks()).to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, width)
            else:
                vals = col.to_numpy().astype(np.float64).reshape(-1, 1)
            ok = np.isfinite(vals)
            v0 = np.where(ok, vals, 0.0)
            a = self.acc.get(name)
            new = [np.where(ok, vals, np.inf).min(0), np.where(ok, vals, -np.inf).max(0), v0.sum(0), (v0 * v0).sum(0), ok.sum(0)]
            if a is None:
                self.acc[name] = new
            else:
                self.acc[name] = [np.minimum(a[0], new[0]), np.maximum(a[1], new[1]), a[2] + new[2], a[3] + new[3], a[4] + new[4]]

    def result(self) -> dict:
        out = {}
        for name, (mn, mx, s, ss, n) in self.acc.items():
            shape = list(FEATURES[name][1])
            nn = np.maximum(n, 1)
            mean = s / nn
            std = np.sqrt(np.maximum(ss / nn - mean * mean, 0.0))
            fix = lambda a: [None if not np.isfinite(x) else float(x) for x in np.where(n > 0, a, np.nan)]  # noqa: E731
            out[name] = {"min": fix(mn), "max": fix(mx), "mean": fix(mean), "std": fix(std), "count": [int(x) for x in n],
                         "shape": shape}
            if not shape:
                out[name] = {k: (v[0] if isinstance(v, list) and k != "shape" else v) for k, v in out[name].items()}
        return out


@dataclass
class ShardPlan:
    """Which trajectories go into which file, per split."""

    files: dict[str, list[list[TrajectorySource]]] = field(default_factory=dict)


def plan_shards(sources: list[TrajectorySource], target_mb: float, include_images: bool) -> ShardPlan:
    """Greedy packing in name order: a new file when adding the next trajectory would pass target_mb
    (estimated from the sizes of its input files)."""
    target = max(float(target_mb), 1e-3) * 1e6
    plan = ShardPlan()
    for split in SPLITS:
        group = sorted((s for s in sources if s.split == split), key=lambda s: s.name)
        if not group:
            continue
        files: list[list[TrajectorySource]] = [[]]
        size = 0.0
        for s in group:
            est = sum(p.stat().st_size for p in s.files(include_images) if p.is_file())
            if files[-1] and size + est > target:
                files.append([])
                size = 0.0
            files[-1].append(s)
            size += est
        plan.files[split] = files
    return plan


def write_shards(sources: list[TrajectorySource], out: Path, target_mb: float, include_images: bool,
                 cameras: dict[str, dict] | None = None, progress=None) -> dict:
    """Write out/{split}-NNNNN-of-MMMMM.parquet, out/meta/info.json and out/meta/stats.json.
    Returns info.json's content. `cameras`: {calib_set: {P_left, P_right, width, height}}."""
    out = Path(out)
    (out / "meta").mkdir(parents=True, exist_ok=True)
    plan = plan_shards(sources, target_mb, include_images)
    schema = shard_schema(include_images)
    stats, split_stats = _Stats(), {}
    splits_info, traj_info, scen_info = {}, {}, {}
    stamps_dt: list[float] = []
    done, total = 0, len(sources)
    for split, files in plan.files.items():
        split_stats[split] = _Stats()
        names, frames = [], 0
        for index, group in enumerate(files):
            fname = shard_name(split, index, len(files))
            names.append(fname)
            with pq.ParquetWriter(out / fname, schema, compression="zstd") as w:
                for rg, src in enumerate(group):
                    t = trajectory_table(src, include_images)
                    w.write_table(t, row_group_size=max(t.num_rows, 1))
                    stats.add(t)
                    split_stats[split].add(t)
                    st = t.column("stamp_ns").to_numpy()
                    if len(st) > 1:
                        stamps_dt.append(float(np.median(np.diff(st))))
                    frames += t.num_rows
                    traj_info[src.name] = {"split": split, "scenario": src.scenario, "configuration": src.configuration,
                                           "calib_set": src.calib_set, "frames": t.num_rows, "file": fname, "row_group": rg,
                                           "gt_valid": int(pc.sum(t.column("gt_valid")).as_py() or 0), **_lag_info(src.sync)}
                    sc = scen_info.setdefault(split, {}).setdefault(src.scenario, {"trajectories": 0, "frames": 0})
                    sc["trajectories"] += 1
                    sc["frames"] += t.num_rows
                    done += 1
                    if progress:
                        progress(done, total, src.name)
        splits_info[split] = {"files": names, "trajectories": sum(len(g) for g in files), "frames": frames}
    for split in SPLITS:
        splits_info.setdefault(split, {"files": [], "trajectories": 0, "frames": 0})
    fps = round(1e9 / float(np.median(stamps_dt)), 3) if stamps_dt else None
    calib_sets = {}
    for s in sources:
        c = calib_sets.setdefault(s.calib_set, {"trajectories": []})
        c["trajectories"].append(s.name)
    for name, c in calib_sets.items():
        c["trajectories"].sort()
        c.update((cameras or {}).get(name, {}))
    info = {
        "schema_version": SCHEMA_VERSION,
        "format": "parquet",
        "data_files": {split: v["files"] for split, v in splits_info.items() if v["files"]},
        "file_pattern": SHARD_PATTERN,
        "fps": fps,
        "total_frames": sum(v["frames"] for v in splits_info.values()),
        "total_trajectories": len(traj_info),
        "splits": splits_info,
        "scenarios": scen_info,
        "calibration_sets": dict(sorted(calib_sets.items())),
        "features": feature_info(include_images),
        "conventions": {"T": "4x4 row-major, T_a_b maps points in b to a; cam = rectified left camera, OpenCV axes",
                        "units": "SI (m, rad, ns)"},
        "trajectories": dict(sorted(traj_info.items())),
    }
    st = stats.result()
    st["splits"] = {k: v.result() for k, v in split_stats.items()}
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    (out / "meta" / "stats.json").write_text(json.dumps(st, indent=1) + "\n")
    return info
