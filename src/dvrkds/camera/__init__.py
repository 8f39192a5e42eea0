"""Stereo pinhole model, differentiable projection, calibration files and rectification."""

from dvrkds.camera.calibration import (
    CameraCalibration,
    OpenCVStereoCalibration,
    StereoCalibration,
    load_stereo_calibration,
    read_opencv_stereo,
    read_ros_camera,
    read_ros_stereo,
    stereo_calibration_from_opencv,
    stereo_calibration_from_physical,
    write_opencv_stereo,
    write_ros_camera,
    write_ros_stereo,
)
from dvrkds.camera.model import NEAR_PLANE_M, StereoCamera, project_points, project_stereo

__all__ = [
    "NEAR_PLANE_M",
    "StereoCamera",
    "project_points",
    "project_stereo",
    "CameraCalibration",
    "StereoCalibration",
    "OpenCVStereoCalibration",
    "load_stereo_calibration",
    "read_ros_camera",
    "read_ros_stereo",
    "write_ros_camera",
    "write_ros_stereo",
    "read_opencv_stereo",
    "write_opencv_stereo",
    "stereo_calibration_from_opencv",
    "stereo_calibration_from_physical",
]
