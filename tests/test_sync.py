"""dvrkds.stages.sync: stereo pairing by header stamp, the pairs kept at sync.rate_hz (keyed by their
index in the recording), linear resampling of the joints without extrapolation past gaps."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from test_labels_common import copy_workspace, engine_workspace, run_dvrkds

from dvrkds.errors import InputError
from dvrkds.stages.sync import Settings, pair_stereo, pairs_at_rate, sync_trajectory
from dvrkds.timeseries import resample

MS = 1_000_000
AT_30 = Settings(rate_hz=30.0, stereo_tolerance_ms=5.0, max_interpolation_gap_s=0.05, lag_ms=0.0)


def test_pair_stereo_one_to_one_with_drops():
    left = np.arange(10) * 33 * MS
    right = left + MS // 4
    right = np.delete(right, [3, 7])  # two right frames dropped
    left_kept = np.delete(left, [5])  # one left frame dropped
    li, ri = pair_stereo(left_kept, right, 5 * MS)
    assert len(li) == 7
    assert np.all(np.abs(right[ri] - left_kept[li]) <= 5 * MS)
    assert len(set(ri.tolist())) == len(ri)
    # nearest wins when two right frames are within tolerance
    li, ri = pair_stereo(np.array([100 * MS]), np.array([97 * MS, 101 * MS]), 5 * MS)
    assert ri.tolist() == [1]


def test_resample_linear_and_gaps():
    t = np.arange(0, 100, 10) * MS
    t = np.delete(t, [5, 6])  # a 30 ms gap between 40 and 70 ms
    v = np.stack([t / 1e9, -2 * t / 1e9], 1)
    at = np.array([-1, 0, 15, 38, 45, 69, 75, 90, 95]) * MS
    out, ok = resample(t, v, at, 20 * MS)
    assert ok.tolist() == [False, True, True, True, False, False, True, True, False]
    assert np.allclose(out[ok, 0], at[ok] / 1e9) and np.allclose(out[ok, 1], -2 * at[ok] / 1e9)
    assert np.isnan(out[~ok]).all()


def _camera(rate_hz: float, n: int, seed: int = 0) -> np.ndarray:
    """(n,) stamps of a camera at rate_hz from 1 s on, with up to 1 ms of jitter."""
    rng = np.random.default_rng(seed)
    return (1e9 + np.arange(n) * 1e9 / rate_hz + rng.uniform(-1, 1, n) * MS).astype(np.int64)


def test_60_hz_camera_gives_30_hz_pairs():
    kept = pairs_at_rate(_camera(60, 121), 30)
    assert kept.tolist() == list(range(0, 121, 2))


def test_15_hz_keeps_every_other_pair_of_a_30_hz_camera():
    stamps = _camera(30, 90, seed=1)
    assert pairs_at_rate(stamps, 15).tolist() == list(range(0, 90, 2))
    assert pairs_at_rate(stamps, 30).tolist() == list(range(90))  # the camera's own rate keeps every pair


def test_25_hz_video_at_30_keeps_every_pair_once():
    stamps = _camera(25, 75, seed=2)
    assert pairs_at_rate(stamps, 30).tolist() == list(range(75))
    # a dropped pair leaves its grid point empty: the others stay, each once
    assert pairs_at_rate(np.delete(stamps, 10), 30).tolist() == list(range(74))
    assert pairs_at_rate(np.zeros(0, np.int64), 30).tolist() == []


def _fsl(a):
    return pa.array([list(x) for x in a], pa.list_(pa.float64()))


def _ingest_fixture(src):
    src.mkdir()
    js_t = 1_000 * MS + np.arange(60) * 10 * MS
    rows = {"role": [], "stamp_ns": [], "position": []}
    for role, n in (("psm", 6), ("jaw", 1), ("ecm", 4)):
        for t in js_t:
            rows["role"].append(role)
            rows["stamp_ns"].append(int(t))
            rows["position"].append([np.sin(t / 1e9)] * n)
    pq.write_table(pa.table({"role": rows["role"], "stamp_ns": pa.array(rows["stamp_ns"], pa.int64()),
                             "receive_ns": pa.array(rows["stamp_ns"], pa.int64()),
                             "position": pa.array(rows["position"], pa.list_(pa.float64()))}), src / "joints.parquet")
    cam = 1_005 * MS + np.arange(18) * 33_333_333
    for side, off, drop in (("left", 0, [4]), ("right", 200_000, [9])):
        st = np.delete(cam + off, drop)
        pq.write_table(pa.table({"frame_index": pa.array(np.arange(len(st)), pa.int32()), "stamp_ns": pa.array(st, pa.int64()),
                                 "receive_ns": pa.array(st, pa.int64()), "format": ["jpeg"] * len(st),
                                 "data": pa.array([b""] * len(st), pa.binary())}), src / f"images_{side}.parquet")


def test_sync_trajectory(tmp_path):
    src = tmp_path / "ingest"
    _ingest_fixture(src)
    qc = sync_trajectory(src, None, tmp_path / "out", AT_30)
    f = pq.read_table(tmp_path / "out" / "frames.parquet").to_pandas()
    assert qc["pairs"] == len(f) == 16 and qc["unmatched_left"] == 1 and qc["unmatched_right"] == 1
    assert list(f.pair_index) == list(range(16))
    assert set(f.columns) >= {"stamp_ns", "right_stamp_ns", "left_frame_index", "right_frame_index", "psm_q", "jaw", "ecm_q", "joints_valid"}
    v = f[f.joints_valid]
    assert len(v) == 16  # last camera frame (1.572 s) < last joint sample (1.59 s)
    assert np.allclose(np.stack(v.psm_q)[:, 0], np.sin(v.stamp_ns / 1e9), atol=2e-5)
    assert json.loads((tmp_path / "out" / "qc.json").read_text())["pairs_joints_invalid"] == 0

    # at 15 Hz: the even camera frames, keyed by their pair's index among all 16 pairs (not the new
    # row); camera frame 4 has no left image, and frames 3 and 5 are halfway between grid points
    qc15 = sync_trajectory(src, None, tmp_path / "out15", Settings(15.0, 5.0, 0.05, 0.0))
    f15 = pq.read_table(tmp_path / "out15" / "frames.parquet").to_pandas()
    paired = [c for c in range(18) if c not in (4, 9)]  # the camera frames with both images
    assert qc15["rate_hz"] == 15.0 and qc15["stereo_pairs"] == 16 and qc15["pairs"] == len(f15) == 8
    assert list(f15.pair_index) == [paired.index(c) for c in (0, 2, 6, 8, 10, 12, 14, 16)]
    rows = f.set_index("pair_index").loc[f15.pair_index]
    for col in ("stamp_ns", "left_frame_index", "right_frame_index", "jaw"):
        assert (rows[col].to_numpy() == f15[col].to_numpy()).all(), col


def test_engine_rate_15_halves_the_pairs_of_a_30_hz_campaign(tmp_path):
    """`dvrkds run sync -S sync.rate_hz=15` on the simulated 30 Hz campaign: half of the pairs, each
    the same row as at 30 Hz under the same pair_index (its index in the recording)."""
    ws = copy_workspace(engine_workspace(), tmp_path / "ws")
    names = sorted(p.name for p in (ws / "data/interim/sync").iterdir())
    at30 = {n: pq.read_table(ws / "data/interim/sync" / n / "frames.parquet").to_pandas() for n in names}
    for n, f in at30.items():  # params.yaml's 30 Hz on a 30 Hz camera keeps every pair, in order
        qc = json.loads((ws / "data/interim/sync" / n / "qc.json").read_text())
        assert list(f.pair_index) == list(range(len(f))) == list(range(qc["stereo_pairs"])) and qc["rate_hz"] == 30
    r = run_dvrkds(ws, "run", "sync", "-S", "sync.rate_hz=15")
    assert r.returncode == 0, r.stdout + r.stderr
    for n, f30 in at30.items():
        f15 = pq.read_table(ws / "data/interim/sync" / n / "frames.parquet").to_pandas()
        assert abs(len(f15) - len(f30) / 2) <= 1 and len(f30) > 40, n
        assert np.median(np.diff(f15.pair_index)) == 2 and np.median(np.diff(f15.stamp_ns)) == pytest.approx(2e9 / 30, abs=MS)
        rows = f30.set_index("pair_index").loc[f15.pair_index]
        assert (rows.stamp_ns.to_numpy() == f15.stamp_ns.to_numpy()).all()
        assert (rows.left_frame_index.to_numpy() == f15.left_frame_index.to_numpy()).all()
        assert np.allclose(np.stack(rows.psm_q), np.stack(f15.psm_q), equal_nan=True)
        qc = json.loads((ws / "data/interim/sync" / n / "qc.json").read_text())
        assert qc["rate_hz"] == 15 and qc["pairs"] == len(f15) and qc["stereo_pairs"] == len(f30)


def test_the_video_lag_moves_the_joints_instant_fixed_or_from_the_lag_stage(tmp_path):
    """A video lagging the joints by L: each pair's joints are those at its stamp - L (fixed sync.lag, or
    auto: the lag stage's video_lag_ms, 0 when that was of low confidence)."""
    src = tmp_path / "ingest"
    _ingest_fixture(src)
    lag_dir = tmp_path / "lag"
    lag_dir.mkdir()
    for lag_ms, record, expect in ((40.0, None, 40.0), (None, {"video_lag_ms": -25.0, "estimate_ms": -25.0}, -25.0),
                                   (None, {"video_lag_ms": 0.0, "estimate_ms": 300.0, "low_confidence": True}, 0.0)):
        if record is not None:
            (lag_dir / "lag.json").write_text(json.dumps(record))
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        qc = sync_trajectory(src, lag_dir if record is not None else None, out, Settings(30.0, 5.0, 0.05, lag_ms))
        f = pq.read_table(out / "frames.parquet").to_pandas()
        assert qc["video_lag_ms"] == expect and qc["lag_source"] == ("fixed" if lag_ms is not None else "auto")
        assert (f.joints_stamp_ns == f.stamp_ns - int(expect * 1e6)).all()
        v = f[f.joints_valid]
        assert len(v) >= 14
        assert np.allclose(np.stack(v.psm_q)[:, 0], np.sin((v.stamp_ns - expect * 1e6) / 1e9), atol=2e-5)
    with pytest.raises(InputError, match="sync.lag is auto"):
        sync_trajectory(src, None, tmp_path / "x", Settings(30.0, 5.0, 0.05, None))


def test_stamped_rows_keep_the_newest_span_through_moves_and_growth():
    """The Corrector's joint buffer holds exactly the readings within its span of the newest, oldest
    first, whether it moves its rows to the front (span shorter than its capacity) or grows."""
    from dvrkds.timeseries import StampedRows

    for span, capacity in ((100, 4), (10**9, 2)):
        buf, pushed = StampedRows(2, span, capacity), []
        for t in range(0, 700, 7):
            buf.push(t, np.array([t, -t], float))
            pushed.append(t)
            stamps, rows = buf.arrays()
            kept = [s for s in pushed if s >= t - span]
            assert stamps.tolist() == kept
            np.testing.assert_array_equal(rows, np.array([[s, -s] for s in kept], float))
