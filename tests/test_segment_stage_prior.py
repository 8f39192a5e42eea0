"""The segment stage with `segment.prior`: each image segmented with the silhouette of its theta_obs."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from test_labels_common import shards_workspace, stage_settings
from dvrkds.errors import InputError
from dvrkds.stages.segment import segment_trajectory


def _areas(out) -> np.ndarray:
    t = pq.read_table(out / "masks.parquet")
    return np.array([[cv2.countNonZero(cv2.imdecode(np.frombuffer(m, np.uint8), cv2.IMREAD_GRAYSCALE)) for m in t[c].to_pylist()]
                     for c in ("mask_left", "mask_right")])


def test_the_prior_comes_from_the_labels_and_a_pose_out_of_view_leaves_no_tool(tmp_path):
    ws = shards_workspace()
    name = sorted(p.name for p in (ws / "data/interim/rectify").iterdir())[0]
    rect, labels = ws / "data/interim/rectify" / name, ws / "data/interim/labels" / name
    settings = dataclasses.replace(stage_settings("segment"), prior=True)
    qc = segment_trajectory(rect, labels, tmp_path / "with", name, settings)
    assert qc["prior"] and qc["pairs_with_prior"] == qc["pairs"] > 0
    assert (_areas(tmp_path / "with") > 300).mean() > 0.9  # the observed tool is where the prior says
    # the same images with every theta_obs moved 0.5 m to the side: the prior is out of view, so is the tool
    moved = tmp_path / "moved_labels"
    moved.mkdir()
    t = pq.read_table(labels / "labels.parquet")
    theta = np.array(t["theta_obs"].to_pylist())
    theta[:, 0] += 0.5
    flat = pa.FixedSizeListArray.from_arrays(pa.array(theta.reshape(-1), pa.float64()), 10)
    pq.write_table(t.set_column(t.schema.get_field_index("theta_obs"), "theta_obs", flat), moved / "labels.parquet")
    (moved / "qc.json").write_text((labels / "qc.json").read_text())
    segment_trajectory(rect, moved, tmp_path / "moved", name, settings)
    assert _areas(tmp_path / "moved").max() == 0
    with pytest.raises(InputError, match="labels"):
        segment_trajectory(rect, tmp_path / "nowhere", tmp_path / "x", name, settings)
    assert json.loads((tmp_path / "with" / "qc.json").read_text())["pairs_with_prior"] == qc["pairs"]


def test_the_lines_prior_comes_from_the_labels_and_a_far_shaft_rejects_every_line(tmp_path):
    from dvrkds.stages.features import features_trajectory

    ws = shards_workspace()
    name = sorted(p.name for p in (ws / "data/interim/rectify").iterdir())[0]
    interim, calib = ws / "data/interim", ws / "calib" / "seen"
    settings = dataclasses.replace(stage_settings("features"), prior=True)
    args = (interim / "sync" / name, interim / "segment" / name, calib)
    qc = features_trajectory(*args, tmp_path / "with", {}, settings, interim / "labels" / name)
    free = features_trajectory(*args, tmp_path / "free", {}, dataclasses.replace(settings, prior=False), None)
    assert qc["prior"] and qc["pairs_with_prior"] == qc["pairs"] > 0
    assert qc["lines_valid"]["left"] >= 0.9 * free["lines_valid"]["left"] > 0
    moved = tmp_path / "moved_labels"
    moved.mkdir()
    t = pq.read_table(interim / "labels" / name / "labels.parquet")
    theta = np.array(t["theta_obs"].to_pylist())
    theta[:, 0] += 0.03  # 3 cm to the side: the projected shaft hundreds of px away
    flat = pa.FixedSizeListArray.from_arrays(pa.array(theta.reshape(-1), pa.float64()), 10)
    pq.write_table(t.set_column(t.schema.get_field_index("theta_obs"), "theta_obs", flat), moved / "labels.parquet")
    (moved / "qc.json").write_text((interim / "labels" / name / "qc.json").read_text())
    far = features_trajectory(*args, tmp_path / "far", {}, settings, moved)
    assert far["lines_valid"]["left"] + far["lines_valid"]["right"] == 0
