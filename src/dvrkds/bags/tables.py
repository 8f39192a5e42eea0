"""Typed, streaming access to one topic: records one at a time, or a DataFrame for small topics."""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING, Any, Callable, Iterator, Optional, Sequence

import numpy as np

from dvrkds.bags.reader import BagReader
from dvrkds.bags.records import (
    CONVERTER_TYPES,
    RecordError,
    bool_record,
    camera_info_record,
    joint_state_record,
    pose_record,
)
from dvrkds.errors import InputError

if TYPE_CHECKING:  # pandas costs 0.3 s to import; the stages that never need it skip it
    import pandas as pd

Converter = Callable[[Any], Any]


def _expected_types(converter: Converter) -> Optional[tuple[str, ...]]:
    base = converter
    while isinstance(base, functools.partial):
        base = base.func
    return CONVERTER_TYPES.get(base)


def iter_records(
    reader: BagReader,
    topic: str,
    converter: Converter,
    msgtypes: Optional[Sequence[str]] = None,
    start: Optional[int] = None,
    stop: Optional[int] = None,
) -> Iterator[tuple[int, int, Any]]:
    """Yield (message index, receive_ns, record) for one topic, in receive-time order.

    Streams (one message in memory at a time): use this for image topics. The topic must exist
    and have one of `msgtypes` (default: the types the converter accepts), else one InputError;
    a message the converter rejects gives one InputError naming the bag, topic and index.
    """
    types = tuple(msgtypes) if msgtypes is not None else _expected_types(converter)
    reader.require_topic(topic, types)
    for index, (_, receive_ns, msg) in enumerate(reader.iter_messages([topic], start, stop)):
        try:
            record = converter(msg)
        except RecordError as err:
            raise InputError(f"bag {reader.path}: topic {topic}: message {index}: {err}") from None
        yield index, receive_ns, record


def read_table(
    reader: BagReader,
    topic: str,
    converter: Converter,
    msgtypes: Optional[Sequence[str]] = None,
    start: Optional[int] = None,
    stop: Optional[int] = None,
) -> pd.DataFrame:
    """One row per message of a (small) topic: stamp_ns (header stamp; the receive time for
    header-less messages such as Bool), receive_ns (bag time), then the record's fields
    (numpy arrays stay arrays in object columns). Rows are in receive-time order."""
    rows: list[dict[str, Any]] = []
    names: Optional[list[str]] = None
    for _, receive_ns, record in iter_records(reader, topic, converter, msgtypes, start, stop):
        row = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}
        row.setdefault("stamp_ns", receive_ns)
        row["receive_ns"] = receive_ns
        rows.append(row)
        names = names or list(row)
    import pandas as pd

    if not rows:
        return pd.DataFrame({"stamp_ns": pd.Series([], dtype="int64"), "receive_ns": pd.Series([], dtype="int64")})
    columns = ["stamp_ns", "receive_ns"] + [n for n in (names or []) if n not in ("stamp_ns", "receive_ns")]
    frame = pd.DataFrame.from_records(rows, columns=columns)
    frame["stamp_ns"] = frame["stamp_ns"].astype("int64")
    frame["receive_ns"] = frame["receive_ns"].astype("int64")
    frame.attrs.update({"bag": str(reader.path), "topic": topic, "msgtype": reader.topics[topic].msgtype})
    return frame


def joint_state_table(reader: BagReader, topic: str, n_joints: Optional[int] = None) -> pd.DataFrame:
    """JointState topic -> DataFrame (stamp_ns, receive_ns, names, position, velocity, effort);
    NaN values or a wrong number of positions give an InputError naming the topic and message index."""
    return read_table(reader, topic, functools.partial(joint_state_record, n_joints=n_joints))


def pose_table(reader: BagReader, topic: str) -> pd.DataFrame:
    """PoseStamped or TransformStamped topic -> (stamp_ns, receive_ns, frame_id, position, quaternion, child_frame_id)."""
    return read_table(reader, topic, pose_record)


def bool_table(reader: BagReader, topic: str) -> pd.DataFrame:
    """Bool topic -> (stamp_ns = receive_ns, receive_ns, data)."""
    return read_table(reader, topic, bool_record)


def camera_info_table(reader: BagReader, topic: str) -> pd.DataFrame:
    """CameraInfo topic -> (stamp_ns, receive_ns, frame_id, width, height, distortion_model, K, D, R, P)."""
    return read_table(reader, topic, camera_info_record)


def stack_column(frame: pd.DataFrame, column: str, dtype: Any = np.float64) -> np.ndarray:
    """An object column of equal-length arrays -> one (N, ...) array; (0, 0) for an empty table."""
    if len(frame) == 0 or column not in frame:
        return np.zeros((0, 0), dtype=dtype)
    return np.stack([np.asarray(v, dtype=dtype) for v in frame[column]])
