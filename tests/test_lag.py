"""The video-kinematics lag: its estimate (dvrkds.video_lag), the lag stage and sync applying it."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from test_labels_common import stage_settings
from dvrkds.sim.recorder import RecordingSpec, record_trajectory
from dvrkds.sim.rig import make_rig
from dvrkds.stages.ingest import ingest_trajectory
from dvrkds.stages.lag import lag_trajectory
from dvrkds.stages.sync import sync_trajectory
from dvrkds.video_lag import estimate_lag

MS = 1_000_000


def _motion(t_s: np.ndarray, seed: int = 0) -> np.ndarray:
    """(N,) s -> (N, 6) a smooth, non-periodic motion of three image points (px)."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.15, 0.9, (6, 3))
    a = rng.uniform(20, 80, (6, 3))
    ph = rng.uniform(0, 2 * np.pi, (6, 3))
    return (a[None] * np.sin(2 * np.pi * f[None] * t_s[:, None, None] + ph[None])).sum(-1) + 300


def test_a_known_shift_of_a_nonlinear_noisy_view_is_found_to_a_millisecond():
    grid = np.arange(0, 20_000, 20) * MS  # 50 Hz reference on the joints' clock
    ref = _motion(grid / 1e9)
    lag_ms = 731.4
    frames = np.arange(0, 20_000, 33.3) * MS + 900 * MS
    true_instant = (frames - lag_ms * MS) / 1e9
    pts = _motion(true_instant)
    rng = np.random.default_rng(1)
    # a view sees a mixture of the points, mildly nonlinear, with 1 px noise and some frames without a mask
    view = np.stack((0.5 * pts[:, 0] + 0.3 * pts[:, 2] + 1e-4 * pts[:, 4] ** 2, 0.7 * pts[:, 1] - 0.2 * pts[:, 5]), 1)
    view += rng.normal(0, 1.0, view.shape)
    view[rng.uniform(size=len(view)) < 0.1] = np.nan
    est = estimate_lag([(frames, view)], grid, ref, (-3000, 3000))
    assert abs(est.lag_ms - lag_ms) < 1.0
    assert est.confidence > 0.5 and est.frames > 400


def test_periodic_or_still_motion_gives_a_low_confidence():
    grid = np.arange(0, 10_000, 20) * MS
    periodic = np.stack((np.sin(2 * np.pi * grid / 1e9 / 0.5), np.cos(2 * np.pi * grid / 1e9 / 0.5)), 1) * 50
    frames = np.arange(0, 10_000, 33.3) * MS + 500 * MS
    view = np.stack((np.sin(2 * np.pi * (frames / 1e9 - 0.3) / 0.5), np.cos(2 * np.pi * (frames / 1e9 - 0.3) / 0.5)), 1) * 50
    assert estimate_lag([(frames, view)], grid, periodic, (-1500, 1500)).confidence < 0.05  # a peak every 500 ms
    still = np.full((len(frames), 2), 100.0)
    est = estimate_lag([(frames, still)], grid, periodic, (-1500, 1500))
    assert est.confidence == 0.0 and est.lag_ms == 0.0


@pytest.fixture(scope="module")
def lagged(tmp_path_factory):
    """A 6 s simulated trajectory whose video lags its joints by 400 ms, ingested."""
    tmp = tmp_path_factory.mktemp("lag")
    rig = make_rig("seen", 0)
    rig.write_calibration(tmp / "calib")
    record_trajectory(RecordingSpec("t", "tissue", "seen", "seen", 6.0, 11, video_lag_ms=400.0), rig, tmp / "raw", jobs=2)
    ingest_trajectory(tmp / "raw" / "t" / "bag", tmp / "ingest", stage_settings("ingest"))
    return tmp


def test_the_lag_stage_finds_a_simulated_lag_and_the_joints_then_match_the_instant_shown(lagged):
    """On 6 s the estimate is within tens of ms of 400 (out of +-3 s searched), and its two halves
    disagree by about as much, which the record says (bench/lag.py: 30 s, within a few ms)."""
    truth = float(pq.read_schema(lagged / "raw" / "t" / "truth.parquet").metadata[b"video_lag_ms"])
    assert truth == 400.0
    # without DeepLabCut files: mask centroids against the joints (which trail the motion by their backlash)
    rec = lag_trajectory(lagged / "ingest", lagged / "calib", lagged / "lag_c", "t", stage_settings("lag"))
    assert (rec["observed"], rec["reference"]) == ("centroids", "joints")
    assert abs(rec["estimate_ms"] - 400.0) < 50 and rec["spread_ms"] is not None
    # with them: the keypoints against the tracker
    files = {s: lagged / "raw" / "t" / f"keypoints_{s}.csv" for s in ("left", "right")}
    rec = lag_trajectory(lagged / "ingest", lagged / "calib", lagged / "lag", "t", stage_settings("lag"), files)
    assert (rec["observed"], rec["reference"]) == ("keypoints", "tracker")
    assert abs(rec["estimate_ms"] - 400.0) < 50 and rec["confidence"] > 0.3
    assert rec["low_confidence"] == (rec["spread_ms"] > stage_settings("lag").max_spread_ms)
    # sync with that lag: the joints at each pair are the measured ones of the instant it shows (the truth's)
    qc = sync_trajectory(lagged / "ingest", None, lagged / "sync", dataclasses.replace(stage_settings("sync"), lag_ms=rec["estimate_ms"]))
    assert qc["lag_source"] == "fixed"
    f = pq.read_table(lagged / "sync" / "frames.parquet").to_pandas()
    assert (f.stamp_ns - f.joints_stamp_ns == int(round(rec["estimate_ms"] * 1e6))).all()
    t = pq.read_table(lagged / "raw" / "t" / "truth.parquet").to_pandas().set_index("stamp_ns")
    rows = f[f.joints_valid]
    measured = np.stack(t.loc[rows.stamp_ns, "psm_q_measured"].map(np.asarray))
    assert np.abs(np.stack(rows.psm_q)[:, :2] - measured[:, :2]).max() < 0.02  # rad
    # the control: the same pairs without the lag are off by far more
    sync_trajectory(lagged / "ingest", None, lagged / "sync0", dataclasses.replace(stage_settings("sync"), lag_ms=0.0))
    f0 = pq.read_table(lagged / "sync0" / "frames.parquet").to_pandas()
    rows0 = f0[f0.joints_valid]
    measured0 = np.stack(t.loc[rows0.stamp_ns, "psm_q_measured"].map(np.asarray))
    assert np.abs(np.stack(rows0.psm_q)[:, :2] - measured0[:, :2]).max() > 0.05


def test_a_low_confidence_estimate_keeps_zero_says_so_and_warns(lagged, capsys):
    settings = dataclasses.replace(stage_settings("lag"), min_confidence=1.0)
    rec = lag_trajectory(lagged / "ingest", lagged / "calib", lagged / "lag_low", "t", settings)
    assert rec["low_confidence"] and rec["video_lag_ms"] == 0.0 and rec["estimate_ms"] != 0.0
    assert json.loads((lagged / "lag_low" / "lag.json").read_text())["low_confidence"] is True
    err = capsys.readouterr().err
    assert "warning: trajectory t" in err and "keeps 0 ms" in err


def test_dvrkds_correct_takes_a_workspace_trajectorys_applied_lag(tmp_path):
    from dvrkds.cli.correct import _applied_lag

    qc = tmp_path / "data/interim/sync/t/qc.json"
    qc.parent.mkdir(parents=True)
    qc.write_text(json.dumps({"video_lag_ms": 412.5, "lag_source": "auto"}))
    assert _applied_lag(tmp_path, {"trajectory": "t"}) == 412.5
    assert _applied_lag(tmp_path, {"trajectory": "other"}) == 0.0 and _applied_lag(tmp_path, {}) == 0.0


def test_frames_without_an_observation_are_left_out_of_training_and_evaluation(tmp_path):
    """A video lag (or a gap) leaves a frame without joints at its instant: NaN theta_obs, which would
    poison every loss it enters; load_frames leaves it out."""
    import shutil

    from test_labels_common import shards_workspace
    from dvrkds.correction.data import load_frames

    root = tmp_path / "shards"
    shutil.copytree(shards_workspace() / "data/shards", root)
    before = load_frames(root, "train", 48, 36)
    path = sorted(root.rglob("train-*.parquet"))[0]
    t = pq.read_table(path)
    theta = np.array(t["theta_obs"].to_pylist())
    theta[0] = np.nan
    col = pa.FixedSizeListArray.from_arrays(pa.array(theta.reshape(-1), pa.float64()), theta.shape[1])
    i = t.schema.get_field_index("theta_obs")
    pq.write_table(t.set_column(i, t.schema.field(i), col.cast(t.schema.field(i).type)), path)
    after = load_frames(root, "train", 48, 36)
    assert len(after) == len(before) - 1 and np.isfinite(after.theta_obs).all()
