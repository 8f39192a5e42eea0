"""Which topic holds what: a preset of names (params.yaml `ingest.preset`), overridable one by one
from params.yaml `ingest.topics`.

Defaults (preset `crtk`): the dVRK 2.x arm topics, named after the CRTK conventions
(`/<arm>/measured_js`, `setpoint_js`, `measured_cp`; https://crtk-robotics.readthedocs.io and
https://dvrk.readthedocs.io), the same names on ROS 1 and ROS 2; the stereo images of the dVRK video
pipeline under `/jhu_daVinci/`, and the tracker poses `/micron/<tool>/measured_cp` that `dvrkds simulate`
records. Preset `dvrk1`: the dVRK 1.x names (`/dvrk/<arm>/state_joint_current`, sensor_msgs/JointState;
`/dvrk/<arm>/position_cartesian_current`, geometry_msgs/PoseStamped). When the configured image topic
is absent, the topics of common dVRK video pipelines are tried (`IMAGE_PIPELINES`, `image_choice`).
The setup-joint topics (`SUJ_ROLES`) are the dVRK console's `/SUJ/<arm>/measured_js`, `measured_cp`
and `local/measured_cp` (dVRK 1.x: `/dvrk/SUJ/<arm>/state_joint_current`, `position_cartesian_current`,
`position_cartesian_local_current`); see docs/data.md, Calibration sets.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any, Collection, Mapping, NamedTuple, Optional

from dvrkds.errors import InputError

TRACKER_TOOLS = ("ecm_tip", "jaw_1", "jaw_2")
#: the ECM setpoint topic of preset crtk (a key of `ingest.topics` beside the TopicMap fields)
DEFAULT_ECM_SETPOINT = "/ECM/setpoint_js"
DEFAULT_PRESET = "crtk"
#: params.yaml `ingest.preset` -> the topic names that differ from the TopicMap defaults (`ecm_setpoint`
#: included); PSM1's names, which `dvrkds.dataset.manifest.arm_topics` turns into another arm's
PRESETS: dict[str, dict[str, str]] = {
    "crtk": {},  # dVRK 2.x, ROS 1 and ROS 2
    "dvrk1": {  # dVRK 1.x (ROS 1)
        "psm": "/dvrk/PSM1/state_joint_current",
        "psm_setpoint": "/dvrk/PSM1/state_joint_desired",
        "jaw": "/dvrk/PSM1/state_jaw_current",
        "ecm": "/dvrk/ECM/state_joint_current",
        "ecm_setpoint": "/dvrk/ECM/state_joint_desired",
        "psm_cp": "/dvrk/PSM1/position_cartesian_current",
        "ecm_cp": "/dvrk/ECM/position_cartesian_current",
        "suj_psm_local_cp": "/dvrk/SUJ/PSM1/position_cartesian_local_current",
        "suj_psm_cp": "/dvrk/SUJ/PSM1/position_cartesian_current",
        "suj_ecm_local_cp": "/dvrk/SUJ/ECM/position_cartesian_local_current",
        "suj_ecm_cp": "/dvrk/SUJ/ECM/position_cartesian_current",
        "suj_psm_js": "/dvrk/SUJ/PSM1/state_joint_current",
        "suj_ecm_js": "/dvrk/SUJ/ECM/state_joint_current",
    },
}
#: the TopicMap fields of the setup-joint (SUJ) topics, all optional: role -> (arm, source) of suj.parquet
SUJ_ROLES: dict[str, tuple[str, str]] = {
    "suj_psm_local_cp": ("psm", "local_cp"), "suj_psm_cp": ("psm", "cp"), "suj_ecm_local_cp": ("ecm", "local_cp"),
    "suj_ecm_cp": ("ecm", "cp"), "suj_psm_js": ("psm", "js"), "suj_ecm_js": ("ecm", "js"),
}
#: (name, raw image topic of `{side}`) of common dVRK video pipelines, tried in this order (each with its
#: `/compressed` twin) when the configured image topic is absent from a bag
IMAGE_PIPELINES: tuple[tuple[str, str], ...] = (
    ("jhu_daVinci", "/jhu_daVinci/{side}/image_raw"),
    ("decklink", "/jhu_daVinci/{side}/decklink/jhu_daVinci_{side}/image_raw"),
    ("stereo", "/stereo/{side}/image_raw"),
)
#: then any one rig's `/<rig>/<side>/image_raw` or `/<rig>/<side>/decklink/<rig>_<side>/image_raw`
_RIG_IMAGE = r"/(?P<rig>[^/]+)/{side}(?:/decklink/(?P=rig)_{side})?/image_raw(?:/compressed)?"


class ImageChoice(NamedTuple):
    """The image topic read for one camera: `topic`, its `pipeline` ('configured', a name of
    IMAGE_PIPELINES, or 'rig <rig>') and the CameraInfo topic that goes with it."""

    topic: str
    pipeline: str
    camera_info: str


def _tracker(suffix: str) -> dict[str, str]:
    return {tool: f"/micron/{tool}/{suffix}" for tool in TRACKER_TOOLS}


@dataclass(frozen=True)
class TopicMap:
    """Topic names of one recording. Image topics name the raw image; the `/compressed` variant
    (or, given a `/compressed` name, the raw one) is accepted too: see `image_topic`."""

    psm: str = "/PSM1/measured_js"
    psm_setpoint: str = "/PSM1/setpoint_js"
    jaw: str = "/PSM1/jaw/measured_js"
    ecm: str = "/ECM/measured_js"
    psm_cp: str = "/PSM1/measured_cp"
    ecm_cp: str = "/ECM/measured_cp"
    # setup joints (dVRK 2.x SUJ component; optional): local/measured_cp is the arm's base in the cart frame
    suj_psm_local_cp: str = "/SUJ/PSM1/local/measured_cp"
    suj_psm_cp: str = "/SUJ/PSM1/measured_cp"
    suj_ecm_local_cp: str = "/SUJ/ECM/local/measured_cp"
    suj_ecm_cp: str = "/SUJ/ECM/measured_cp"
    suj_psm_js: str = "/SUJ/PSM1/measured_js"
    suj_ecm_js: str = "/SUJ/ECM/measured_js"
    left_image: str = "/jhu_daVinci/left/image_raw"
    right_image: str = "/jhu_daVinci/right/image_raw"
    left_camera_info: str = "/jhu_daVinci/left/camera_info"
    right_camera_info: str = "/jhu_daVinci/right/camera_info"
    tracker: dict[str, str] = field(default_factory=lambda: _tracker("measured_cp"))
    tracker_valid: dict[str, str] = field(default_factory=lambda: _tracker("measured_cp_valid"))

    @classmethod
    def from_dict(cls, data: Optional[Mapping[str, Any]], where: str = "params.yaml ingest.topics") -> "TopicMap":
        """Defaults overridden by `data`; an unknown key or a non-string topic is one InputError.

        `tracker` / `tracker_valid` are maps tool -> topic; given, they replace the default tools.
        A tool given in only one of them gets the default name in the other.
        """
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise InputError(f"{where}: expected a mapping of role: topic, got {type(data).__name__}")
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; known keys: {', '.join(known)}")
        values: dict[str, Any] = {}
        for key, value in data.items():
            if key in ("tracker", "tracker_valid"):
                if not isinstance(value, Mapping) or not value:
                    raise InputError(f"{where}.{key}: expected a mapping of tool: topic (e.g. jaw_1: /micron/jaw_1/measured_cp)")
                for tool, topic in value.items():
                    _check_topic(topic, f"{where}.{key}.{tool}")
                values[key] = {str(k): str(v) for k, v in value.items()}
            else:
                _check_topic(value, f"{where}.{key}")
                values[key] = value
        if "tracker" in values and "tracker_valid" not in values:
            values["tracker_valid"] = {t: f"/micron/{t}/measured_cp_valid" for t in values["tracker"]}
        if "tracker_valid" in values and "tracker" not in values:
            values["tracker"] = {t: f"/micron/{t}/measured_cp" for t in values["tracker_valid"]}
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (dict(v) if isinstance(v := getattr(self, f.name), dict) else v) for f in dataclasses.fields(self)}

    def image_topic(self, side: str, available: Collection[str]) -> Optional[str]:
        """The image topic of `side` ("left" / "right") present in `available` (see `image_choice`), or None."""
        choice = self.image_choice(side, available)
        return None if choice is None else choice.topic

    def image_choice(self, side: str, available: Collection[str]) -> Optional[ImageChoice]:
        """The image topic of `side` present in `available`: the configured name or its raw /
        `/compressed` counterpart; else the first of IMAGE_PIPELINES present; else the one rig's
        `/<rig>/<side>/image_raw` (None when several rigs have one, or none does). The CameraInfo topic
        is the configured one for the configured image, else the pipeline's `.../camera_info`."""
        if side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', not {side!r}")
        for name in image_candidates(getattr(self, f"{side}_image")):
            if name in available:
                return ImageChoice(name, "configured", getattr(self, f"{side}_camera_info"))
        for pipeline, pattern in IMAGE_PIPELINES:
            for name in image_candidates(pattern.format(side=side)):
                if name in available:
                    return ImageChoice(name, pipeline, _camera_info_of(name))
        rig = re.compile(_RIG_IMAGE.format(side=side))
        found = sorted(t for t in available if rig.fullmatch(t))
        rigs = {rig.fullmatch(t).group("rig") for t in found}
        if len(rigs) != 1:
            return None
        raw = [t for t in found if not t.endswith("/compressed")]
        name = (raw or found)[0]
        return ImageChoice(name, f"rig {rigs.pop()}", _camera_info_of(name))

    def tracker_topics(self, tool: str) -> tuple[str, str]:
        """(pose topic, validity topic) of a tracker tool."""
        if tool not in self.tracker:
            raise InputError(f"tracker tool {tool!r} is not in the topic map (tools: {', '.join(self.tracker)})")
        return self.tracker[tool], self.tracker_valid.get(tool, f"/micron/{tool}/measured_cp_valid")


def preset_names(preset: Any, where: str = "params.yaml ingest.preset") -> dict[str, str]:
    """The topic names of `preset` (see PRESETS); an unknown preset is one InputError."""
    if not isinstance(preset, str) or preset not in PRESETS:
        raise InputError(f"{where}: {preset!r} is not one of {', '.join(PRESETS)} (the topic names of dVRK 2.x / CRTK "
                         f"or dVRK 1.x); override single names in ingest.topics")
    return dict(PRESETS[preset])


def topics_from_params(preset: Any = DEFAULT_PRESET, topics: Optional[Mapping[str, Any]] = None,
                       where: str = "params.yaml ingest") -> tuple[TopicMap, str]:
    """params.yaml `ingest.preset` and `ingest.topics` -> (TopicMap, ECM setpoint topic): the preset's
    names, each overridden by `topics` (the TopicMap keys plus `ecm_setpoint`)."""
    if topics is not None and not isinstance(topics, Mapping):
        raise InputError(f"{where}.topics: expected a mapping of role: topic, got {type(topics).__name__}")
    data = {**preset_names(preset, f"{where}.preset"), **dict(topics or {})}
    ecm_sp = data.pop("ecm_setpoint", DEFAULT_ECM_SETPOINT)
    _check_topic(ecm_sp, f"{where}.topics.ecm_setpoint")
    return TopicMap.from_dict(data, f"{where}.topics"), ecm_sp


def _camera_info_of(image_topic: str) -> str:
    """The CameraInfo topic beside an image topic: `<camera>/image_raw[/compressed]` -> `<camera>/camera_info`."""
    base = image_candidates(image_topic)[1] if image_topic.endswith("/compressed") else image_topic
    return base.rsplit("/", 1)[0] + "/camera_info"


def image_candidates(topic: str) -> tuple[str, str]:
    """A configured image topic and its counterpart: raw <-> raw + '/compressed'."""
    if topic.endswith("/compressed"):
        return topic, topic[: -len("/compressed")]
    return topic, topic.rstrip("/") + "/compressed"


def _check_topic(value: Any, where: str) -> None:
    if not isinstance(value, str) or not value.strip() or any(c.isspace() for c in value):
        raise InputError(f"{where}: expected a topic name such as /PSM1/measured_js, got {value!r}")
