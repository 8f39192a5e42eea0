"""Reading the shards: column projection, filters by split and scenario, numpy batches, and a
torch Dataset; nothing loads a whole split into memory.

    from dvrkds.dataset import ShardReader, ShardTorchDataset
    r = ShardReader("data/shards", split="train", scenario=["plain", "tissue"])
    df = r.to_pandas(columns=["trajectory", "T_cam_eef_gt", "gt_valid"])
    for batch in r.iter_batches(256, columns=["theta_obs", "T_cam_eef_gt"]):   # numpy, reshaped
        batch["T_cam_eef_gt"].shape   # (B, 4, 4)
    ds = ShardTorchDataset("data/shards", split="train", columns=["theta_obs", "mask_left"], decode_masks=True)

Other readers need no help (the files are plain Parquet with Hugging Face names):

    pandas.read_parquet("data/shards/train-00000-of-00001.parquet")
    pyarrow.dataset.dataset(sorted(glob.glob("data/shards/*.parquet")))   # or, the folder itself:
    pyarrow.dataset.dataset("data/shards", format="parquet", exclude_invalid_files=True)  # skips meta/*.json
    datasets.load_dataset("parquet", data_files={"train": "data/shards/train-*.parquet",
                          "validation": "data/shards/validation-*.parquet", "test": "data/shards/test-*.parquet",
                          "novel": "data/shards/novel-*.parquet"})
    # (Hugging Face `datasets` is not a dependency and was not installed to test this call; the
    # names follow its {split}-{index:05d}-of-{count:05d}.parquet convention, so the glob per split
    # is all it needs. Streaming works the same with streaming=True.)
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from dvrkds.dataset.schema import FEATURES, IMAGE_FEATURES
from dvrkds.errors import InputError

_NAME = re.compile(r"^(?P<split>[A-Za-z0-9_]+)-(?P<index>\d{5})-of-(?P<count>\d{5})\.parquet$")
_SHAPES = {n: v[1] for n, v in {**FEATURES, **IMAGE_FEATURES}.items()}


def _as_list(x) -> list[str] | None:
    if x is None:
        return None
    return [x] if isinstance(x, str) else list(x)


def shard_files(root: Path, split: str | Sequence[str] | None = None) -> list[Path]:
    """The shard files under root (optionally of some splits), in split then index order."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: no such shards folder; run `dvrkds run shards`")
    splits = _as_list(split)
    files = []
    for p in sorted(root.glob("*.parquet")):
        m = _NAME.match(p.name)
        if m and (splits is None or m["split"] in splits):
            files.append(p)
    if splits:
        order = {s: i for i, s in enumerate(splits)}
        files.sort(key=lambda p: (order[_NAME.match(p.name)["split"]], p.name))
    if not files:
        raise InputError(f"{root}: no shard files{' for split ' + ', '.join(splits) if splits else ''}")
    return files


def to_numpy(column: pa.ChunkedArray | pa.Array, name: str | None = None) -> np.ndarray:
    """An Arrow column -> numpy; fixed-size lists become (N, *shape) (shape from the schema when
    known), binary stays an object array of bytes."""
    col = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if pa.types.is_fixed_size_list(col.type):
        width = col.type.list_size
        flat = col.flatten().to_numpy(zero_copy_only=False)
        shape = _SHAPES.get(name or "", (width,)) or (width,)
        return flat.reshape((len(col),) + tuple(shape))
    if pa.types.is_binary(col.type) or pa.types.is_large_binary(col.type) or pa.types.is_string(col.type):
        return np.array(col.to_pylist(), dtype=object)
    return col.to_numpy(zero_copy_only=False)


class ShardReader:
    """The shards of some splits and scenarios (None: all)."""

    def __init__(self, root: str | Path = "data/shards", split: str | Sequence[str] | None = None,
                 scenario: str | Sequence[str] | None = None, trajectory: str | Sequence[str] | None = None,
                 gt_valid_only: bool = False) -> None:
        self.root = Path(root)
        self.files = shard_files(self.root, split)
        self.split = _as_list(split)
        self.scenario = _as_list(scenario)
        self.trajectory = _as_list(trajectory)
        self.gt_valid_only = gt_valid_only
        self.dataset = ds.dataset([str(p) for p in self.files], format="parquet")

    @property
    def info(self) -> dict:
        p = self.root / "meta" / "info.json"
        return json.loads(p.read_text()) if p.is_file() else {}

    @property
    def stats(self) -> dict:
        p = self.root / "meta" / "stats.json"
        return json.loads(p.read_text()) if p.is_file() else {}

    @property
    def columns(self) -> list[str]:
        return list(self.dataset.schema.names)

    def filter(self):
        expr = None
        for col, values in (("scenario", self.scenario), ("trajectory", self.trajectory)):
            if values:
                e = pc.field(col).isin(values)
                expr = e if expr is None else expr & e
        if self.gt_valid_only:
            e = pc.field("gt_valid") == True  # noqa: E712 - an Arrow expression
            expr = e if expr is None else expr & e
        return expr

    def _check(self, columns: Iterable[str] | None) -> list[str] | None:
        if columns is None:
            return None
        columns = list(columns)
        bad = [c for c in columns if c not in self.columns]
        if bad:
            raise InputError(f"{self.root}: no column {', '.join(bad)} in the shards (have {', '.join(self.columns)})")
        return columns

    def to_table(self, columns: Iterable[str] | None = None) -> pa.Table:
        return self.dataset.to_table(columns=self._check(columns), filter=self.filter())

    def to_pandas(self, columns: Iterable[str] | None = None):
        return self.to_table(columns).to_pandas()

    def count(self) -> int:
        return self.dataset.count_rows(filter=self.filter())

    __len__ = count

    def iter_batches(self, batch_size: int = 256, columns: Iterable[str] | None = None) -> Iterator[dict[str, np.ndarray]]:
        """{column: numpy (B, *shape)} batches, streamed from the files (row group at a time)."""
        cols = self._check(columns)
        for rb in self.dataset.to_batches(columns=cols, filter=self.filter(), batch_size=batch_size):
            if rb.num_rows:
                yield {n: to_numpy(rb.column(i), n) for i, n in enumerate(rb.schema.names)}


class ShardTorchDataset:
    """A map-style torch Dataset over the shards: item i -> {column: tensor} (strings stay str,
    masks / images bytes unless decode_masks / decode_images). Rows are read a row group
    (= one trajectory) at a time, only the projected columns, and the last row group is cached."""

    def __init__(self, root: str | Path = "data/shards", split=None, scenario=None, columns: Sequence[str] | None = None,
                 gt_valid_only: bool = False, decode_masks: bool = False, decode_images: bool = False,
                 dtype=None) -> None:
        import torch

        self.reader = ShardReader(root, split, scenario, gt_valid_only=gt_valid_only)
        self.columns = self.reader._check(columns) or self.reader.columns
        self.decode_masks, self.decode_images = decode_masks, decode_images
        self.dtype = dtype or torch.float32
        # index: (file, row group, row) of every selected row, from two small columns only
        index = []
        scen, trajs, valid_only = self.reader.scenario, self.reader.trajectory, gt_valid_only
        for fi, path in enumerate(self.reader.files):
            pf = pq.ParquetFile(path)
            for rg in range(pf.num_row_groups):
                t = pf.read_row_group(rg, columns=["scenario", "trajectory", "gt_valid"])
                keep = np.ones(t.num_rows, bool)
                if scen:
                    keep &= np.isin(np.array(t.column("scenario").to_pylist(), dtype=object), scen)
                if trajs:
                    keep &= np.isin(np.array(t.column("trajectory").to_pylist(), dtype=object), trajs)
                if valid_only:
                    keep &= t.column("gt_valid").to_numpy(zero_copy_only=False).astype(bool)
                index.extend((fi, rg, int(r)) for r in np.flatnonzero(keep))
        self.index = index
        self._cache: tuple[tuple[int, int], dict] | None = None

    def __len__(self) -> int:
        return len(self.index)

    def _group(self, fi: int, rg: int) -> dict:
        if self._cache is None or self._cache[0] != (fi, rg):
            t = pq.ParquetFile(self.reader.files[fi]).read_row_group(rg, columns=self.columns)
            self._cache = ((fi, rg), {n: to_numpy(t.column(n), n) for n in self.columns})
        return self._cache[1]

    def __getitem__(self, i: int) -> dict:
        import torch

        if i < 0:
            i += len(self)
        fi, rg, r = self.index[i]
        group = self._group(fi, rg)
        out = {}
        for n, values in group.items():
            v = values[r]
            if n.startswith("mask_") and self.decode_masks:
                out[n] = torch.from_numpy(_decode(v, gray=True))
            elif n.startswith("image_") and self.decode_images:
                out[n] = torch.from_numpy(_decode(v, gray=False))
            elif isinstance(v, (bytes, str)) or v is None:
                out[n] = v
            elif isinstance(v, np.ndarray) and v.dtype.kind == "f":
                out[n] = torch.tensor(v, dtype=self.dtype)
            elif isinstance(v, (np.floating, float)):
                out[n] = torch.tensor(float(v), dtype=self.dtype)
            elif isinstance(v, (np.bool_, bool)):
                out[n] = torch.tensor(bool(v))
            else:
                out[n] = torch.tensor(np.asarray(v))
        return out


def _decode(payload: bytes, gray: bool) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("a mask or image in the shards is not a decodable PNG/JPEG")
    return img


def collate(items: list[dict]) -> dict:
    """torch DataLoader collate_fn: stacks tensors, lists the rest (strings, bytes)."""
    import torch

    out = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        out[k] = torch.stack(vals) if isinstance(vals[0], torch.Tensor) else vals
    return out
