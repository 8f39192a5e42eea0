"""Recording one simulated trajectory as a real dVRK + MicronTracker rig records it.

Writes into OUT/<trajectory>/ (atomically: a hidden temporary folder renamed at the end):
  bag/                 ROS 2 bag (sqlite3 or mcap) with joint states, stereo images, camera_info
                       and tracker poses (none when RecordingSpec.tracker is false: a rig without
                       a tracker), with realistic header stamps and receive times
  keypoints_left.csv   DeepLabCut-format keypoints in the raw (unrectified) images
  keypoints_right.csv
  truth.parquet        hidden ground truth per rendered stereo frame (docs/data.md)
"""

from __future__ import annotations

import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from rosbags.rosbag2 import StoragePlugin, Writer

from dvrkds.bags.mcap_crc import rewrite_with_crcs
from dvrkds.geometry import so3_exp
from dvrkds.kinematics.arms import ecm_fk
from dvrkds.labels.observation import observed_pose
from dvrkds.sim import messages as M
from dvrkds.sim.errors import JointErrorModel
from dvrkds.sim.hard import Appearance, close_up_start, frame_inputs, hard_layout, hard_rng, profile
from dvrkds.sim.imaging import FrameExtras, StereoImager
from dvrkds.sim.rig import Rig, registration_error
from dvrkds.sim.scenarios import make_layout
from dvrkds.sim.tracker import TrackerNoise, noisy_poses, visibility
from dvrkds.sim.trajectory import generate_trajectory
from dvrkds.tool import KEYPOINT_NAMES, capsule_endpoints, keypoints_3d, shaft_lines
from dvrkds.vision.segmentation import PNG_MASK

PSM_JOINTS = ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")
ECM_JOINTS = ("yaw", "pitch", "insertion", "roll")
RIG = "jhu_daVinci"
DLC_SCORER = "DLC_resnet50_dvrkLNDshuffle1_100000"
JS_RATE, CAMERA_RATE, TRACKER_RATE = 100.0, 30.0, 50.0
SUJ_RATE = 10.0
#: the ECM's base (RCM) frame in the patient cart's frame: any fixed pose (only the PSM's base relative to it
#: matters); about 1 m up, tilted 45 deg down towards the patient
T_CART_ECM = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.7071067811865476, -0.7071067811865476, 0.6],
                       [0.0, 0.7071067811865476, 0.7071067811865476, 1.0], [0.0, 0.0, 0.0, 1.0]])


def suj_base_to_base(rig: Rig, seed: int) -> np.ndarray:
    """(4, 4) the base-to-base transform the rig's setup joints report for a recording of `seed`: the
    truth moved by an error of the fixed registration's size (sim.rig.registration_error), drawn from a
    stream of its own so that recordings without SUJ topics draw what they always did."""
    rng = np.random.default_rng([seed, 0x5A1])
    return registration_error(rig.T_ecm_psm_true, rig.ecm_q0, rig.T_tip_cam_nominal, rng, scale=1.0 if rig.name == "seen" else 1.25)


def _suj_messages(spec: RecordingSpec, rig: Rig, start_ns: int, ecm_measured) -> list[tuple[int, str, bytes]]:
    """(receive ns, topic, payload) of the SUJ topics at SUJ_RATE: the ECM's base in the cart frame
    (measured_cp = local/measured_cp for the reference arm), the PSM's (local/measured_cp) and the PSM's in
    the ECM tip frame (measured_cp), with 0.02 mm / 0.005 deg of pot noise. The header stamp is the
    instant the pots were read (the recording's start: the SUJ do not move), as the dVRK stamps them."""
    rng = np.random.default_rng([spec.seed, 0x5A2])
    t = np.arange(0.0, spec.duration, 1.0 / SUJ_RATE) + 0.002
    T_ecm_psm = suj_base_to_base(rig, spec.seed)
    tip = ecm_fk(torch.as_tensor(ecm_measured(t), dtype=torch.float64)).numpy()

    def jitter() -> np.ndarray:
        J = np.eye(4)
        J[:3, :3] = so3_exp(np.radians(0.005) * rng.standard_normal((1, 3)))[0]
        J[:3, 3] = 2e-5 * rng.standard_normal(3)
        return J

    out = []
    for i, ti in enumerate(t):
        r = start_ns + int(round(ti * 1e9)) + int(rng.integers(200_000, 900_000))
        T_ecm, T_psm = T_CART_ECM @ jitter(), T_CART_ECM @ T_ecm_psm @ jitter()
        for k, (topic, T, parent, child) in enumerate((
                ("/SUJ/ECM/measured_cp", T_ecm, "Cart", "ECM_base"), ("/SUJ/ECM/local/measured_cp", T_ecm, "Cart", "ECM_base"),
                ("/SUJ/PSM1/measured_cp", np.linalg.inv(T_ecm @ tip[i]) @ T_psm, "ECM", "PSM1_base"),
                ("/SUJ/PSM1/local/measured_cp", T_psm, "Cart", "PSM1_base"))):
            out.append((r + 100 * k, topic, M.serialize(M.transform_stamped(start_ns, T, parent, child), M.TRANSFORM_STAMPED)))
    return out


@dataclass
class RecordingSpec:
    trajectory: str
    scenario: str
    configuration: str  # seen | novel
    calib_set: str
    duration: float
    seed: int
    storage: str = "sqlite3"
    compressed: bool = True
    jpeg_quality: int = 92
    tracker: bool = True  # False: no /micron/* topics (the random draws are the same, so is the rest of the bag)
    video_lag_ms: float = 0.0  # the video pipeline's lag: image header stamps = the instant shown + this (joints' clock)
    appearance: Appearance | None = None  # the hard options (sim.hard); None: the scenario's own (none for the five)
    suj: bool = False  # True: the setup joints' /SUJ/{ECM,PSM1}/measured_cp and local/measured_cp (own random stream)


@dataclass
class RecordingSummary:
    trajectory: str
    frames: int
    left_images: int
    right_images: int
    messages: int
    hand_eye_rms_mm: tuple[float, float, float]
    rotation_rms_deg: float
    wall_s: float
    files: dict[str, str] = field(default_factory=dict)


def _stamp(start_ns: int, t: np.ndarray) -> np.ndarray:
    return start_ns + np.round(np.asarray(t) * 1e9).astype(np.int64)


def _fixed_list(values: np.ndarray, dtype=pa.float64()) -> pa.FixedSizeListArray:
    values = np.ascontiguousarray(values.reshape(len(values), -1))
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), type=dtype), values.shape[1])


def _dlc_frame(points: np.ndarray, likelihood: np.ndarray) -> pd.DataFrame:
    """(N, K, 2) pixels, (N, K) likelihoods -> DeepLabCut's three-header-row frame."""
    cols = pd.MultiIndex.from_product([[DLC_SCORER], list(KEYPOINT_NAMES), ["x", "y", "likelihood"]],
                                      names=["scorer", "bodyparts", "coords"])
    data = np.concatenate((points, likelihood[..., None]), axis=-1).reshape(len(points), -1)
    return pd.DataFrame(data, columns=cols)


def _dlc_detections(raw_px: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """True raw-image keypoints (N, K, 2) -> DeepLabCut-like detections and likelihoods: 1-3 px noise
    per body part, about 2 % outliers with low likelihood."""
    n, k = raw_px.shape[:2]
    sigma = rng.uniform(1.0, 3.0, k)
    det = raw_px + rng.normal(0.0, 1.0, (n, k, 2)) * sigma[None, :, None]
    like = rng.uniform(0.9, 1.0, (n, k))
    outlier = rng.uniform(size=(n, k)) < 0.02
    angle = rng.uniform(0, 2 * math.pi, (n, k))
    dist = rng.uniform(20, 80, (n, k))
    det[outlier] += np.stack((np.cos(angle), np.sin(angle)), -1)[outlier] * dist[outlier, None]
    like[outlier] = rng.uniform(0.01, 0.4, outlier.sum())
    return det, like


#: The truth masks' PNG encoding: the segment stage's (no row filter: a quarter of the default's time on
#: a flat mask, the same pixels; bench/simulate.py --png-filter compares them).
TRUTH_MASK_PNG = PNG_MASK

# Frame rendering runs in forked worker processes when jobs > 1; they read this state.
_FRAME_STATE: dict = {}


def _render_frame(i: int) -> tuple[int, list[bytes | None], list[bytes], int]:
    """Render, encode and return frame i: ([left, right] image payloads, [left, right] truth PNGs,
    the second instrument's pixels in view in either image)."""
    st = _FRAME_STATE
    if st.get("imager") is None:
        cv2.setNumThreads(1)
        st["imager"] = StereoImager(st["layout"], st["calibration"], np.random.default_rng(st["seed"]), look=st.get("hard"))
    rng = np.random.default_rng([st["seed"], i])
    ex = st.get("extras") or {}
    extras = None if not ex else FrameExtras(*(None if ex.get(k) is None else ex[k][i] for k in ("second", "motion")))
    images, masks, second_px = [], [], 0
    for side in ("left", "right"):
        frame = st["imager"].render(st["capsules"][i], st["T_cam_world"][i], st["T_cam_yaw"][i], side, rng, extras)
        second_px = max(second_px, frame.second_tool_px)
        masks.append(cv2.imencode(".png", frame.mask, TRUTH_MASK_PNG)[1].tobytes())
        if not st["recorded"][side][i]:
            images.append(None)
        elif st["compressed"]:
            images.append(cv2.imencode(".jpg", frame.raw, [cv2.IMWRITE_JPEG_QUALITY, st["quality"]])[1].tobytes())
        else:
            images.append(frame.raw.tobytes())
    return i, images, masks, second_px


def _init_frame_worker(state: dict) -> None:
    _FRAME_STATE.clear()
    _FRAME_STATE.update(state)


def _frames_in_order(n: int, jobs: int):
    if jobs <= 1 or n < 16:
        for i in range(n):
            yield _render_frame(i)
        return
    import multiprocessing as mp

    # spawn, not fork: the parent's OpenMP / OpenCV thread pools do not survive a fork safely
    state = {k: v for k, v in _FRAME_STATE.items() if k != "imager"}
    state["imager"] = None
    with mp.get_context("spawn").Pool(jobs, initializer=_init_frame_worker, initargs=(state,)) as pool:
        yield from pool.imap(_render_frame, range(n), chunksize=8)


def record_trajectory(spec: RecordingSpec, rig: Rig, out_dir: Path, progress=None, jobs: int = 1) -> RecordingSummary:
    """Simulate and record one trajectory into out_dir / spec.trajectory (see the module docstring)."""
    t_wall = time.perf_counter()
    final = out_dir / spec.trajectory
    tmp = out_dir / f".{spec.trajectory}.tmp{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        summary = _record(spec, rig, tmp, progress, jobs)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    summary.wall_s = time.perf_counter() - t_wall
    summary.files = {"bag": f"{spec.trajectory}/bag", "truth": f"{spec.trajectory}/truth.parquet",
                     "keypoints_left": f"{spec.trajectory}/keypoints_left.csv",
                     "keypoints_right": f"{spec.trajectory}/keypoints_right.csv"}
    return summary


def _record(spec: RecordingSpec, rig: Rig, folder: Path, progress, jobs: int) -> RecordingSummary:
    rng = np.random.default_rng(spec.seed)
    scene = rig.scene()
    cam = scene.camera
    psm0, jaw0, ecm0 = scene.state()
    wrist_cam = scene.wrist_frames(psm0, jaw0, ecm0)[0, 2].numpy()
    T_world_cam0 = rig.T_world_cam(ecm0.numpy())[0]
    # the hard options draw from a stream of their own: a scenario without them draws what it always did
    base, look = profile(spec.scenario, spec.appearance)
    hrng = hard_rng(spec.seed)
    layout = make_layout(base, rng, (T_world_cam0 @ wrist_cam)[:3, 3])
    layout, hard = hard_layout(layout, look, hrng, (T_world_cam0 @ wrist_cam)[:2, 3]) if look.names() else (layout, None)
    traj = generate_trajectory(scene, spec.duration, rng, rig.psm_q0, close_up_start(scene, rig.ecm_q0, look), rig.jaw0)
    errors = JointErrorModel.sample(rng)
    start_ns = int(1.7e18) + int(rng.integers(0, 10**6)) * 10**9

    def actual(t):
        """True joints at times t: (psm (N,6), jaw (N,), ecm (N,4)) and the commanded state."""
        state, vel = traj.at(t)
        psm, jaw, ecm = state[:, :6].copy(), state[:, 6].copy(), state[:, 7:].copy()
        if layout.grasp_load:
            # closing on the grasped block stops the jaws and loads the shaft, which bends
            load = np.clip((0.15 - jaw) / 0.15, 0.0, 1.0)
            jaw = np.maximum(jaw, 0.12)
            psm[:, 0] += math.radians(0.8) * load
            psm[:, 1] -= math.radians(0.6) * load
        return psm, jaw, ecm, state, vel

    def measured(t):
        _, _, _, state, vel = actual(t)
        psm = state[:, :6] - errors.psm_offset(t, state[:, :6], vel[:, :6])
        jaw = state[:, 6] - errors.jaw_offset(t, state[:, 6])
        ecm = state[:, 7:] - errors.ecm_offset(t, state[:, 7:], vel[:, 7:])
        return psm, jaw, ecm

    # ---- small messages, all serialised up front and sorted by receive time --------------
    small: list[tuple[int, str, bytes]] = []
    js_t = np.arange(0.0, spec.duration, 1.0 / JS_RATE) + rng.normal(0, 1e-4, int(math.ceil(spec.duration * JS_RATE)))[: len(np.arange(0.0, spec.duration, 1.0 / JS_RATE))]
    js_t = np.clip(np.sort(js_t), 0.0, None)
    psm_m, jaw_m, ecm_m = measured(js_t)
    enc = lambda x: x + rng.normal(0, 2e-6, x.shape)  # noqa: E731  (encoder quantisation)
    psm_m, jaw_m, ecm_m = enc(psm_m), enc(jaw_m), enc(ecm_m)
    set_state, _ = traj.at(js_t + 0.01)  # the setpoint leads the measured position
    js_stamp = _stamp(start_ns, js_t)
    js_recv = js_stamp + rng.integers(200_000, 1_500_000, len(js_t))
    for i in range(len(js_t)):
        s, r = int(js_stamp[i]), int(js_recv[i])
        small.append((r, "/PSM1/measured_js", M.serialize(M.joint_state(s, PSM_JOINTS, psm_m[i]), M.JOINT_STATE)))
        small.append((r + 1000, "/PSM1/setpoint_js", M.serialize(M.joint_state(s, PSM_JOINTS, set_state[i, :6]), M.JOINT_STATE)))
        small.append((r + 2000, "/PSM1/jaw/measured_js", M.serialize(M.joint_state(s, ("jaw",), jaw_m[i:i + 1]), M.JOINT_STATE)))
        small.append((r + 3000, "/ECM/measured_js", M.serialize(M.joint_state(s, ECM_JOINTS, ecm_m[i]), M.JOINT_STATE)))
        small.append((r + 4000, "/ECM/setpoint_js", M.serialize(M.joint_state(s, ECM_JOINTS, set_state[i, 7:]), M.JOINT_STATE)))

    # tracker
    noise = TrackerNoise()
    tr_t = 0.003 + np.arange(0.0, spec.duration - 0.003, 1.0 / TRACKER_RATE)
    tr_t = tr_t + rng.normal(0, 3e-4, len(tr_t))
    psm_a, jaw_a, ecm_a, _, _ = actual(tr_t)
    P, J, E = (torch.as_tensor(x, dtype=torch.float64) for x in (psm_a, jaw_a, ecm_a))
    T_world_cam = rig.T_world_cam(ecm_a)
    frames_cam = scene.wrist_frames(P, J, E).numpy()
    T_tracker_world = np.linalg.inv(rig.T_world_tracker)
    T_world_tip = ecm_fk(E).numpy()
    marker_true = {
        "ecm_tip": T_tracker_world @ T_world_tip @ rig.T_tip_marker,
        "jaw_1": T_tracker_world @ T_world_cam @ frames_cam[:, 4] @ rig.T_jaw_marker["jaw_1"],
        "jaw_2": T_tracker_world @ T_world_cam @ frames_cam[:, 5] @ rig.T_jaw_marker["jaw_2"],
    }
    tr_stamp = _stamp(start_ns, tr_t)
    tr_recv = tr_stamp + rng.integers(1_000_000, 4_000_000, len(tr_t))
    for k, (tool, T_true) in enumerate(marker_true.items()):
        T_meas = noisy_poses(T_true, rng, noise)
        valid = visibility(tr_t, rng, noise, rate_scale=1.0 if tool == "ecm_tip" else 2.0)
        if not spec.tracker:
            continue
        for i in range(len(tr_t)):
            r = int(tr_recv[i]) + 100 * k
            small.append((r, f"/micron/{tool}/measured_cp_valid", M.serialize(M.boolean(valid[i]), M.BOOL)))
            if valid[i]:
                small.append((r + 50, f"/micron/{tool}/measured_cp", M.serialize(M.pose_stamped(int(tr_stamp[i]), T_meas[i], "micron"), M.POSE_STAMPED)))

    # ---- camera frames ---------------------------------------------------------------------
    cam_t = 0.005 + np.arange(0.0, spec.duration - 0.005, 1.0 / CAMERA_RATE)
    n = len(cam_t)
    # a lagging video pipeline stamps each image later than the instant it shows (the joints' and tracker's clock)
    left_stamp = _stamp(start_ns, cam_t) + int(round(spec.video_lag_ms * 1e6))
    right_stamp = left_stamp + rng.integers(50_000, 400_000, n)
    recv = left_stamp + rng.integers(8_000_000, 20_000_000, n)
    u = rng.uniform(size=n)
    left_ok = ~((u < 0.003) | ((u >= 0.006) & (u < 0.008)))
    right_ok = ~(((u >= 0.003) & (u < 0.006)) | ((u >= 0.006) & (u < 0.008)))
    psm_a, jaw_a, ecm_a, _, _ = actual(cam_t)
    P, J, E = (torch.as_tensor(x, dtype=torch.float64) for x in (psm_a, jaw_a, ecm_a))
    frames = scene.wrist_frames(P, J, E)
    T_cam_eef = frames[:, 3].numpy()
    kp3 = keypoints_3d(frames)
    from dvrkds.camera.model import project_points

    kp_rect = {s: project_points(kp3, cam, s).numpy() for s in ("left", "right")}
    lines = {s: shaft_lines(frames, cam, s).numpy() for s in ("left", "right")}
    capsules = capsule_endpoints(frames).numpy()
    extras = None if hard is None else frame_inputs(
        look, hrng, scene, T_world_cam0, scene.wrist_frames(psm0, jaw0, ecm0)[0].numpy(), cam_t, ecm_a,
        lambda t: scene.wrist_frames(*(torch.as_tensor(x, dtype=torch.float64) for x in actual(t)[:3])))
    T_cam_world = np.linalg.inv(rig.T_world_cam(ecm_a))
    kp_raw = {s: np.stack([rig.camera_true.project_raw(kp3[i].numpy(), s) for i in range(n)]) for s in ("left", "right")}
    psm_mf, jaw_mf, ecm_mf = measured(cam_t)

    if spec.suj:
        small += _suj_messages(spec, rig, start_ns, lambda t: measured(t)[2])

    # camera_info is the lab's (nominal) calibration, as the camera driver publishes it
    for i in range(n):
        for side, ok, stamp in (("left", left_ok, left_stamp), ("right", right_ok, right_stamp)):
            if ok[i]:
                calib = rig.camera_nominal.camera(side)
                small.append((int(recv[i]) + 10, f"/{RIG}/{side}/camera_info",
                              M.serialize(M.camera_info(int(stamp[i]), calib, f"{RIG}_{side}"), M.CAMERA_INFO)))
    small.sort(key=lambda m: m[0])

    storage = StoragePlugin.MCAP if spec.storage == "mcap" else StoragePlugin.SQLITE3
    image_type = M.COMPRESSED_IMAGE if spec.compressed else M.IMAGE
    image_topic = "image_raw/compressed" if spec.compressed else "image_raw"
    topics = {t for _, t, _ in small}
    types = {t: (M.TRANSFORM_STAMPED if t.startswith("/SUJ/") else M.BOOL if t.endswith("_valid") else M.POSE_STAMPED if "/micron/" in t else M.CAMERA_INFO if t.endswith("camera_info") else M.JOINT_STATE) for t in topics}
    for side in ("left", "right"):
        types[f"/{RIG}/{side}/{image_topic}"] = image_type

    _FRAME_STATE.clear()
    _FRAME_STATE.update(layout=layout, calibration=rig.camera_true, seed=spec.seed, capsules=capsules,
                        T_cam_world=T_cam_world, T_cam_yaw=frames[:, 2].numpy(), compressed=spec.compressed,
                        quality=spec.jpeg_quality, recorded={"left": left_ok, "right": right_ok}, imager=None,
                        hard=hard, extras=extras)
    masks = {"left": [], "right": []}
    second_in_view = np.zeros(n, bool)
    count = 0
    H, W = cam.height, cam.width
    with Writer(folder / "bag", version=9, storage_plugin=storage) as writer:
        conns = {t: writer.add_connection(t, types[t], typestore=M.TYPESTORE) for t in sorted(types)}
        j = 0
        for i, images, pngs, second_px in _frames_in_order(n, jobs):
            second_in_view[i] = second_px > 0
            while j < len(small) and small[j][0] <= recv[i]:
                writer.write(conns[small[j][1]], small[j][0], small[j][2])
                j += 1
                count += 1
            for side, stamp, offset, payload, png in (("left", left_stamp, 0, images[0], pngs[0]), ("right", right_stamp, 5, images[1], pngs[1])):
                masks[side].append(png)
                if payload is None:
                    continue
                if spec.compressed:
                    msg = M.compressed_image(int(stamp[i]), payload, f"{RIG}_{side}")
                else:
                    msg = M.image(int(stamp[i]), np.frombuffer(payload, np.uint8).reshape(H, W, 3), f"{RIG}_{side}")
                writer.write(conns[f"/{RIG}/{side}/{image_topic}"], int(recv[i]) + offset, M.serialize(msg, image_type))
                count += 1
            if progress is not None:
                progress(i + 1, n)
        while j < len(small):
            writer.write(conns[small[j][1]], small[j][0], small[j][2])
            j += 1
            count += 1
    if spec.storage == "mcap":  # rosbags leaves the chunk CRCs 0: a damaged recording would pass unnoticed
        for part in sorted((folder / "bag").glob("*.mcap")):
            rewrite_with_crcs(part)

    _FRAME_STATE.clear()

    # ---- DeepLabCut files, one per camera, rows = that camera's recorded images -------------
    for side, ok in (("left", left_ok), ("right", right_ok)):
        det, like = _dlc_detections(kp_raw[side][ok], rng)
        _dlc_frame(det, like).to_csv(folder / f"keypoints_{side}.csv")

    # ---- hidden truth ---------------------------------------------------------------------------
    idx_left = np.where(left_ok, np.cumsum(left_ok) - 1, -1)
    idx_right = np.where(right_ok, np.cumsum(right_ok) - 1, -1)
    table = pa.table({
        "stamp_ns": pa.array(left_stamp, pa.int64()),
        "right_stamp_ns": pa.array(right_stamp, pa.int64()),
        "left_frame_index": pa.array(idx_left, pa.int32()),
        "right_frame_index": pa.array(idx_right, pa.int32()),
        "psm_q_true": _fixed_list(psm_a),
        "jaw_true": pa.array(jaw_a, pa.float64()),
        "ecm_q_true": _fixed_list(ecm_a),
        "psm_q_measured": _fixed_list(psm_mf),
        "jaw_measured": pa.array(jaw_mf, pa.float64()),
        "ecm_q_measured": _fixed_list(ecm_mf),
        "T_cam_eef_true": _fixed_list(T_cam_eef),
        "keypoints_left_true": _fixed_list(kp_rect["left"]),
        "keypoints_right_true": _fixed_list(kp_rect["right"]),
        "lines_left_true": _fixed_list(lines["left"]),
        "lines_right_true": _fixed_list(lines["right"]),
        "mask_left_true": pa.array(masks["left"], pa.binary()),
        "mask_right_true": pa.array(masks["right"], pa.binary()),
        "second_tool_in_view": pa.array(second_in_view, pa.bool_()),
    })
    table = table.replace_schema_metadata({"scenario": spec.scenario, "configuration": spec.configuration,
                                           "calib_set": spec.calib_set, "trajectory": spec.trajectory,
                                           "video_lag_ms": repr(float(spec.video_lag_ms)),
                                           "appearance": ",".join(look.names())})
    pq.write_table(table, folder / "truth.parquet", compression="zstd")

    # the designed error, as the pipeline will see it (nominal registration, measured joints)
    T_obs, _ = observed_pose(psm_mf, jaw_mf, ecm_mf, rig.registration())
    d = (T_obs[:, :3, 3] - T_cam_eef[:, :3, 3]) * 1000
    R_err = np.einsum("nji,njk->nik", T_obs[:, :3, :3], T_cam_eef[:, :3, :3])
    rot = np.degrees(np.arccos(np.clip((np.trace(R_err, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return RecordingSummary(spec.trajectory, n, int(left_ok.sum()), int(right_ok.sum()), count,
                            tuple(float(x) for x in np.sqrt((d**2).mean(0))), float(np.sqrt((rot**2).mean())), 0.0)
