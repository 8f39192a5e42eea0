"""dvrkds.dataset readers: projection, split / scenario filters, numpy batches, torch Dataset."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from test_shards import shards_workspace

from dvrkds.dataset import ShardReader, ShardTorchDataset, collate
from dvrkds.errors import InputError


def test_reader_filters_and_projection():
    root = shards_workspace() / "data/shards"
    every = ShardReader(root)
    train = ShardReader(root, split="train")
    novel = ShardReader(root, split=["novel"])
    assert len(every) == len(train) + len(novel) and len(train) > 0
    assert len(ShardReader(root, scenario="tissue")) == 0
    assert len(ShardReader(root, split="train", scenario="plain")) == len(train)
    df = train.to_pandas(columns=["trajectory", "gt_valid"])
    assert list(df.columns) == ["trajectory", "gt_valid"] and set(df.trajectory) == {"plain_000"}
    valid = ShardReader(root, split="train", gt_valid_only=True)
    assert len(valid) == int(df.gt_valid.sum())
    with pytest.raises(InputError, match="no column"):
        train.to_table(columns=["nope"])
    with pytest.raises(InputError, match="no shard files"):
        ShardReader(root, split="validation")
    assert train.info["schema_version"] == 1 and "jaw_gt" in train.stats


def test_iter_batches_reshapes():
    root = shards_workspace() / "data/shards"
    r = ShardReader(root, split="train")
    batches = list(r.iter_batches(16, columns=["T_cam_eef_gt", "keypoints_left", "lines_left", "theta_obs", "stamp_ns"]))
    assert sum(len(b["stamp_ns"]) for b in batches) == len(r)
    b = batches[0]
    assert b["T_cam_eef_gt"].shape == (16, 4, 4) and b["keypoints_left"].shape == (16, 6, 2)
    assert b["lines_left"].shape == (16, 2, 2) and b["theta_obs"].shape == (16, 10)
    R = b["T_cam_eef_gt"][:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)


def test_torch_dataset_yields_tensors():
    root = shards_workspace() / "data/shards"
    ds = ShardTorchDataset(root, split="train", columns=["theta_obs", "T_cam_eef_gt", "gt_valid", "mask_left", "trajectory", "jaw_gt"],
                           decode_masks=True)
    assert len(ds) == len(ShardReader(root, split="train"))
    item = ds[3]
    assert item["theta_obs"].shape == (10,) and item["theta_obs"].dtype == torch.float32
    assert item["T_cam_eef_gt"].shape == (4, 4)
    assert item["mask_left"].dtype == torch.uint8 and item["mask_left"].shape == (480, 640)
    assert item["trajectory"] == "plain_000" and item["gt_valid"].dtype == torch.bool
    loader = torch.utils.data.DataLoader(ds, batch_size=4, collate_fn=collate)
    batch = next(iter(loader))
    assert batch["theta_obs"].shape == (4, 10) and batch["mask_left"].shape == (4, 480, 640)
    assert batch["trajectory"] == ["plain_000"] * 4
    only_valid = ShardTorchDataset(root, split="train", columns=["gt_valid"], gt_valid_only=True)
    assert all(bool(only_valid[i]["gt_valid"]) for i in range(len(only_valid)))
