"""Stage ingest: one trajectory's ROS 2 bag -> per-topic tables, recorded image payloads and a QC record.

`ingest_trajectory(bag, out_dir, settings)` reads the bag (directory or single .db3 / .mcap file,
split, zstd-compressed; see `dvrkds.bags`) in ONE pass in receive order and writes into out_dir:

- `joints.parquet`: role (psm | psm_setpoint | jaw | ecm | ecm_setpoint), stamp_ns (header),
  receive_ns (bag time), position list<float64> (6 / 6 / 1 / 4 / 4 values). Rows per role in
  receive order; header stamps strictly increasing per role (checked).
- `tracker.parquet`: tool, source ('pose' | 'valid'), stamp_ns, receive_ns, valid bool,
  position fixed_size_list<float64>[3] (m), quaternion fixed_size_list<float64>[4] (x, y, z, w).
  One 'pose' row per `/micron/<tool>/measured_cp` message (valid True; PoseStamped or
  TransformStamped) and one 'valid' row per `measured_cp_valid` Bool (stamp_ns = receive time, as a
  Bool has no header; position / quaternion NaN; valid = the flag). A marker is lost between a
  'valid' row with valid False and the next one with valid True; pose rows are only what was sent.
- `cp.parquet` (only when the bag has `/PSM1/measured_cp` or `/ECM/measured_cp`): arm, stamp_ns,
  receive_ns, position [3], quaternion [4].
- `suj.parquet` (only when the bag has a setup-joint topic, `dvrkds.bags.topics.SUJ_ROLES`): arm
  (psm | ecm), source (local_cp: the arm's base in the cart frame | cp: `/SUJ/<arm>/measured_cp`, the
  ECM's in the cart frame, a PSM's in the ECM tip frame | js: the setup joints), stamp_ns, receive_ns,
  pose fixed_size_list<float64>[16] (row-major 4x4, m; NaN for js), position list<float64> (the setup
  joints; empty for poses). SUJ stamps are the time the pots were last read, so they repeat and may
  predate the bag: they are not checked for order or range. A SUJ topic of another type (e.g. a
  dVRK 1.x geometry_msgs/Pose without a header) is skipped with a note. QC: per stream `suj_<arm>_<source>`,
  its count and `motion_mm` / `motion_deg` (joints: `motion`, the largest joint excursion), the largest
  deviation from the recording's robust mean; over `ingest.suj_max_motion_mm` / `_deg` a note says
  the setup joints moved during the recording.
- `images_left.parquet`, `images_right.parquet`: frame_index (0.. in recording order), stamp_ns,
  receive_ns, format ('jpeg' | 'png'), data binary. CompressedImage payloads are kept as recorded;
  raw Images are encoded losslessly once, as PNG. Written in row groups of `chunk_frames` frames, so
  memory holds a few frames, never the bag. The DeepLabCut row of an image is its frame_index.
- `camera_info.json`: {left: {...}, right: {...}} first CameraInfo of each side (width, height, K, D,
  R, P, distortion_model, frame_id) and its message count; {} for a side without one.
- `qc.json`: per stream: count, first / last stamp, duration_s, rate_hz, median_period_s,
  max_gap_s, gaps (longer than max_gap_s: start_ns, length_s), dropped (frames / messages missing
  from the gaps, from the median period), receive latency median; the image streams also width and
  height (px, of the images kept); `preset` (params.yaml ingest.preset), `image_topics` {side: topic,
  pipeline ('configured' or the dVRK video pipeline read when the configured topic is absent, see
  dvrkds.bags.topics.IMAGE_PIPELINES), configured}; plus the bag's notes (and one per such fallback).

Bad input raises `InputError` (one line naming the bag, topic, message index and field): a missing
required topic (psm, jaw, ecm, left_image, right_image), a topic of the wrong type, an empty bag, a
truncated storage file, non-monotonic or duplicated header stamps, NaN or wrong-length joint
arrays, an image that cannot be decoded. On error out_dir is removed (nothing partial is left).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.bags import TopicMap, open_bag
from dvrkds.bags.records import (
    BOOL,
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    JOINT_STATE,
    POSE_STAMPED,
    TRANSFORM_STAMPED,
    CompressedImageRecord,
    RecordError,
    bool_record,
    camera_info_record,
    image_record,
    joint_state_record,
    pose_record,
)
from dvrkds.bags.topics import DEFAULT_PRESET, PRESETS, SUJ_ROLES, topics_from_params
from dvrkds.dataset.manifest import arm_topics
from dvrkds.errors import InputError
from dvrkds.params import Section
from dvrkds.stages.integrity import check_quaternion, check_receive, check_stamp, check_values, decoded_size, shortfall
from dvrkds.stages.suj_table import suj_qc, suj_row, write_suj

JOINT_ROLES = {"psm": 6, "psm_setpoint": 6, "jaw": 1, "ecm": 4, "ecm_setpoint": 4}
REQUIRED_ROLES = ("psm", "jaw", "ecm")

IMAGE_SCHEMA = pa.schema([
    ("frame_index", pa.int32()),
    ("stamp_ns", pa.int64()),
    ("receive_ns", pa.int64()),
    ("format", pa.string()),
    ("data", pa.binary()),
])


def _fsl(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    flat = np.ascontiguousarray(np.asarray(values, np.float64).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float64()), width)


def topic_map_from_params(topics: Optional[Mapping[str, Any]], preset: str = DEFAULT_PRESET) -> tuple[TopicMap, str]:
    """params.yaml `ingest.topics` over the names of `ingest.preset` -> (TopicMap, ECM setpoint topic).
    `ecm_setpoint` is accepted beside the TopicMap keys (see dvrkds.bags.topics.topics_from_params)."""
    return topics_from_params(preset, topics)


@dataclass(frozen=True)
class Settings:
    """params.yaml `ingest`: the topic names (`preset`: crtk | dvrk1, the names of dvrkds.bags.topics.PRESETS;
    `topics` overrides single names), the stream gap reported in QC (s) and the images per Parquet row group."""

    topics: TopicMap
    ecm_setpoint_topic: str
    max_gap_s: float
    chunk_frames: int
    max_undecodable_fraction: float
    max_stamp_offset_s: float
    suj_max_motion_mm: float
    suj_max_motion_deg: float
    preset: str = DEFAULT_PRESET

    @classmethod
    def from_params(cls, params: Section) -> "Settings":
        p = params.section("ingest")
        preset = p.choice("preset", PRESETS)
        topics, ecm_sp = topic_map_from_params(p.mapping("topics"), preset)
        fraction = p.number("max_undecodable_fraction", minimum=0)
        if fraction >= 1:
            raise InputError(f"params.yaml: ingest.max_undecodable_fraction: {fraction:g} is not below 1")
        return cls(topics=topics, ecm_setpoint_topic=ecm_sp, max_gap_s=p.number("max_gap_s", positive=True),
                   chunk_frames=p.integer("chunk_frames", minimum=1), max_undecodable_fraction=fraction,
                   max_stamp_offset_s=p.number("max_stamp_offset_s", positive=True),
                   suj_max_motion_mm=p.number("suj_max_motion_mm", positive=True),
                   suj_max_motion_deg=p.number("suj_max_motion_deg", positive=True), preset=preset)

    def for_arm(self, arm: str) -> "Settings":
        """These settings reading the joints of `arm` (PSM1 | PSM2 | PSM3, the manifest's `arm`), in either preset."""
        return replace(self, topics=arm_topics(self.topics, arm))


def _payload_format(rec: CompressedImageRecord) -> str:
    fmt = rec.format.lower()
    if "png" in fmt:
        return "png"
    if "jpeg" in fmt or "jpg" in fmt or not fmt:
        return "jpeg"
    raise RecordError(f"compressed image format {rec.format!r} is not supported (jpeg or png)")


class _ImageSink:
    """Streams one camera's images into a Parquet file, `chunk` frames per row group."""

    def __init__(self, path: Path, chunk: int) -> None:
        self.path, self.chunk = path, chunk
        self.writer: Optional[pq.ParquetWriter] = None
        self.rows: list[tuple] = []
        self.count = 0

    def add(self, frame_index: int, stamp: int, receive: int, fmt: str, data: bytes) -> None:
        self.rows.append((frame_index, stamp, receive, fmt, data))
        self.count += 1
        if len(self.rows) >= self.chunk:
            self.flush()

    def flush(self) -> None:
        if self.writer is None:
            self.writer = pq.ParquetWriter(self.path, IMAGE_SCHEMA, compression="none")
        if self.rows:
            cols = list(zip(*self.rows))
            self.writer.write_table(pa.table([pa.array(c, t.type) for c, t in zip(cols, IMAGE_SCHEMA)], schema=IMAGE_SCHEMA))
            self.rows = []

    def close(self) -> None:
        self.flush()
        if self.writer is not None:
            self.writer.close()


def _stream_qc(stamps: np.ndarray, receives: np.ndarray, max_gap_s: float) -> dict[str, Any]:
    n = int(len(stamps))
    out: dict[str, Any] = {"count": n}
    if n == 0:
        return out
    stamps = np.asarray(stamps, np.int64)
    out.update(first_ns=int(stamps[0]), last_ns=int(stamps[-1]), duration_s=(int(stamps[-1]) - int(stamps[0])) / 1e9)
    if len(receives):
        out["latency_median_ms"] = float(np.median(np.asarray(receives, np.int64) - stamps) / 1e6)
    if n < 2:
        return out
    d = np.diff(stamps) / 1e9
    period = float(np.median(d))
    out.update(rate_hz=(n - 1) / out["duration_s"] if out["duration_s"] > 0 else None,
               median_period_s=period, max_gap_s=float(d.max()))
    big = np.flatnonzero(d > max_gap_s)
    out["gaps"] = [{"start_ns": int(stamps[i]), "length_s": float(d[i])} for i in big[:50]]
    out["gap_count"] = int(len(big))
    dropped = np.round(d / period) - 1 if period > 0 else np.zeros_like(d)
    out["dropped"] = int(np.clip(dropped, 0, None)[d > 1.5 * period].sum()) if period > 0 else 0
    return out


def _check_stamps(bag: Path, topic: str, stamps: list[int]) -> None:
    if len(stamps) < 2:
        return
    a = np.asarray(stamps, np.int64)
    bad = np.flatnonzero(np.diff(a) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        kind = "duplicated" if a[i] == a[i - 1] else "non-monotonic"
        raise InputError(
            f"bag {bag}: topic {topic}: message {i}: {kind} header stamp {int(a[i])} ns "
            f"(previous {int(a[i - 1])} ns); fix the recording's clock or drop the bad messages"
        )


def _check_pose(rec: Any, span: tuple, max_offset_s: float) -> None:
    check_values(rec.position, "position")
    check_quaternion(rec.quaternion)
    check_stamp(rec.stamp_ns, *span, max_offset_s)


def ingest_trajectory(bag_path: Path | str, out_dir: Path | str, settings: Settings, png_compression: int = 1) -> dict[str, Any]:
    """Ingest one bag into out_dir (created; see the module docstring). Returns the QC record.
    png_compression: zlib level of the PNGs that raw Images are stored as (lossless at any level)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        return _ingest(Path(bag_path), out, settings, png_compression)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise


def _ingest(bag_path: Path, out: Path, settings: Settings, png_level: int) -> dict:
    import cv2

    tm, ecm_sp, max_gap_s, chunk = settings.topics, settings.ecm_setpoint_topic, settings.max_gap_s, settings.chunk_frames

    # lossless; the PNG "up" row filter with zlib level 1 is both faster and smaller than the
    # default adaptive filtering on camera images
    png_params = [cv2.IMWRITE_PNG_COMPRESSION, png_level]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):
        png_params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
    with open_bag(bag_path) as bag:
        if bag.message_count == 0:
            raise InputError(f"bag {bag_path} is empty (0 messages); record the trajectory again or remove it from the manifest")
        checksummed = bag.verify_checksums()
        span = bag.recorded_span()  # metadata.yaml's, kept apart from the messages it checks
        avail = set(bag.topics)
        roles: dict[str, str] = {"psm": tm.psm, "psm_setpoint": tm.psm_setpoint, "jaw": tm.jaw, "ecm": tm.ecm, "ecm_setpoint": ecm_sp}
        handlers: dict[str, tuple[str, Any]] = {}
        for role, topic in roles.items():
            if role in REQUIRED_ROLES or topic in avail:
                bag.require_topic(topic, (JOINT_STATE,))
                handlers[topic] = ("joint", role)
        image_topics: dict[str, dict[str, str]] = {}
        for side in ("left", "right"):
            choice = tm.image_choice(side, avail)
            if choice is None:
                bag.require_topic(getattr(tm, f"{side}_image"), (IMAGE, COMPRESSED_IMAGE))  # raises: missing
            topic, info_topic = choice.topic, choice.camera_info
            bag.require_topic(topic, (IMAGE, COMPRESSED_IMAGE))
            handlers[topic] = ("image", side)
            image_topics[side] = {"topic": topic, "pipeline": choice.pipeline, "configured": getattr(tm, f"{side}_image")}
            if info_topic in avail:
                bag.require_topic(info_topic, (CAMERA_INFO,))
                handlers[info_topic] = ("info", side)
        for tool in tm.tracker:
            pose_t, valid_t = tm.tracker_topics(tool)
            if pose_t in avail:
                bag.require_topic(pose_t, (POSE_STAMPED, TRANSFORM_STAMPED))
                handlers[pose_t] = ("tracker", tool)
            if valid_t in avail:
                bag.require_topic(valid_t, (BOOL,))
                handlers[valid_t] = ("valid", tool)
        for arm, topic in (("psm", tm.psm_cp), ("ecm", tm.ecm_cp)):
            if topic in avail:
                bag.require_topic(topic, (POSE_STAMPED, TRANSFORM_STAMPED))
                handlers[topic] = ("cp", arm)
        suj_notes: list[str] = []
        for role, (arm, source) in SUJ_ROLES.items():
            topic = getattr(tm, role)
            if topic in avail:
                try:
                    bag.require_topic(topic, (JOINT_STATE,) if source == "js" else (POSE_STAMPED, TRANSFORM_STAMPED))
                except InputError as err:  # optional: a SUJ topic we cannot read leaves the rest of the bag usable
                    suj_notes.append(f"setup joints: {err} (skipped)")
                    continue
                handlers[topic] = ("suj", role)

        joints: dict[str, list] = {r: [] for r in JOINT_ROLES}
        tracker_rows: list[tuple] = []
        cp_rows: list[tuple] = []
        suj_rows: list[tuple] = []
        infos: dict[str, dict] = {}
        info_counts = {"left": 0, "right": 0}
        sinks = {s: _ImageSink(out / f"images_{s}.parquet", chunk) for s in ("left", "right")}
        img_stamps: dict[str, list[int]] = {"left": [], "right": []}
        img_recv: dict[str, list[int]] = {"left": [], "right": []}
        index: dict[str, int] = {t: 0 for t in handlers}
        undecodable: dict[str, list[int]] = {"left": [], "right": []}
        image_size: dict[str, Optional[tuple[int, int]]] = {"left": None, "right": None}
        try:
            for topic, receive_ns, msg in bag.iter_messages(list(handlers)):
                i = index[topic]
                index[topic] = i + 1
                kind, key = handlers[topic]
                try:
                    check_receive(receive_ns, *span)
                    if kind == "joint":
                        rec = joint_state_record(msg, JOINT_ROLES[key])
                        check_values(rec.position, "position")
                        check_stamp(rec.stamp_ns, *span, settings.max_stamp_offset_s)
                        joints[key].append((rec.stamp_ns, receive_ns, rec.position))
                    elif kind == "image":
                        rec = image_record(msg)
                        check_stamp(rec.stamp_ns, *span, settings.max_stamp_offset_s)
                        if isinstance(rec, CompressedImageRecord):
                            fmt, data = _payload_format(rec), rec.data
                            size = decoded_size(data) if data else None
                            if size is not None and image_size[key] is None:
                                image_size[key] = size
                            if size is None or size != image_size[key]:  # damaged: dropped, counted, index kept
                                undecodable[key].append(i)
                                continue
                        else:
                            if image_size[key] is None:
                                image_size[key] = (int(rec.image.shape[1]), int(rec.image.shape[0]))
                            ok, buf = cv2.imencode(".png", rec.image, png_params)
                            if not ok:
                                raise RecordError("cannot encode the image as PNG")
                            fmt, data = "png", buf.tobytes()
                        sinks[key].add(i, rec.stamp_ns, receive_ns, fmt, data)
                        img_stamps[key].append(rec.stamp_ns)
                        img_recv[key].append(receive_ns)
                    elif kind == "info":
                        info_counts[key] += 1
                        if key not in infos:
                            rec = camera_info_record(msg)
                            infos[key] = {"width": rec.width, "height": rec.height, "distortion_model": rec.distortion_model,
                                          "frame_id": rec.frame_id, "K": rec.K.tolist(), "D": rec.D.tolist(),
                                          "R": rec.R.tolist(), "P": rec.P.tolist(), "stamp_ns": rec.stamp_ns}
                    elif kind == "tracker":
                        rec = pose_record(msg)
                        _check_pose(rec, span, settings.max_stamp_offset_s)
                        tracker_rows.append((key, "pose", rec.stamp_ns, receive_ns, True, rec.position, rec.quaternion))
                    elif kind == "valid":
                        rec = bool_record(msg)
                        tracker_rows.append((key, "valid", receive_ns, receive_ns, rec.data, np.full(3, np.nan), np.full(4, np.nan)))
                    elif kind == "cp":
                        rec = pose_record(msg)
                        _check_pose(rec, span, settings.max_stamp_offset_s)
                        cp_rows.append((key, rec.stamp_ns, receive_ns, rec.position, rec.quaternion))
                    elif kind == "suj":
                        suj_rows.append(suj_row(key, msg, receive_ns))
                except RecordError as err:
                    raise InputError(f"bag {bag_path}: topic {topic}: message {i}: {err}") from None
        finally:
            for s in sinks.values():
                s.close()
        notes = list(bag.notes) + suj_notes
        topic_of = {v: k for k, v in handlers.items()}
        for topic, (listed, in_metadata) in bag.expected_counts(list(handlers)).items():
            why = shortfall(topic, index[topic], listed, in_metadata)
            if why is not None:
                raise InputError(f"bag {bag_path}: {why}")
    for side, bad in undecodable.items():
        total = len(bad) + len(img_stamps[side])
        if bad and len(bad) > settings.max_undecodable_fraction * total:
            raise InputError(f"bag {bag_path}: topic {topic_of[('image', side)]}: {len(bad)} of {total} images do not "
                             f"decode (first: message {bad[0]}); over ingest.max_undecodable_fraction "
                             f"{settings.max_undecodable_fraction:g}: the bag is damaged")

    # ---- checks ------------------------------------------------------------------------------
    for role, rows in joints.items():
        if role in REQUIRED_ROLES and not rows:
            raise InputError(f"bag {bag_path}: topic {roles[role]} has no messages; it is required ({role} joints)")
        _check_stamps(bag_path, roles[role], [r[0] for r in rows])
    for side in ("left", "right"):
        if not img_stamps[side]:
            raise InputError(f"bag {bag_path}: topic {topic_of[('image', side)]} has no messages; the {side} images are required")
        _check_stamps(bag_path, topic_of[("image", side)], img_stamps[side])
    for tool in tm.tracker:
        st = [r[2] for r in tracker_rows if r[0] == tool and r[1] == "pose"]
        if st:
            _check_stamps(bag_path, tm.tracker[tool], st)

    # ---- tables ------------------------------------------------------------------------------
    jr = [(role, s, r, p) for role in JOINT_ROLES for (s, r, p) in joints[role]]
    pq.write_table(pa.table({
        "role": pa.array([x[0] for x in jr], pa.string()),
        "stamp_ns": pa.array([x[1] for x in jr], pa.int64()),
        "receive_ns": pa.array([x[2] for x in jr], pa.int64()),
        "position": pa.array([x[3].tolist() for x in jr], pa.list_(pa.float64())),
    }), out / "joints.parquet", compression="zstd")
    tracker_rows.sort(key=lambda r: (r[0], r[3]))
    pq.write_table(pa.table({
        "tool": pa.array([r[0] for r in tracker_rows], pa.string()),
        "source": pa.array([r[1] for r in tracker_rows], pa.string()),
        "stamp_ns": pa.array([r[2] for r in tracker_rows], pa.int64()),
        "receive_ns": pa.array([r[3] for r in tracker_rows], pa.int64()),
        "valid": pa.array([bool(r[4]) for r in tracker_rows], pa.bool_()),
        "position": _fsl(np.array([r[5] for r in tracker_rows]).reshape(-1, 3), 3),
        "quaternion": _fsl(np.array([r[6] for r in tracker_rows]).reshape(-1, 4), 4),
    }), out / "tracker.parquet", compression="zstd")
    if cp_rows:
        pq.write_table(pa.table({
            "arm": pa.array([r[0] for r in cp_rows], pa.string()),
            "stamp_ns": pa.array([r[1] for r in cp_rows], pa.int64()),
            "receive_ns": pa.array([r[2] for r in cp_rows], pa.int64()),
            "position": _fsl(np.array([r[3] for r in cp_rows]).reshape(-1, 3), 3),
            "quaternion": _fsl(np.array([r[4] for r in cp_rows]).reshape(-1, 4), 4),
        }), out / "cp.parquet", compression="zstd")
    if suj_rows:
        write_suj(out / "suj.parquet", suj_rows)
    for side in ("left", "right"):
        if side in infos:
            infos[side]["count"] = info_counts[side]
    (out / "camera_info.json").write_text(json.dumps(infos, indent=1))

    # ---- QC ----------------------------------------------------------------------------------
    streams: dict[str, Any] = {}
    for role, rows in joints.items():
        if rows:
            streams[role] = dict(topic=roles[role], **_stream_qc(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), max_gap_s))
    for side in ("left", "right"):
        streams[f"image_{side}"] = dict(topic=topic_of[("image", side)],
                                        **_stream_qc(np.array(img_stamps[side]), np.array(img_recv[side]), max_gap_s))
    for tool in tm.tracker:
        pose = [r for r in tracker_rows if r[0] == tool and r[1] == "pose"]
        valid = [r for r in tracker_rows if r[0] == tool and r[1] == "valid"]
        if pose or valid:
            q = _stream_qc(np.array([r[2] for r in pose], np.int64), np.array([r[3] for r in pose], np.int64), max_gap_s)
            q.update(topic=tm.tracker[tool], valid_messages=len(valid), valid_false=int(sum(1 for r in valid if not r[4])))
            streams[f"tracker_{tool}"] = q
    suj_streams, suj_moved = suj_qc(suj_rows, {r: getattr(tm, r) for r in SUJ_ROLES}, settings.suj_max_motion_mm,
                                    settings.suj_max_motion_deg)
    streams.update(suj_streams)
    notes += suj_moved
    missing = [t for t in (*tm.tracker.values(),) if t not in avail]
    for side in ("left", "right"):
        streams[f"image_{side}"]["undecodable"] = len(undecodable[side])
        streams[f"image_{side}"]["undecodable_frames"] = undecodable[side][:50]
        streams[f"image_{side}"]["width"], streams[f"image_{side}"]["height"] = image_size[side] or (None, None)
        if image_topics[side]["pipeline"] != "configured":
            notes.append(f"{side} images: the configured topic {image_topics[side]['configured']} (and its /compressed twin) "
                         f"is absent; read {image_topics[side]['topic']} of the {image_topics[side]['pipeline']} video pipeline")
    qc = {"bag": str(bag_path), "checksummed_files": checksummed, "streams": streams, "stereo_count_difference": len(img_stamps["left"]) - len(img_stamps["right"]),
          "missing_optional_topics": sorted(missing), "preset": settings.preset, "image_topics": image_topics, "notes": notes}
    (out / "qc.json").write_text(json.dumps(qc, indent=1, default=float))
    return qc
