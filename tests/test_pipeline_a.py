"""The ingest, sync, rectify, segment and features stages run through `dvrkds run` on a small
simulated campaign (made once per test session), plus bad trajectories that must fail alone:
a manifest naming a missing bag, a truncated .db3, an unknown calibration set, images whose size
differs from the calibration, a DeepLabCut file with other body parts. The good trajectories'
outputs are checked against the hidden truth (loosely; bench/measure_stages_a.py measures)."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

MAIN = Path(__file__).resolve().parents[1]
STAGES = ("ingest", "lag", "sync", "rectify", "labels", "segment", "features")
BIN = Path(sys.executable).parent
ENV = dict(os.environ, PATH=f"{BIN}:{os.environ.get('PATH', '')}")
GOOD = ("plain_000", "pegboard_000")


def _dvrkds(*args, cwd, timeout=240):
    return subprocess.run([str(BIN / "dvrkds"), *map(str, args)], cwd=cwd, env=ENV, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="session")
def campaign(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("pipeline_a")
    r = _dvrkds("simulate", "data/raw", "-n", 1, "--duration", 1.2, "--scenarios", "plain", "--scenarios", "pegboard",
                "--novel", 0, "-j", 2, "--calib-out", "calib", cwd=ws)
    assert r.returncode == 0, r.stdout + r.stderr
    return ws


@pytest.fixture(scope="session")
def run(campaign) -> tuple[Path, subprocess.CompletedProcess]:
    ws = campaign
    raw = ws / "data/raw"
    man = yaml.safe_load((raw / "manifest.yaml").read_text())
    recs = man["trajectories"]
    good = recs[0]

    def clone(name, **changes):
        shutil.copytree(raw / good["trajectory"], raw / name)
        rec = dict(good, trajectory=name, bag=f"{name}/bag", truth=f"{name}/truth.parquet",
                   keypoints={s: f"{name}/keypoints_{s}.csv" for s in ("left", "right")})
        rec.update(changes)
        recs.append(rec)
        return raw / name

    (raw / "ghost").mkdir()
    recs.append(dict(good, trajectory="ghost", bag="ghost/bag"))
    db3 = next((clone("trunc") / "bag").glob("*.db3"))
    db3.write_bytes(db3.read_bytes()[:200_000])
    clone("badcal", calibration="nope")
    clone("bigcal", calibration="big")
    from dvrkds.camera import stereo_calibration_from_physical, write_ros_stereo

    write_ros_stereo(ws / "calib/big", stereo_calibration_from_physical(width=800, height=600))
    for f in ("registration.yaml", "tracker.yaml"):  # a whole set, whose camera is another's
        shutil.copy(ws / "calib" / good["calibration"] / f, ws / "calib/big" / f)
    kp = clone("badkp") / "keypoints_left.csv"
    kp.write_text(kp.read_text().replace("jaw_2_tip", "nose"))
    (raw / "manifest.yaml").write_text(yaml.safe_dump(man, sort_keys=False))

    spec = yaml.safe_load((MAIN / "stages.yaml").read_text())
    spec["stages"] = {k: v for k, v in spec["stages"].items() if k in STAGES}
    (ws / "stages.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    shutil.copy(MAIN / "params.yaml", ws / "params.yaml")
    (ws / "pipeline").symlink_to(MAIN / "pipeline")
    return ws, _dvrkds("run", "features", "-j", 2, "--keep-going", cwd=ws)


def _log(ws, stage):
    return (ws / "data/logs" / f"{stage}.log").read_text()


def test_bad_trajectories_fail_alone(run):
    ws, r = run
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    work = ws / "data/interim"
    for name in GOOD:
        for st in STAGES:
            assert (work / st / name).is_dir(), (st, name, out)
    # each bad trajectory stops at its stage with one line naming what is wrong
    assert not (work / "ingest/ghost").exists() and not (work / "ingest/trunc").exists()
    ingest_log = _log(ws, "ingest")
    assert "FAILED ingest item ghost: missing dep data/raw/ghost/bag" in out  # the bag is the item's tracked dep
    assert "trunc" in ingest_log and "truncated or corrupt" in ingest_log
    # the lag stage is the first to read the calibration and the DeepLabCut files
    lag_log = _log(ws, "lag") + out
    assert (work / "ingest/badcal").is_dir() and not (work / "lag/badcal").exists()
    assert "badcal" in lag_log and "nope" in lag_log
    assert (work / "ingest/bigcal").is_dir() and not (work / "lag/bigcal").exists()
    assert "bigcal" in lag_log and "640x480" in lag_log and "800x600" in lag_log
    assert (work / "ingest/badkp").is_dir() and not (work / "lag/badkp").exists()
    assert "badkp" in lag_log and "unexpected: nose" in lag_log
    # no temporaries left beside the outs
    for st in STAGES:
        assert not [p for p in (work / st).iterdir() if p.name.startswith(".")], st
    # the failed items stay stale; the good ones are up to date
    status = _dvrkds("status", cwd=ws).stdout
    assert "stale" in status and "ghost" in status


def test_outputs_match_the_truth(run):
    ws, _ = run
    work = ws / "data/interim"
    for name in GOOD:
        truth = pq.read_table(ws / "data/raw" / name / "truth.parquet").to_pandas()
        ing = work / "ingest" / name
        assert {"joints.parquet", "tracker.parquet", "images_left.parquet", "images_right.parquet", "camera_info.json", "qc.json"} <= {
            p.name for p in ing.iterdir()}
        assert set(pq.read_table(ing / "images_left.parquet").column("format").to_pylist()) == {"jpeg"}
        assert json.loads((ing / "camera_info.json").read_text())["left"]["width"] == 640
        tr = pq.read_table(ing / "tracker.parquet")
        assert tr.schema.field("position").type.list_size == 3 and tr.schema.field("quaternion").type.list_size == 4

        frames = pq.read_table(work / "sync" / name / "frames.parquet").to_pandas()
        both = truth[(truth.left_frame_index >= 0) & (truth.right_frame_index >= 0)]
        m = frames.merge(truth, on="stamp_ns", suffixes=("", "_t"))
        assert len(frames) == len(both) == len(m)
        assert (m.left_frame_index == m.left_frame_index_t).all() and (m.right_frame_index == m.right_frame_index_t).all()
        assert np.abs(np.stack(m.psm_q) - np.stack(m.psm_q_measured)).max() < 1e-4
        assert np.abs(m.jaw - m.jaw_measured).max() < 1e-4 and np.abs(np.stack(m.ecm_q) - np.stack(m.ecm_q_measured)).max() < 1e-4

        calib = json.loads((work / "rectify" / name / "calib.json").read_text())
        assert np.array(calib["P_left"]).shape == (3, 4) and calib["P_right"][0][3] < 0 and (calib["width"], calib["height"]) == (640, 480)
        rect = pq.read_table(work / "rectify" / name / "images.parquet")
        assert rect.num_rows == len(frames)
        img = cv2.imdecode(np.frombuffer(rect.column("image_left")[0].as_py(), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (480, 640, 3)

        masks = pq.read_table(work / "segment" / name / "masks.parquet").to_pandas()
        feats = pq.read_table(work / "features" / name / "features.parquet")
        for col, n in (("lines_left", 4), ("keypoints_right", 12), ("keypoint_conf_left", 6)):
            assert feats.schema.field(col).type.list_size == n
        feats = feats.to_pandas()
        mm = m.merge(masks, on="pair_index").merge(feats, on="pair_index")
        ious, angle, det = [], [], []
        for _, row in mm.iloc[::3].iterrows():
            for s in ("left", "right"):
                p = cv2.imdecode(np.frombuffer(row[f"mask_{s}"], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
                t = cv2.imdecode(np.frombuffer(row[f"mask_{s}_true"], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
                ious.append((p & t).sum() / max((p | t).sum(), 1))
                det.append(bool(row[f"lines_valid_{s}"]))
                if det[-1]:
                    est, tru = np.asarray(row[f"lines_{s}"]).reshape(2, 2), np.asarray(row[f"lines_{s}_true"]).reshape(2, 2)
                    angle.append(min(abs((est[0, 0] - tru[k, 0] + math.pi / 2) % math.pi - math.pi / 2) for k in (0, 1)))
        assert np.mean(ious) > 0.9, name
        assert np.mean(det) > 0.7 and math.degrees(np.median(angle)) < 1.0, name
        conf = np.stack(mm.keypoint_conf_left)
        kp, kt = np.stack(mm.keypoints_left).reshape(-1, 6, 2), np.stack(mm.keypoints_left_true).reshape(-1, 6, 2)
        d = np.linalg.norm(kp - kt, axis=2)[conf > 0]
        assert (conf == 0).sum() > 0 and np.median(d) < 4.0  # outliers flagged; DLC noise is 1-3 px


def test_rerun_is_incremental(run):
    ws, _ = run
    r = _dvrkds("run", "features", "--dry", cwd=ws)
    out = r.stdout + r.stderr
    # only the failed items are stale
    for name in GOOD:
        assert f"{name} (new)" not in out


def test_one_trajectory_spread_over_the_frame_pool(run, tmp_path):
    """With fewer trajectories than -j, a trajectory's frames go to a worker pool: same outputs."""
    ws, _ = run
    one = tmp_path / "one"
    (one / "data/raw").mkdir(parents=True)
    man = yaml.safe_load((ws / "data/raw/manifest.yaml").read_text())
    man["trajectories"] = [r for r in man["trajectories"] if r["trajectory"] == GOOD[0]]
    (one / "data/raw/manifest.yaml").write_text(yaml.safe_dump(man, sort_keys=False))
    (one / "data/raw" / GOOD[0]).symlink_to(ws / "data/raw" / GOOD[0])
    (one / "calib").symlink_to(ws / "calib")
    shutil.copy(ws / "params.yaml", one / "params.yaml")
    # the stages without a frame pool (one item per process either way) are not run again: their outs
    # for this trajectory are copied in, and only the pooled stages (rectify, segment, features) run
    upstream = ("ingest", "lag", "sync", "labels")
    spec = yaml.safe_load((ws / "stages.yaml").read_text())
    spec["stages"] = {k: v for k, v in spec["stages"].items() if k not in upstream}
    (one / "stages.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    for stage in upstream:
        shutil.copytree(ws / "data/interim" / stage / GOOD[0], one / "data/interim" / stage / GOOD[0])
    (one / "pipeline").symlink_to(MAIN / "pipeline")
    r = _dvrkds("run", "features", "-j", 2, cwd=one, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    assert sorted(p.name for p in (one / "data/interim").iterdir()) == sorted(upstream + ("rectify", "segment", "features"))
    for stage, f in (("rectify", "images.parquet"), ("segment", "masks.parquet"), ("features", "features.parquet")):
        a = pq.read_table(ws / "data/interim" / stage / GOOD[0] / f)
        b = pq.read_table(one / "data/interim" / stage / GOOD[0] / f)
        assert a.equals(b), stage
