"""dvrkds.sync: stereo pairing by header stamp, linear resampling without extrapolation past gaps."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.sync import pair_stereo, resample, sync_trajectory

MS = 1_000_000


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


def _fsl(a):
    return pa.array([list(x) for x in a], pa.list_(pa.float64()))


def test_sync_trajectory(tmp_path):
    src = tmp_path / "ingest"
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
    qc = sync_trajectory(src, tmp_path / "out", 5.0, 0.05)
    f = pq.read_table(tmp_path / "out" / "frames.parquet").to_pandas()
    assert qc["pairs"] == len(f) == 16 and qc["unmatched_left"] == 1 and qc["unmatched_right"] == 1
    assert list(f.pair_index) == list(range(16))
    assert set(f.columns) >= {"stamp_ns", "right_stamp_ns", "left_frame_index", "right_frame_index", "psm_q", "jaw", "ecm_q", "joints_valid"}
    v = f[f.joints_valid]
    assert len(v) == 16  # last camera frame (1.572 s) < last joint sample (1.59 s)
    assert np.allclose(np.stack(v.psm_q)[:, 0], np.sin(v.stamp_ns / 1e9), atol=2e-5)
    assert json.loads((tmp_path / "out" / "qc.json").read_text())["pairs_joints_invalid"] == 0
