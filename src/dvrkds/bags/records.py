"""Deserialized ROS 2 and ROS 1 messages -> plain records (numpy arrays, int64 ns stamps).

Each converter takes one message object (as rosbags deserializes it, from a ROS 2 or a ROS 1 bag)
and returns a frozen dataclass. Types are named the ROS 2 way (`ros2_type_name`); the ROS 1 field
spellings that differ (CameraInfo's K / D / R / P, a header's `seq`, `secs` / `nsecs` stamps) are
read as well. A message that cannot be converted raises `RecordError` (a ValueError with a short
reason); `read_table` / `iter_records` add the bag, topic and message index to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Union

import numpy as np

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
BOOL = "std_msgs/msg/Bool"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"


class RecordError(ValueError):
    """A message whose content cannot be turned into a record (the reason, without context)."""


def ros2_type_name(msgtype: str) -> str:
    """A message type's ROS 2 name: ROS 1's `sensor_msgs/JointState` -> `sensor_msgs/msg/JointState`
    (ROS 2 names are kept)."""
    parts = msgtype.strip("/").split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 and all(parts) else msgtype


def stamp_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (sec, nanosec), or a ROS 1 time (secs, nsecs) -> int nanoseconds."""
    if hasattr(stamp, "sec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


# ---------------------------------------------------------------------------- joint states
@dataclass(frozen=True)
class JointStateRecord:
    """sensor_msgs/msg/JointState: positions in rad / m, shapes (n,); velocity, effort may be (0,)."""

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def joint_state_record(msg: Any, n_joints: Optional[int] = None) -> JointStateRecord:
    """JointState -> JointStateRecord; RecordError on NaN or on a wrong number of positions.

    n_joints: the expected number of positions (6 for a PSM, 1 for its jaw, 4 for the ECM), if known.
    """
    names = tuple(str(x) for x in msg.name)
    position = np.asarray(msg.position, dtype=np.float64).copy()
    velocity = np.asarray(msg.velocity, dtype=np.float64).copy()
    effort = np.asarray(msg.effort, dtype=np.float64).copy()
    if n_joints is not None and position.shape[0] != n_joints:
        raise RecordError(f"{position.shape[0]} positions, expected {n_joints}")
    if names and position.shape[0] != len(names):
        raise RecordError(f"{position.shape[0]} positions for {len(names)} joint names")
    for field, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        if values.size and values.shape[0] != position.shape[0]:
            raise RecordError(f"{values.shape[0]} {field} values for {position.shape[0]} positions")
        if values.size and not np.all(np.isfinite(values)):
            bad = [names[i] if i < len(names) else str(i) for i in np.flatnonzero(~np.isfinite(values))]
            raise RecordError(f"{field} is NaN or infinite for joint(s) {', '.join(bad)}")
    return JointStateRecord(stamp_ns(msg.header.stamp), names, position, velocity, effort)


# ---------------------------------------------------------------------------- poses
@dataclass(frozen=True)
class PoseRecord:
    """A pose: position (3,) in m, quaternion (4,) as (x, y, z, w); child_frame_id only for transforms."""

    stamp_ns: int
    frame_id: str
    position: np.ndarray
    quaternion: np.ndarray
    child_frame_id: str = ""


def pose_record(msg: Any) -> PoseRecord:
    """geometry_msgs/msg/PoseStamped (dVRK >= 2.2) or TransformStamped (before) -> PoseRecord."""
    if hasattr(msg, "pose"):
        p, q, child = msg.pose.position, msg.pose.orientation, ""
    elif hasattr(msg, "transform"):
        p, q, child = msg.transform.translation, msg.transform.rotation, str(msg.child_frame_id)
    else:
        raise RecordError(f"{type(msg).__name__} is neither a PoseStamped nor a TransformStamped")
    return PoseRecord(
        stamp_ns(msg.header.stamp),
        str(msg.header.frame_id),
        np.array([p.x, p.y, p.z], dtype=np.float64),
        np.array([q.x, q.y, q.z, q.w], dtype=np.float64),
        child,
    )


# ---------------------------------------------------------------------------- bool
@dataclass(frozen=True)
class BoolRecord:
    """std_msgs/msg/Bool (no header: the table's stamp is the receive time)."""

    data: bool


def bool_record(msg: Any) -> BoolRecord:
    return BoolRecord(bool(msg.data))


# ---------------------------------------------------------------------------- images
_CHANNELS = {"bgr8": 3, "rgb8": 3, "mono8": 1, "bgra8": 4, "rgba8": 4, "8uc1": 1, "8uc3": 3}


@dataclass(frozen=True)
class ImageRecord:
    """sensor_msgs/msg/Image decoded to `image`: (H, W, 3) BGR uint8, whatever the encoding was."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    encoding: str
    image: np.ndarray


@dataclass(frozen=True)
class CompressedImageRecord:
    """sensor_msgs/msg/CompressedImage: the payload as recorded (`decode_image` decodes it)."""

    stamp_ns: int
    frame_id: str
    format: str
    data: bytes


def image_record(msg: Any) -> Union[ImageRecord, CompressedImageRecord]:
    """Image -> ImageRecord (BGR (H, W, 3) uint8, honouring `step`); CompressedImage -> CompressedImageRecord."""
    if not hasattr(msg, "step"):
        if hasattr(msg, "format"):
            return CompressedImageRecord(
                stamp_ns(msg.header.stamp), str(msg.header.frame_id), str(msg.format), bytes(np.asarray(msg.data, dtype=np.uint8))
            )
        raise RecordError(f"{type(msg).__name__} is neither an Image nor a CompressedImage")
    encoding = str(msg.encoding)
    channels = _CHANNELS.get(encoding.lower())
    if channels is None:
        raise RecordError(f"image encoding {encoding!r} is not supported (bgr8, rgb8, mono8, bgra8, rgba8)")
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row = width * channels
    if step < row:
        raise RecordError(f"step {step} is smaller than width*channels = {row}")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    need = (height - 1) * step + row if height else 0
    if data.size < need:
        raise RecordError(f"{data.size} data bytes for a {width}x{height} {encoding} image with step {step} (need {need})")
    if data.size >= height * step:
        rows = data[: height * step].reshape(height, step)
    else:  # the last row lacks its padding
        rows = np.zeros(height * step, dtype=np.uint8)
        rows[: data.size] = data
        rows = rows.reshape(height, step)
    pixels = rows[:, :row].reshape(height, width, channels)
    enc = encoding.lower()
    if enc in ("bgr8", "8uc3"):
        bgr = pixels.copy()
    elif enc == "rgb8":
        bgr = pixels[:, :, ::-1].copy()
    elif enc in ("mono8", "8uc1"):
        bgr = np.repeat(pixels, 3, axis=2)
    elif enc == "bgra8":
        bgr = pixels[:, :, :3].copy()
    else:  # rgba8
        bgr = pixels[:, :, 2::-1].copy()
    return ImageRecord(stamp_ns(msg.header.stamp), str(msg.header.frame_id), width, height, encoding, bgr)


def decode_image(record: Union[ImageRecord, CompressedImageRecord]) -> np.ndarray:
    """(H, W, 3) BGR uint8 pixels of an image record (JPEG / PNG payloads via cv2.imdecode)."""
    if isinstance(record, ImageRecord):
        return record.image
    import cv2

    buf = np.frombuffer(record.data, dtype=np.uint8)
    image = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if image is None:
        raise RecordError(f"compressed image ({record.format!r}, {buf.size} bytes) cannot be decoded")
    return image


#: JPEG start-of-frame markers (baseline, progressive, lossless...; not DHT C4, JPG C8, DAC CC)
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def encoded_image_size(data: bytes) -> Optional[tuple[int, int]]:
    """(width, height) of a JPEG or PNG payload read from its header (without decoding it);
    None when the payload is neither or its header is cut short."""
    b = bytes(data[:8])
    if b == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if b[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _SOF_MARKERS:
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        if marker == 0x01 or 0xD0 <= marker <= 0xD9:  # markers without a length
            i += 2
            continue
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    return None


# ---------------------------------------------------------------------------- camera info
@dataclass(frozen=True)
class CameraInfoRecord:
    """sensor_msgs/msg/CameraInfo: K (3, 3), D (n,), R (3, 3), P (3, 4) (fields k, d, r, p in ROS 2,
    K, D, R, P in ROS 1)."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    distortion_model: str
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray


def camera_info_record(msg: Any) -> CameraInfoRecord:
    def mat(values: Any, shape: tuple[int, int], name: str) -> np.ndarray:
        a = np.asarray(values, dtype=np.float64).reshape(-1)
        if a.size != shape[0] * shape[1]:
            raise RecordError(f"{name} has {a.size} values, expected {shape[0] * shape[1]}")
        return a.reshape(shape).copy()

    def field(name: str) -> Any:
        return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())

    return CameraInfoRecord(
        stamp_ns(msg.header.stamp),
        str(msg.header.frame_id),
        int(msg.width),
        int(msg.height),
        str(msg.distortion_model),
        mat(field("k"), (3, 3), "K"),
        np.asarray(field("d"), dtype=np.float64).reshape(-1).copy(),
        mat(field("r"), (3, 3), "R"),
        mat(field("p"), (3, 4), "P"),
    )


# Which message types each converter accepts (read_table checks the topic's type against it).
CONVERTER_TYPES: dict[Any, tuple[str, ...]] = {
    joint_state_record: (JOINT_STATE,),
    pose_record: (POSE_STAMPED, TRANSFORM_STAMPED),
    bool_record: (BOOL,),
    image_record: (IMAGE, COMPRESSED_IMAGE),
    camera_info_record: (CAMERA_INFO,),
}
