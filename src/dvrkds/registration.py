"""Rig calibration files beside the camera pair (left.yaml, right.yaml) in calib/<set>/.

registration.yaml: the base-to-base transform T_ecm_psm (PSM RCM frame in the ECM RCM frame)
and the camera offset T_ecmtip_cam (rectified left camera, OpenCV convention, in the ECM tip's
dVRK camera frame), plus the instrument name. `registration: suj` in place of T_ecm_psm says the
base-to-base transform comes from each recording's setup joints (the bag's SUJ topics; see
dvrkds.stages.suj_table.resolve_registration); T_ecmtip_cam is still required.

tracker.yaml: the optical tracker's calibration: T_marker_cam (the camera in the frame of the
marker fixed on the endoscope: the marker-to-camera hand-eye) and, per jaw marker, T_marker_jaw
(the jaw frame in its marker's frame), with the tracker tool names used in the topics.

Matrices are written as {rows: 4, cols: 4, data: [16 row-major values]} in metres, like the ROS
camera_calibration files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from dvrkds.errors import CalibrationError, InputError
from dvrkds.files import atomic_write_text, load_yaml
from dvrkds.kinematics.tables import TOOLS


#: registration.yaml `registration:` values: T_ecm_psm written in the file, or from the bag's setup joints
REGISTRATION_SOURCES = ("fixed", "suj")


def _matrix_dict(T: np.ndarray) -> dict:
    return {"rows": 4, "cols": 4, "data": [float(x) for x in np.asarray(T, dtype=np.float64).reshape(-1)]}


def _read_yaml(path: Path) -> dict:
    try:
        data = load_yaml(path, "write it or point the stage at the right calibration set")
    except InputError as exc:  # the same one line, as the calibration error it is
        raise CalibrationError(str(exc)) from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: expected a YAML mapping at the top level")
    return data


def _rigid(data: dict, key: str, path: Path) -> np.ndarray:
    node = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise CalibrationError(f"{path}: missing field '{key}'")
        node = node[part]
    if not isinstance(node, dict) or "data" not in node:
        raise CalibrationError(f"{path}: field '{key}' must be a mapping with rows, cols and data")
    try:
        values = np.array(node["data"], dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: field '{key}.data' must hold numbers") from None
    if node.get("rows", 4) != 4 or node.get("cols", 4) != 4 or values.size != 16:
        raise CalibrationError(f"{path}: field '{key}' must be a 4x4 matrix (16 values), got {values.size}")
    T = values.reshape(4, 4)
    if not np.all(np.isfinite(T)):
        raise CalibrationError(f"{path}: field '{key}' holds non-finite values")
    R = T[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
        raise CalibrationError(f"{path}: field '{key}' rotation is not orthonormal (R R^T != I or det < 0)")
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise CalibrationError(f"{path}: field '{key}' last row must be 0 0 0 1")
    return T


@dataclass(frozen=True)
class Registration:
    """Base-to-base and camera offset of one calibration set."""

    T_ecm_psm: np.ndarray
    T_ecmtip_cam: np.ndarray
    tool: str = "LARGE_NEEDLE_DRIVER_400006"

    def write(self, path: str | os.PathLike) -> None:
        header = "# dvrkds registration (metres; 4x4 row-major)\n"
        body = {
            "tool": self.tool,
            "T_ecm_psm": _matrix_dict(self.T_ecm_psm),
            "T_ecmtip_cam": _matrix_dict(self.T_ecmtip_cam),
        }
        atomic_write_text(path, header + yaml.safe_dump(body, sort_keys=False, default_flow_style=None))

    @classmethod
    def read(cls, path: str | os.PathLike) -> "Registration":
        """A fixed registration.yaml; one with `registration: suj` is refused (it needs the recording:
        dvrkds.stages.suj_table.resolve_registration)."""
        path = Path(path)
        data = _read_yaml(path)
        if registration_source(data, path) == "suj":
            raise CalibrationError(f"{path}: says registration: suj, so T_ecm_psm comes from each recording's setup "
                                   f"joints; read it per recording (dvrkds.stages.suj_table.resolve_registration)")
        return cls(_rigid(data, "T_ecm_psm", path), _rigid(data, "T_ecmtip_cam", path), _tool(data, path))

    @classmethod
    def read_suj(cls, path: str | os.PathLike, T_ecm_psm: np.ndarray) -> "Registration":
        """A registration.yaml with `registration: suj`, completed by `T_ecm_psm` (4, 4) from the setup joints."""
        path = Path(path)
        data = _read_yaml(path)
        if registration_source(data, path) != "suj":
            raise CalibrationError(f"{path}: has no 'registration: suj'; read it with Registration.read")
        if "T_ecm_psm" in data:
            raise CalibrationError(f"{path}: gives both 'registration: suj' and T_ecm_psm; keep one of them")
        return cls(np.asarray(T_ecm_psm, np.float64), _rigid(data, "T_ecmtip_cam", path), _tool(data, path))

    def write_suj(self, path: str | os.PathLike) -> None:
        """registration.yaml with `registration: suj` in place of T_ecm_psm (this T_ecm_psm is not written)."""
        header = "# dvrkds registration (metres; 4x4 row-major); T_ecm_psm from each recording's setup joints\n"
        body = {"tool": self.tool, "registration": "suj", "T_ecmtip_cam": _matrix_dict(self.T_ecmtip_cam)}
        atomic_write_text(path, header + yaml.safe_dump(body, sort_keys=False, default_flow_style=None))


def registration_source(data: dict, path: Path) -> str:
    """registration.yaml's `registration:` (one of REGISTRATION_SOURCES); 'fixed' when absent."""
    source = data.get("registration", "fixed")
    if source not in REGISTRATION_SOURCES:
        raise CalibrationError(f"{path}: field 'registration' is {source!r}; use suj (from the bag's setup joints) "
                               f"or leave it out and give T_ecm_psm")
    return source


def read_registration_source(path: str | os.PathLike) -> str:
    """'fixed' or 'suj': where the base-to-base transform of a registration.yaml comes from."""
    return registration_source(_read_yaml(Path(path)), Path(path))


def _tool(data: dict, path: Path) -> str:
    tool = data.get("tool", "LARGE_NEEDLE_DRIVER_400006")
    if tool not in TOOLS:
        raise CalibrationError(f"{path}: unknown tool '{tool}'; known: {', '.join(TOOLS)}")
    return tool


@dataclass(frozen=True)
class TrackerCalibration:
    """MicronTracker calibration: marker-to-camera hand-eye and marker-to-jaw offsets."""

    T_marker_cam: np.ndarray
    T_marker_jaw: dict[str, np.ndarray]  # 'jaw_1', 'jaw_2'
    tools: dict[str, str]  # role -> tracker tool name: ecm, jaw_1, jaw_2

    def write(self, path: str | os.PathLike) -> None:
        header = "# dvrkds tracker calibration (metres; 4x4 row-major)\n"
        body = {
            "tools": dict(self.tools),
            "T_marker_cam": _matrix_dict(self.T_marker_cam),
            "T_marker_jaw": {k: _matrix_dict(v) for k, v in self.T_marker_jaw.items()},
        }
        atomic_write_text(path, header + yaml.safe_dump(body, sort_keys=False, default_flow_style=None))

    @classmethod
    def read(cls, path: str | os.PathLike) -> "TrackerCalibration":
        path = Path(path)
        data = _read_yaml(path)
        tools = data.get("tools", {"ecm": "ecm_tip", "jaw_1": "jaw_1", "jaw_2": "jaw_2"})
        if not isinstance(tools, dict) or set(tools) != {"ecm", "jaw_1", "jaw_2"}:
            raise CalibrationError(f"{path}: field 'tools' must map ecm, jaw_1 and jaw_2 to tracker tool names")
        jaws = {k: _rigid(data, f"T_marker_jaw.{k}", path) for k in ("jaw_1", "jaw_2")}
        return cls(_rigid(data, "T_marker_cam", path), jaws, {k: str(v) for k, v in tools.items()})
