"""`dvrkds simulate`: a small campaign round-trips through rosbags, pandas and pyarrow, and its
errors are the designed ones while the tracker agrees with the truth."""

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from dvrkds.camera import read_ros_stereo
from dvrkds.labels import observed_pose
from dvrkds.registration import Registration, TrackerCalibration
from dvrkds.sim.campaign import CampaignConfig, plan, simulate_campaign
from dvrkds.sim.rig import make_rig
from dvrkds.sim.sampler import InjectedError, SyntheticSampler
from dvrkds.tool import KEYPOINT_NAMES

TS = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("campaign")
    cfg = CampaignConfig(trajectories=1, duration=2.0, novel=1, seed=3, jobs=2)
    simulate_campaign(root / "raw", root / "calib", cfg)
    return root


def _messages(bag: Path, topic: str):
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        assert conns, f"{topic} missing from {bag}"
        for conn, t, raw in reader.messages(connections=conns):
            yield t, TS.deserialize_cdr(raw, conn.msgtype)


def test_manifest_and_calibration_sets(campaign):
    manifest = yaml.safe_load((campaign / "raw" / "manifest.yaml").read_text())["trajectories"]
    assert [r["trajectory"] for r in manifest] == [s.trajectory for s in plan(CampaignConfig(trajectories=1, duration=2.0, novel=1, seed=3))]
    assert {r["scenario"] for r in manifest} == {"plain", "tissue", "pegboard", "grasping", "ring_transfer"}
    assert [r["configuration"] for r in manifest].count("novel") == 1
    for name in ("seen", "novel"):
        stereo = read_ros_stereo(campaign / "calib" / name)
        assert stereo.size == (640, 480)
        assert 850 < stereo.focal_length < 920 and 0.0050 < stereo.baseline < 0.0060
        Registration.read(campaign / "calib" / name / "registration.yaml")
        TrackerCalibration.read(campaign / "calib" / name / "tracker.yaml")
    seen, novel = (read_ros_stereo(campaign / "calib" / n) for n in ("seen", "novel"))
    assert not np.allclose(seen.left.K, novel.left.K)  # the novel camera was recalibrated


EXPECTED = {
    "/PSM1/measured_js": ("sensor_msgs/msg/JointState", 100.0),
    "/PSM1/setpoint_js": ("sensor_msgs/msg/JointState", 100.0),
    "/PSM1/jaw/measured_js": ("sensor_msgs/msg/JointState", 100.0),
    "/ECM/measured_js": ("sensor_msgs/msg/JointState", 100.0),
    "/jhu_daVinci/left/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", 30.0),
    "/jhu_daVinci/right/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", 30.0),
    "/jhu_daVinci/left/camera_info": ("sensor_msgs/msg/CameraInfo", 30.0),
    "/micron/ecm_tip/measured_cp_valid": ("std_msgs/msg/Bool", 50.0),
    "/micron/jaw_1/measured_cp_valid": ("std_msgs/msg/Bool", 50.0),
    "/micron/jaw_2/measured_cp": ("geometry_msgs/msg/PoseStamped", None),
}


def test_every_bag_opens_with_rosbags_with_its_topics_types_and_rates(campaign):
    manifest = yaml.safe_load((campaign / "raw" / "manifest.yaml").read_text())["trajectories"]
    for rec in manifest:
        with Reader(campaign / "raw" / rec["bag"]) as reader:
            topics = {c.topic: c for c in reader.connections}
            for topic, (msgtype, rate) in EXPECTED.items():
                assert topics[topic].msgtype == msgtype
                if rate:
                    count = topics[topic].msgcount
                    assert abs(count / rec["duration_s"] - rate) / rate < 0.06, (topic, count)
            # receive times are not header stamps: a latency, small and positive
            for t, msg in list(_messages(campaign / "raw" / rec["bag"], "/PSM1/measured_js"))[:20]:
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                assert 0 < t - stamp < 5_000_000
                assert list(msg.name) == ["yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw"]


def test_images_decode_and_stereo_stamps_differ_slightly(campaign):
    bag = campaign / "raw" / "plain_000" / "bag"
    left = list(_messages(bag, "/jhu_daVinci/left/image_raw/compressed"))
    right = list(_messages(bag, "/jhu_daVinci/right/image_raw/compressed"))
    img = cv2.imdecode(left[10][1].data, cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3) and img.std() > 10
    ls = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in left}
    rs = sorted(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in right)
    diffs = [min(abs(r - s) for s in ls) for r in rs]
    assert 0 < np.median(diffs) < 1_000_000  # not exactly simultaneous, well within a frame


def test_raw_images_in_mcap(tmp_path):
    cfg = CampaignConfig(trajectories=1, duration=1.2, scenarios=("tissue",), novel=0, storage="mcap", compressed=False, seed=5)
    simulate_campaign(tmp_path / "raw", tmp_path / "calib", cfg)
    bag = tmp_path / "raw" / "tissue_000" / "bag"
    assert any(p.suffix == ".mcap" for p in bag.iterdir())
    from dvrkds.bags.mcap_crc import verify_crcs

    assert all(verify_crcs(p) for p in bag.glob("*.mcap"))  # chunk and data-section CRCs written, and they hold
    (_, msg), *_ = list(_messages(bag, "/jhu_daVinci/right/image_raw"))
    assert (msg.encoding, msg.height, msg.width, msg.step) == ("bgr8", 480, 640, 640 * 3)
    img = np.asarray(msg.data).reshape(480, 640, 3)
    assert img.std() > 10


def test_dlc_files_parse_with_the_three_row_header(campaign):
    truth = pq.read_table(campaign / "raw" / "pegboard_000" / "truth.parquet").to_pandas()
    for side in ("left", "right"):
        df = pd.read_csv(campaign / "raw" / "pegboard_000" / f"keypoints_{side}.csv", header=[0, 1, 2], index_col=0)
        assert list(df.columns.names) == ["scorer", "bodyparts", "coords"]
        assert tuple(df.columns.get_level_values("bodyparts").unique()) == KEYPOINT_NAMES
        assert len(df) == int((truth[f"{side}_frame_index"] >= 0).sum())
        like = df.xs("likelihood", axis=1, level="coords").to_numpy()
        assert like.min() >= 0 and like.max() <= 1 and (like < 0.5).mean() < 0.1


def test_truth_files_load(campaign):
    t = pq.read_table(campaign / "raw" / "grasping_000" / "truth.parquet")
    for col in ("stamp_ns", "psm_q_true", "jaw_true", "ecm_q_true", "T_cam_eef_true", "keypoints_left_true",
                "keypoints_right_true", "lines_left_true", "lines_right_true", "mask_left_true", "mask_right_true"):
        assert col in t.column_names
    assert t.num_rows == 59 or t.num_rows == 60
    assert t.schema.field("T_cam_eef_true").type.list_size == 16
    mask = cv2.imdecode(np.frombuffer(t["mask_left_true"][5].as_py(), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert mask.shape == (480, 640) and 0.01 < (mask > 0).mean() < 0.5
    stamps = t["stamp_ns"].to_numpy()
    assert np.all(np.diff(stamps) > 30e6) and np.all(np.diff(stamps) < 37e6)


def _png_row_filters(png: bytes) -> set[int]:
    """The row filter types of an 8-bit single-channel PNG (its first byte of each scanline)."""
    import struct
    import zlib

    pos, idat, width = 8, b"", 0
    while pos < len(png):
        length, kind = struct.unpack(">I4s", png[pos:pos + 8])
        body = png[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            width, _, depth, color = struct.unpack(">IIBB", body[:10])
            assert (depth, color) == (8, 0), "expected an 8-bit greyscale PNG"
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    rows = zlib.decompress(idat)
    return set(rows[:: width + 1])


def test_truth_masks_are_png_without_row_filters(campaign):
    # the row filters cost 4x the encoding time of a flat mask and gain nothing (bench/simulate.py)
    t = pq.read_table(campaign / "raw" / "grasping_000" / "truth.parquet", columns=["mask_left_true", "mask_right_true"])
    for col in ("mask_left_true", "mask_right_true"):
        for png in t[col].to_pylist()[::10]:
            assert _png_row_filters(png) == {0}


def _tracker(bag: Path, tool: str):
    rows = []
    for _, m in _messages(bag, f"/micron/{tool}/measured_cp"):
        p, q = m.pose.position, m.pose.orientation
        T = np.eye(4)
        from scipy.spatial.transform import Rotation

        T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        T[:3, 3] = [p.x, p.y, p.z]
        rows.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, T))
    return rows


def test_observation_carries_the_designed_error_and_the_tracker_agrees_with_truth(campaign):
    calib = campaign / "calib" / "seen"
    registration = Registration.read(calib / "registration.yaml")
    tracker = TrackerCalibration.read(calib / "tracker.yaml")
    errors, tracker_pos, tracker_jaw = [], [], []
    for name in ("plain_000", "tissue_000", "pegboard_000"):
        truth = pq.read_table(campaign / "raw" / name / "truth.parquet").to_pandas()
        T_true = np.stack(truth["T_cam_eef_true"]).reshape(-1, 4, 4)
        T_obs, _ = observed_pose(np.stack(truth["psm_q_measured"]), truth["jaw_measured"].to_numpy(),
                                 np.stack(truth["ecm_q_measured"]), registration)
        errors.append((T_obs[:, :3, 3] - T_true[:, :3, 3]) * 1000)
        # tracker -> camera frame through the written calibration, at the tracker's own stamps
        bag = campaign / "raw" / name / "bag"
        ecm = dict(_tracker(bag, "ecm_tip"))
        jaws = [dict(_tracker(bag, j)) for j in ("jaw_1", "jaw_2")]
        common = sorted(set(ecm) & set(jaws[0]) & set(jaws[1]))
        assert len(common) > 40
        stamps = truth["stamp_ns"].to_numpy()
        for s in common:
            if s < stamps[0] or s > stamps[-1]:
                continue
            T_cam_tracker = np.linalg.inv(ecm[s] @ tracker.T_marker_cam)
            J = [T_cam_tracker @ jaws[k][s] @ tracker.T_marker_jaw[f"jaw_{k + 1}"] for k in range(2)]
            # truth interpolated linearly to the tracker stamp (positions) / nearest (jaw)
            i = np.searchsorted(stamps, s)
            w = (s - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
            p_true = (1 - w) * T_true[i - 1, :3, 3] + w * T_true[i, :3, 3]
            tracker_pos.append((0.5 * (J[0][:3, 3] + J[1][:3, 3]) - p_true) * 1000)
            jaw_meas = math.acos(np.clip(J[0][:3, 1] @ J[1][:3, 1], -1, 1))
            jaw_true = (1 - w) * truth["jaw_true"].iloc[i - 1] + w * truth["jaw_true"].iloc[i]
            tracker_jaw.append(math.degrees(jaw_meas - jaw_true))
    rms = np.sqrt((np.concatenate(errors) ** 2).mean(0))
    # designed: about 2 mm in x and 11-12 mm in y and z (sim.rig.registration_error, from the paper's Table I)
    assert rms[0] < 6 and 5 < rms[1] < 20 and 5 < rms[2] < 20, rms
    tracker_rms = np.sqrt((np.array(tracker_pos) ** 2).sum(1).mean())
    assert tracker_rms < 1.0, tracker_rms  # the tracker's noise carried through its lever arms
    assert np.sqrt(np.mean(np.square(tracker_jaw))) < 1.0


def test_campaign_is_deterministic_for_a_seed(tmp_path):
    cfg = CampaignConfig(trajectories=1, duration=1.0, scenarios=("plain",), novel=0, seed=11)
    for k in ("a", "b"):
        simulate_campaign(tmp_path / k, tmp_path / f"calib_{k}", cfg)
    ta = pq.read_table(tmp_path / "a" / "plain_000" / "truth.parquet").drop(["mask_left_true", "mask_right_true"])
    tb = pq.read_table(tmp_path / "b" / "plain_000" / "truth.parquet").drop(["mask_left_true", "mask_right_true"])
    assert ta.equals(tb)
    assert (tmp_path / "calib_a" / "seen" / "left.yaml").read_text() == (tmp_path / "calib_b" / "seen" / "left.yaml").read_text()


def test_cli_rejects_an_unknown_scenario(tmp_path):
    r = subprocess.run([sys.executable, "-c", "from dvrkds.cli import main; main()", "simulate", str(tmp_path / "raw"),
                        "--scenarios", "moon", "--calib-out", str(tmp_path / "calib")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == ("error: unknown scenario 'moon'; choose from plain, tissue, pegboard, grasping, "
                                                 "ring_transfer, or hard (hard_tissue, white_drape, two_tools, close_up)")
    assert not (tmp_path / "raw").exists()


def test_synthetic_sampler_batches():
    scene = make_rig("seen", 0).scene()
    error = InjectedError()
    sampler = SyntheticSampler(scene, 160, 120, error=error, keypoint_noise_px=0.0, seed=1)
    b = sampler.sample(8)
    assert b.masks.shape == (8, 2, 120, 160) and b.keypoints.shape == (8, 2, 6, 2) and b.lines.shape == (8, 2, 2, 2)
    d = (b.theta_obs - b.theta_true).abs()
    assert bool((d[:, 0:3] <= torch.tensor(error.translation_m) + 1e-6).all())
    assert bool((d[:, 3:6] <= error.rotation_rad + 1e-6).all())
    assert float(d[:, 0:3].mean()) > 1e-3  # errors were injected
    from dvrkds.render import render_theta

    r = render_theta(b.theta_true, sampler.camera, sigma=0.3)
    soft = r.silhouettes > 0.5
    hard = b.masks > 0.5
    iou = (soft & hard).sum() / (soft | hard).sum()
    assert float(iou) > 0.95
    full = render_theta(b.theta_true, sampler.feature_camera, silhouettes=False)
    assert sampler.feature_camera.width == 640  # keypoints and lines stay at full resolution
    assert torch.allclose(full.keypoints, b.keypoints, atol=1e-3)
    assert torch.allclose(full.lines, b.lines, atol=1e-3)
    again = SyntheticSampler(scene, 160, 120, error=error, keypoint_noise_px=0.0, seed=1).sample(8)
    assert torch.equal(again.theta_obs, b.theta_obs)


@pytest.mark.parametrize("scenario", ["pegboard", "ring_transfer"])
def test_the_scene_behind_the_instrument_is_reused_only_while_its_poses_hold(scenario, tmp_path, monkeypatch):
    """While the endoscope (and, for carried rings, the wrist) holds still, the imager reuses the
    last frame's board and occluders: the images are byte for byte those rendered afresh. (Seed 1:
    a trajectory whose ring transfer pauses both arms; seeds 2-5 do not in 3 s.)"""
    import hashlib

    from dvrkds.sim import imaging
    from dvrkds.sim.recorder import RecordingSpec, record_trajectory

    render = imaging.StereoImager.render
    digests, reused = {}, {}
    for reuse in (False, True):
        frames, imagers = [], set()

        def recorded(self, *args, **kwargs):
            out = render(self, *args, **kwargs)
            imagers.add(self)
            frames.append(hashlib.sha1(out.raw.tobytes() + out.mask.tobytes()).hexdigest())
            return out

        monkeypatch.setattr(imaging.StereoImager, "render", recorded)
        monkeypatch.setattr(imaging.StereoImager, "reuse_background", reuse)
        record_trajectory(RecordingSpec("t", scenario, "seen", "seen", 3.0, 1), make_rig("seen", 1), tmp_path / str(reuse))
        digests[reuse], reused[reuse] = frames, sum(i.reused for i in imagers)
    assert reused[False] == 0 and 0 < reused[True] < len(digests[True])
    assert len(digests[True]) == len(digests[False]) > 100
    assert digests[True] == digests[False]
