"""Stereo pinhole model, differentiable projection, calibration files and rectification."""

from dvrkds.camera.model import NEAR_PLANE_M, StereoCamera, project_points, project_stereo

__all__ = ["NEAR_PLANE_M", "StereoCamera", "project_points", "project_stereo"]
