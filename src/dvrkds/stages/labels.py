"""Stage labels: tracker ground truth and the joint-based observation per frame of one trajectory.

I/O lives here (reading the ingest/sync tables and the calibration set, writing labels.parquet);
the math is in dvrkds.labels (smoothing, ground_truth, observation).

labels.parquet (one row per stereo pair of sync's frames.parquet, same order):
    pair_index int32 (sync's: the pair's index in the recording), stamp_ns int64,
    T_cam_eef_gt fixed_size_list<float64>[16] (row-major, rectified left camera frame, m),
    jaw_gt float64 (rad), gt_valid bool,
    T_cam_eef_obs fixed_size_list<float64>[16], theta_obs fixed_size_list<float64>[10],
    obs_valid bool (sync's joints_valid), gt_gap_s fixed_size_list<float32>[3] (tracker gap around
    the stamp per marker ecm, jaw_1, jaw_2; s).

A recording without a tracker (no /micron/* message in its bag, so an empty tracker.parquet) has no
ground truth: every frame gets gt_valid false, NaN T_cam_eef_gt and jaw_gt and an infinite gap (stored
as 1e6 s); its calibration set needs no tracker.yaml. Tracker poses without a tracker.yaml are refused
(a calibration file is missing, not a recording without ground truth).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.errors import InputError
from dvrkds.labels.ground_truth import GroundTruth, ground_truth, streams_from_table
from dvrkds.labels.observation import observed_pose
from dvrkds.labels.smoothing import SmootherParams
from dvrkds.params import Section
from dvrkds.registration import TrackerCalibration
from dvrkds.stages.suj_table import resolve_registration

LABELS_FILE = "labels.parquet"
INTERPOLATIONS = ("smoother", "slerp")


@dataclass(frozen=True)
class Settings:
    """params.yaml `labels`: the longest tracker dropout a label is valid across (s) and the
    smoother's noise model (dvrkds.labels.smoothing.SmootherParams)."""

    max_dropout_s: float
    process_noise_pos: float
    process_noise_rot: float
    measurement_noise_pos: float
    measurement_noise_rot: float
    interpolation: str

    @classmethod
    def from_params(cls, params: Section) -> "Settings":
        p = params.section("labels")
        return cls(max_dropout_s=p.number("max_dropout_s", positive=True),
                   process_noise_pos=p.number("process_noise_pos", positive=True),
                   process_noise_rot=p.number("process_noise_rot", positive=True),
                   measurement_noise_pos=p.number("measurement_noise_pos", positive=True),
                   measurement_noise_rot=p.number("measurement_noise_rot", positive=True),
                   interpolation=p.choice("interpolation", INTERPOLATIONS))

    def smoother(self) -> SmootherParams:
        return SmootherParams(self.process_noise_pos, self.process_noise_rot, self.measurement_noise_pos,
                              self.measurement_noise_rot, self.interpolation)


def _fixed(values: np.ndarray, n: int, dtype=pa.float64()) -> pa.Array:
    values = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1, n))
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), type=dtype), n)


def _read_parquet(path: Path, columns: list[str]) -> pa.Table:
    if not path.is_file():
        raise InputError(f"{path}: file not found; run the stage that writes it")
    try:
        table = pq.ParquetFile(path).read()  # (pq.read_table goes through pyarrow.dataset, which imports pandas)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line
        raise InputError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0]})") from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    return table


def no_ground_truth(n: int) -> GroundTruth:
    """The labels of n frames of a recording without a tracker: NaN poses and jaws, gt_valid false,
    infinite gaps."""
    return GroundTruth(np.full((n, 4, 4), np.nan), np.full(n, np.nan), np.zeros(n, bool), np.full((n, 3), np.inf))


def make_labels(tracker_path: Path, frames_path: Path, tracker_yaml: Path | None, registration_yaml: Path,
                params: Settings) -> tuple[pa.Table, dict]:
    """Labels table (module docstring) and a QC dict for one trajectory. tracker_yaml None or a
    missing file: the calibration set has no tracker, allowed when tracker.parquet has no rows."""
    registration = resolve_registration(registration_yaml, Path(tracker_path).parent)  # ingest's folder: its suj.parquet
    frames = _read_parquet(frames_path, ["pair_index", "stamp_ns", "psm_q", "jaw", "ecm_q"])
    tracker = _read_parquet(tracker_path, ["tool", "stamp_ns", "valid", "position", "quaternion"])
    stamps = frames.column("stamp_ns").to_numpy().astype(np.int64)
    # the tracker is on the joints' clock: the instant of each frame there (sync: stamp minus the video lag)
    instants = (frames.column("joints_stamp_ns").to_numpy().astype(np.int64) if "joints_stamp_ns" in frames.column_names
                else stamps)
    if len(stamps) == 0:
        raise InputError(f"{frames_path}: no frames")
    has_calib = tracker_yaml is not None and Path(tracker_yaml).is_file()
    if tracker.num_rows == 0:  # no tracker recorded: no ground truth, the frames still train
        gt, streams = no_ground_truth(len(stamps)), {}
    elif not has_calib:
        where = tracker_yaml if tracker_yaml is not None else "the calibration set's tracker.yaml"
        raise InputError(f"{where}: not found, but {tracker_path} holds {tracker.num_rows} tracker rows; add the set's "
                         f"tracker calibration (docs/data.md, Calibration sets)")
    else:
        calib = TrackerCalibration.read(tracker_yaml)
        streams = streams_from_table(tracker, calib, source=str(tracker_path))
        gt = ground_truth(streams, calib, instants, params.smoother(), params.max_dropout_s, source=str(tracker_path))
    psm = np.asarray(frames.column("psm_q").to_pylist(), dtype=np.float64).reshape(-1, 6)
    jaw = frames.column("jaw").to_numpy().astype(np.float64)
    ecm = np.asarray(frames.column("ecm_q").to_pylist(), dtype=np.float64).reshape(-1, 4)
    T_obs, theta = observed_pose(psm, jaw, ecm, registration)
    joints_valid = (frames.column("joints_valid").to_numpy(zero_copy_only=False).astype(bool)
                    if "joints_valid" in frames.column_names else np.ones(len(stamps), bool))
    joints_valid &= np.isfinite(theta).all(1)
    table = pa.table({
        "pair_index": frames.column("pair_index").cast(pa.int32()),
        "stamp_ns": pa.array(stamps, pa.int64()),
        "T_cam_eef_gt": _fixed(gt.T_cam_eef, 16),
        "jaw_gt": pa.array(gt.jaw, pa.float64()),
        "gt_valid": pa.array(gt.valid, pa.bool_()),
        "T_cam_eef_obs": _fixed(T_obs, 16),
        "theta_obs": _fixed(theta, 10),
        "obs_valid": pa.array(joints_valid, pa.bool_()),
        "gt_gap_s": _fixed(np.minimum(gt.gap_s, 1e6), 3, pa.float32()),
    })
    qc = {
        "frames": int(len(stamps)),
        "tool": registration.tool,  # the instrument theta_obs is of (the segment stage renders it)
        "gt_valid": int(gt.valid.sum()),
        "tracker": bool(streams),
        "obs_valid": int(joints_valid.sum()),
        "tracker_poses": {role: int(len(s.stamp_ns)) for role, s in streams.items()},
        "max_dropout_s": params.max_dropout_s,
        "params": asdict(params),
    }
    return table, qc


def labels_tool(qc_path: Path) -> str:
    """The instrument (dvrkds.kinematics.tables.TOOLS key) the labels' theta_obs is of, from their qc.json."""
    tool = json.loads(Path(qc_path).read_text()).get("tool")
    if not isinstance(tool, str):
        raise InputError(f"{qc_path}: no tool; re-run the labels stage")
    return tool


def write_labels(out_dir: Path, table: pa.Table, qc: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, out_dir / LABELS_FILE, compression="zstd")
    (out_dir / "qc.json").write_text(json.dumps(qc, indent=2, sort_keys=True) + "\n")


def labels_trajectory(ingest_dir: Path, sync_dir: Path, tracker_yaml: Path | None, registration_yaml: Path, out_dir: Path,
                      settings: Settings) -> dict:
    """The labels of one trajectory from its ingest and sync folders and calibration files, written
    to out_dir (tracker_yaml may be missing: make_labels). Returns the QC record."""
    table, qc = make_labels(Path(ingest_dir) / "tracker.parquet", Path(sync_dir) / "frames.parquet",
                            None if tracker_yaml is None else Path(tracker_yaml), Path(registration_yaml), settings)
    write_labels(Path(out_dir), table, qc)
    return qc
