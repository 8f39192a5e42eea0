"""`dvrkds correct RECORDING --model DIR --out OUT`: corrected poses of a recording as a ROS 2 bag.

The recording (a bag, or a trajectory of the workspace's manifest) is streamed in receive order:
joint readings go to a `Corrector`, left and right images are paired by header stamp (within
`--stereo-tolerance-ms`), and each pair is corrected once the joints past its stamp have arrived
(bounded memory: a few pairs wait). OUT is a rosbag2 folder (mcap, chunk CRCs) written under a
temporary name and renamed at the end, holding per stereo pair, stamped with the left image:
/ARM/corrected/measured_cp and /ARM/corrected/local/measured_cp (geometry_msgs/msg/PoseStamped),
/ARM/corrected/jaw/measured_js (sensor_msgs/msg/JointState), /ARM/corrected/theta_correction
(std_msgs/msg/Float64MultiArray, theta_hat - theta_obs); with --with-inputs, the input messages too
(ROS 2 recordings only).
"""

from __future__ import annotations

import shutil
import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import typer

from dvrkds.cli import app

POSE = "geometry_msgs/msg/PoseStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
ARRAY = "std_msgs/msg/Float64MultiArray"


@dataclass
class Summary:
    frames: int = 0
    latency_s: list[float] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)

    def skip(self, why: str) -> None:
        self.skipped[why] = self.skipped.get(why, 0) + 1

    def line(self, out: Path) -> str:
        lat = np.array(self.latency_s) * 1e3
        timing = f"latency mean {lat.mean():.1f} ms, p95 {np.percentile(lat, 95):.1f} ms" if len(lat) else "no latency"
        skipped = ", ".join(f"{n} {why}" for why, n in sorted(self.skipped.items())) or "none"
        return f"{out}: {self.frames} corrected frames; {timing}; skipped: {skipped}"


def corrected_messages(pose: Any, arm: str, frame_id: str) -> list[tuple[str, str, Any]]:
    """[(topic, type, message)] of one CorrectedPose."""
    from dvrkds.sim import messages as M

    T = M.TYPESTORE.types
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return [
        (f"/{arm}/corrected/measured_cp", POSE, M.pose_stamped(pose.stamp_ns, pose.T_cam_eef, frame_id)),
        (f"/{arm}/corrected/local/measured_cp", POSE, M.pose_stamped(pose.stamp_ns, pose.T_rcm_eef, f"{arm}_base")),
        (f"/{arm}/corrected/jaw/measured_js", JOINT_STATE, M.joint_state(pose.stamp_ns, ("jaw",), np.array([pose.jaw]))),
        (f"/{arm}/corrected/theta_correction", ARRAY, T[ARRAY](layout=layout, data=np.asarray(pose.correction, np.float64))),
    ]


def correct_bag(bag_path: Path, corrector: Any, out: Path, arm: str, topics: Any, keypoints: Optional[dict] = None,
                with_inputs: bool = False, tolerance_ns: int = 5_000_000,
                progress: Optional[Callable[[int], None]] = None) -> Summary:
    """Stream `bag_path` through `corrector` into the bag folder `out` (see the module docstring);
    keypoints: {side: (N, K, 2) rectified px, (N, K) confidences} by image index of each camera."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from dvrkds.bags import decode_image, image_record, joint_state_record, open_bag
    from dvrkds.bags.mcap_crc import rewrite_with_crcs
    from dvrkds.errors import InputError
    from dvrkds.sim import messages as M

    summary = Summary()
    staging = out.with_name(f".{out.name}.partial")  # rosbags names the storage file after its folder: out.name inside
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    tmp = staging / out.name
    try:
        with open_bag(bag_path) as bag:
            if with_inputs and bag.is_ros1:
                raise InputError(f"{bag_path}: --with-inputs copies ROS 2 messages; this is a ROS 1 bag (drop --with-inputs)")
            image = {s: topics.image_topic(s, bag.topics) for s in ("left", "right")}
            for side, t in image.items():
                if t is None:
                    raise InputError(f"{bag_path}: no {side} image topic ({topics.left_image if side == 'left' else topics.right_image})")
            roles = {topics.psm: "psm", topics.jaw: "jaw", topics.ecm: "ecm"}
            for t in roles:
                bag.require_topic(t)
            names = [*roles, image["left"], image["right"]]
            read = set(names)
            if with_inputs:  # every input topic of a type ROS 2 Humble knows (a lab's custom types are left out)
                names += [n for n, t in bag.topics.items() if t.decodable and n not in read and t.msgtype in M.TYPESTORE.types]
                for n, t in bag.topics.items():
                    if n not in names:
                        summary.skip(f"messages of {n} not copied ({t.msgtype})")
            with Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
                conns: dict[str, Any] = {}

                def write(topic: str, msgtype: str, stamp: int, data: bytes) -> None:
                    if topic not in conns:
                        conns[topic] = writer.add_connection(topic, msgtype, typestore=M.TYPESTORE)
                    writer.write(conns[topic], stamp, data)

                pending = {"left": deque(), "right": deque()}  # (stamp, image index, record)
                count = {"left": 0, "right": 0}
                ready: deque = deque()  # stereo pairs waiting for their joints
                joints = _Joints()
                joints_ns = -1

                def flush(final: bool) -> None:
                    while ready and (final or ready[0][0] - corrector.lag_ns <= joints_ns):
                        stamp, (li, lrec), (ri, rrec) = ready.popleft()
                        kp = None
                        if keypoints:
                            kp = (np.stack([keypoints["left"][0][li], keypoints["right"][0][ri]]),
                                  np.stack([keypoints["left"][1][li], keypoints["right"][1][ri]]))
                        pose = corrector.step(decode_image(lrec), decode_image(rrec), stamp, kp)
                        if pose is None:
                            summary.skip("without joints within max_gap_s")
                            continue
                        for topic, msgtype, msg in corrected_messages(pose, arm, lrec.frame_id or "left_rectified"):
                            write(topic, msgtype, stamp, M.serialize(msg, msgtype))
                        summary.frames += 1
                        summary.latency_s.append(pose.latency_s)
                        if progress:
                            progress(summary.frames)

                for topic, receive_ns, data in bag.raw_messages(names):
                    if with_inputs:
                        write(topic, bag.topics[topic].msgtype, receive_ns, data)
                    if topic not in read:
                        continue
                    msg = bag.deserialize(topic, data)
                    if topic in roles:
                        joints_ns = joints.add(roles[topic], joint_state_record(msg), corrector)
                    else:
                        side = "left" if topic == image["left"] else "right"
                        rec = image_record(msg)
                        pending[side].append((rec.stamp_ns, count[side], rec))
                        count[side] += 1
                        _pair(pending, tolerance_ns, ready, summary)
                    flush(False)
                flush(True)
                for side in ("left", "right"):
                    for _ in pending[side]:
                        summary.skip(f"{side} images without a stereo partner")
        for part in sorted(tmp.glob("*.mcap")):
            rewrite_with_crcs(part)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return summary


class _Joints:
    """PSM, jaw and ECM readings merged by stamp before `Corrector.push_joints`: a stamp is pushed
    when all three arms' readings of it are in, or, for streams whose stamps differ, once three
    newer stamps are waiting (with the newest reading of the roles it lacks)."""

    def __init__(self) -> None:
        self.parts: dict[int, dict[str, Any]] = {}
        self.latest: dict[str, Any] = {}
        self.pushed = -1

    def add(self, role: str, rec: Any, corrector: Any) -> int:
        """Take one reading; returns the stamp of the newest reading pushed (-1: none yet)."""
        self.latest[role] = rec
        self.parts.setdefault(rec.stamp_ns, {})[role] = rec
        for stamp in sorted(self.parts):
            got = self.parts[stamp]
            if len(got) == 3 or len(self.parts) > 3:
                del self.parts[stamp]
                got = {**self.latest, **got}
                if len(got) == 3 and stamp > self.pushed:
                    corrector.push_joints(stamp, got["psm"].position[:6], got["jaw"].position[0], got["ecm"].position[:4])
                    self.pushed = stamp
        return self.pushed


def _pair(pending: dict[str, deque], tolerance_ns: int, ready: deque, summary: Summary) -> None:
    """Pair the oldest left and right images within tolerance; drop an image that can have no partner."""
    L, R = pending["left"], pending["right"]
    while L and R:
        dl = R[0][0] - L[0][0]
        if abs(dl) <= tolerance_ns:
            ready.append((L[0][0], L.popleft()[1:], R.popleft()[1:]))
        elif dl > 0:
            L.popleft()
            summary.skip("left images without a stereo partner")
        else:
            R.popleft()
            summary.skip("right images without a stereo partner")


def _keypoints(files: dict[str, Path], calib_dir: Path, counts: dict[str, int], min_likelihood: float) -> dict:
    from dvrkds.camera import read_ros_stereo
    from dvrkds.stages.features import rectified_keypoints
    from dvrkds.tool import KEYPOINT_NAMES

    calib = read_ros_stereo(calib_dir)
    out = {}
    for side, path in files.items():
        kp, conf = rectified_keypoints(path, calib, side, np.arange(counts[side]), min_likelihood, KEYPOINT_NAMES)
        out[side] = (kp.reshape(len(kp), -1, 2), conf)
    return out


def _suj_base_to_base(root: Path, calib_dir: Path, record: dict, bag: Path) -> np.ndarray | None:
    """With `registration: suj`, the recording's T_ecm_psm from its setup joints (ingest's
    suj.parquet of a workspace trajectory); None for a fixed registration."""
    from dvrkds.errors import InputError
    from dvrkds.registration import read_registration_source
    from dvrkds.stages.suj_table import resolve_registration

    reg = calib_dir / "registration.yaml"
    if not reg.is_file() or read_registration_source(reg) != "suj":
        return None
    ingest_dir = root / "data/interim/ingest" / record.get("trajectory", "")
    if not record or not ingest_dir.is_dir():
        raise InputError(f"{reg}: says registration: suj, and {bag}'s setup joints are read by ingest: add the bag "
                         f"(dvrkds add), run `dvrkds run ingest`, then correct the trajectory by its name")
    return resolve_registration(reg, ingest_dir).T_ecm_psm


def _applied_lag(root: Path, record: dict) -> float:
    """The video lag sync applied to a workspace trajectory (its qc.json), 0 for a bare bag or before sync ran."""
    import json

    qc = root / "data/interim/sync" / str(record.get("trajectory", "")) / "qc.json"
    if not record or not qc.is_file():
        return 0.0
    return float(json.loads(qc.read_text()).get("video_lag_ms") or 0.0)


@app.command()
def correct(
    recording: str = typer.Argument(..., help="A bag (any format `dvrkds add` takes) or a trajectory of the workspace."),
    model: Path = typer.Option(Path("data/models/finetuned"), "--model", help="A model folder (data/models/<method>/)."),
    out: Path = typer.Option(..., "--out", help="The corrected bag folder to write (mcap)."),
    calibration: Optional[str] = typer.Option(None, "--calibration", help="The calibration set calib/<SET>/ (default: the trajectory's, or the only one)."),
    arm: Optional[str] = typer.Option(None, "--arm", help="The PSM (default: the trajectory's, or PSM1)."),
    lag_ms: Optional[float] = typer.Option(None, "--lag-ms", help="Read the joints this long before each image stamp "
                                                                  "(default: a workspace trajectory's applied video lag, else 0)."),
    keypoints_left: Optional[Path] = typer.Option(None, "--keypoints-left", help="DeepLabCut file of the left camera."),
    keypoints_right: Optional[Path] = typer.Option(None, "--keypoints-right", help="DeepLabCut file of the right camera."),
    with_inputs: bool = typer.Option(False, "--with-inputs", help="Copy the input messages into OUT too (ROS 2 recordings)."),
    workspace: Optional[Path] = typer.Option(None, "--workspace", "-w", help="Workspace folder (default: found from here)."),
) -> None:
    """Corrected poses of a recording, frame by frame, as a ROS 2 bag; a one-line summary."""
    from dvrkds.bags import open_bag
    from dvrkds.correction.corrector import Corrector
    from dvrkds.dataset.add import ingest_topics
    from dvrkds.dataset.manifest import MANIFEST, RAW_DIR, bag_path, read_manifest
    from dvrkds.engine.workspace import find_workspace
    from dvrkds.errors import InputError
    from dvrkds.files import load_yaml
    from dvrkds.params import Section
    from dvrkds.stages import features

    root = find_workspace(explicit=workspace)
    record: dict = {}
    bag = Path(recording)
    if not bag.exists():
        records = {r["trajectory"]: r for r in read_manifest(root / MANIFEST)} if (root / MANIFEST).is_file() else {}
        if recording not in records:
            raise InputError(f"{recording}: neither a bag nor a trajectory of {root / MANIFEST}")
        record = records[recording]
        bag = bag_path(record, root / RAW_DIR)
    arm = arm or record.get("arm") or "PSM1"
    calib_name = calibration or record.get("calibration")
    if calib_name is None:
        sets = sorted(p.name for p in (root / "calib").glob("*/") if p.is_dir()) if (root / "calib").is_dir() else []
        if len(sets) != 1:
            raise InputError(f"{bag}: give --calibration (calib/ holds {', '.join(sets) or 'no set'})")
        calib_name = sets[0]
    if lag_ms is None:
        lag_ms = _applied_lag(root, record)
    calib_dir = root / "calib" / calib_name
    if not calib_dir.is_dir():
        raise InputError(f"calib/{calib_name}: no such calibration set; give --calibration with one of calib/")
    model_dir = model if model.is_absolute() else root / model
    kw = dict(lag_ms=lag_ms, T_ecm_psm=_suj_base_to_base(root, calib_dir, record, bag))
    feat = None
    if (root / "params.yaml").is_file():
        feat = features.Settings.from_params(Section(load_yaml(root / "params.yaml"), ""))
        # the rectified images as the rectify stage stored them: the offline path's inputs, the model's training inputs
        corrector = Corrector.from_params(model_dir, calib_dir, root / "params.yaml", record.get("trajectory", ""),
                                          as_stored=True, **kw)
    else:
        corrector = Corrector(model_dir, calib_dir, **kw)
    files = {s: p for s, p in (("left", keypoints_left), ("right", keypoints_right)) if p is not None}
    if not files and record.get("keypoints"):
        files = features.keypoint_files(record, root / RAW_DIR, record["trajectory"])
    if files and set(files) != {"left", "right"}:
        raise InputError("give both --keypoints-left and --keypoints-right")
    if corrector.cfg.use_keypoints and not files:
        raise InputError(f"{model / 'config.json'}: the model uses keypoints (use_keypoints); give --keypoints-left and "
                         "--keypoints-right (DeepLabCut files of this recording)")
    topics = ingest_topics(root, arm)
    keypoints = None
    if files and corrector.cfg.use_keypoints:
        with open_bag(bag) as b:
            counts = {s: b.topics[topics.image_topic(s, b.topics)].count for s in ("left", "right")}
        keypoints = _keypoints(files, calib_dir, counts, feat.min_likelihood if feat else 0.6)
    out = out if out.is_absolute() else Path.cwd() / out
    with open_bag(bag) as b:
        left_topic = topics.image_topic("left", b.topics)
        n_left = b.topics[left_topic].count if left_topic else 0
    with typer.progressbar(length=n_left, label="correcting", show_pos=True, file=sys.stderr) as bar:
        summary = correct_bag(bag, corrector, out, arm, topics, keypoints, with_inputs, progress=lambda n: bar.update(1))
    typer.echo(summary.line(out))
