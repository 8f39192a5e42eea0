"""Building ROS 2 messages (Humble definitions) for the recorder, with rosbags' typestore."""

from __future__ import annotations

import numpy as np
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types

JOINT_STATE = "sensor_msgs/msg/JointState"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
BOOL = "std_msgs/msg/Bool"


def header(stamp_ns: int, frame_id: str = ""):
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return _T["std_msgs/msg/Header"](stamp=_T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id)


def joint_state(stamp_ns: int, names: tuple[str, ...], position: np.ndarray, velocity: np.ndarray | None = None):
    empty = np.zeros(0, np.float64)
    return _T[JOINT_STATE](
        header=header(stamp_ns), name=list(names), position=np.asarray(position, np.float64),
        velocity=empty if velocity is None else np.asarray(velocity, np.float64), effort=empty,
    )


def image(stamp_ns: int, bgr: np.ndarray, frame_id: str):
    h, w = bgr.shape[:2]
    return _T[IMAGE](header=header(stamp_ns, frame_id), height=h, width=w, encoding="bgr8", is_bigendian=0,
                     step=w * 3, data=np.ascontiguousarray(bgr).reshape(-1))


def compressed_image(stamp_ns: int, jpeg: bytes, frame_id: str):
    return _T[COMPRESSED_IMAGE](header=header(stamp_ns, frame_id), format="bgr8; jpeg compressed bgr8",
                                data=np.frombuffer(jpeg, np.uint8))


def camera_info(stamp_ns: int, calib, frame_id: str):
    """From a dvrkds.camera.CameraCalibration."""
    roi = _T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _T[CAMERA_INFO](
        header=header(stamp_ns, frame_id), height=calib.height, width=calib.width,
        distortion_model=calib.distortion_model, d=np.asarray(calib.D, np.float64).reshape(-1),
        k=np.asarray(calib.K, np.float64).reshape(-1), r=np.asarray(calib.R, np.float64).reshape(-1),
        p=np.asarray(calib.P, np.float64).reshape(-1), binning_x=0, binning_y=0, roi=roi,
    )


def pose_stamped(stamp_ns: int, T: np.ndarray, frame_id: str):
    from dvrkds.geometry import matrix_to_quaternion
    import torch

    q = matrix_to_quaternion(torch.as_tensor(T[:3, :3], dtype=torch.float64)).numpy()
    P = _T["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3]))
    Q = _T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    return _T[POSE_STAMPED](header=header(stamp_ns, frame_id), pose=_T["geometry_msgs/msg/Pose"](position=P, orientation=Q))


def transform_stamped(stamp_ns: int, T: np.ndarray, frame_id: str, child_frame_id: str):
    from dvrkds.geometry import matrix_to_quat

    q = matrix_to_quat(T[None, :3, :3])[0]
    V = _T["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3]))
    Q = _T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    return _T[TRANSFORM_STAMPED](header=header(stamp_ns, frame_id), child_frame_id=child_frame_id,
                                 transform=_T["geometry_msgs/msg/Transform"](translation=V, rotation=Q))


def boolean(value: bool):
    return _T[BOOL](data=bool(value))


def serialize(msg, msgtype: str) -> bytes:
    return TYPESTORE.serialize_cdr(msg, msgtype)
