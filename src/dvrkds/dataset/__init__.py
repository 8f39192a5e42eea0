"""The dataset: shard schema, writer, reader, splits and a torch Dataset (DESIGN.md section 5)."""

from dvrkds.dataset.reader import ShardReader, ShardTorchDataset, collate, shard_files, to_numpy
from dvrkds.dataset.schema import FEATURES, SCHEMA_VERSION, SHARD_PATTERN, feature_info, shard_name, shard_schema
from dvrkds.dataset.splits import SPLITS, assign_splits, scenario_counts, split_document

__all__ = [
    "FEATURES", "SCHEMA_VERSION", "SHARD_PATTERN", "SPLITS", "ShardReader", "ShardTorchDataset", "assign_splits",
    "collate", "feature_info", "scenario_counts", "shard_files", "shard_name", "shard_schema", "split_document",
    "to_numpy",
]
