"""`Corrector`, the live path: fed the rectified images of the pipeline, it gives the evaluate
stage's network prediction (the shared per-frame chain of dvrkds.correction.frame); bad inputs are
one line each. A tiny simulated trajectory (1 s) run through `dvrkds run shards`."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from dvrkds.correction.checkpoint import load_model, save_model
from dvrkds.correction.corrector import Corrector
from dvrkds.correction.data import load_frames
from dvrkds.correction.model import CorrectionNet, ModelConfig
from dvrkds.errors import InputError
from dvrkds.evaluation.report import network
from dvrkds.labels.observation import T_cam_psm_rcm
from dvrkds.registration import Registration
from test_labels_common import shards_workspace

TRAJ = "plain_000"


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _model(folder: Path, **variant) -> Path:
    """A tiny model whose output depends on its inputs (the zero-initialised head made non-zero)."""
    torch.manual_seed(0)
    model = CorrectionNet(ModelConfig(image_width=48, image_height=36, depth=1, dim=32, mlp_hidden=32, fusion_hidden=32,
                                      dropout=0.0, **variant))
    with torch.no_grad():
        torch.nn.init.normal_(model.fusion[-1].weight, std=0.5)
        model.fusion[-1].bias.uniform_(-0.3, 0.3)
    return save_model(model.eval(), folder)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("corrector") / "ws"
    shutil.copytree(shards_workspace(), ws, symlinks=True)  # the shared small pipeline run, copied
    _model(ws / "data/models/tiny")
    _model(ws / "data/models/tiny_no_kp", use_keypoints=False)
    return ws


def _replay(ws: Path, corrector: Corrector, frames) -> dict[int, object]:
    """Every joint reading of the recording pushed, then each rectified pair of the pipeline (the
    rectify stage's JPEGs, decoded) stepped with the shards' keypoints: {stamp_ns: CorrectedPose}."""
    inter = ws / "data/interim"
    joints = pq.read_table(inter / "ingest" / TRAJ / "joints.parquet").to_pandas()
    by_role = {r: joints[joints.role == r] for r in ("psm", "jaw", "ecm")}
    for i in range(len(by_role["psm"])):
        corrector.push_joints(int(by_role["psm"].stamp_ns.iloc[i]), by_role["psm"].position.iloc[i],
                              by_role["jaw"].position.iloc[i][0], by_role["ecm"].position.iloc[i])
    sync = pq.read_table(inter / "sync" / TRAJ / "frames.parquet").to_pandas()
    stamp_of = dict(zip(sync.pair_index, sync.stamp_ns))
    row_of = {int(s): i for i, s in enumerate(frames.stamp_ns)}
    images = pq.read_table(inter / "rectify" / TRAJ / "images.parquet")
    out = {}
    for p, a, b in zip(images["pair_index"].to_pylist(), images["image_left"].to_pylist(), images["image_right"].to_pylist()):
        stamp = int(stamp_of[p])
        if stamp not in row_of:
            continue
        k = row_of[stamp]
        dec = [cv2.imdecode(np.frombuffer(x, np.uint8), cv2.IMREAD_COLOR) for x in (a, b)]
        out[stamp] = corrector.step_rectified(dec[0], dec[1], stamp, (frames.keypoints[k], frames.keypoint_conf[k]))
    return out


@pytest.fixture(scope="module")
def evaluated(workspace):
    """(FrameSet of the shards, the evaluate stage's network prediction of the tiny model)."""
    model = load_model(workspace / "data/models/tiny")
    frames = load_frames(workspace / "data/shards", None, model.cfg.image_width, model.cfg.image_height)
    return frames, network(model, frames)


def _as_the_pipeline(ws: Path, folder: Path, **kw) -> Corrector:
    """A Corrector with the workspace's segment and features settings, as `dvrkds correct` makes it."""
    return Corrector.from_params(folder, ws / "calib/seen", ws / "params.yaml", TRAJ, **kw)


@pytest.mark.parametrize("parallel", [True, False])
def test_corrector_equals_the_evaluate_stages_prediction(workspace, evaluated, parallel):
    ws = workspace
    folder = ws / "data/models/tiny"
    frames, offline = evaluated
    with _as_the_pipeline(ws, folder, parallel=parallel) as corrector:
        online = _replay(ws, corrector, frames)
    assert len(online) == len(frames) >= 15
    moved = 0.0
    for k, stamp in enumerate(frames.stamp_ns):
        pose = online[int(stamp)]
        np.testing.assert_allclose(pose.theta_obs, frames.theta_obs[k], atol=1e-6)
        np.testing.assert_allclose(pose.T_cam_eef[:3, 3], offline.T[k, :3, 3], atol=1e-5)
        np.testing.assert_allclose(pose.T_cam_eef[:3, :3], offline.T[k, :3, :3], atol=1e-4)
        moved = max(moved, float(np.abs(pose.T_cam_eef[:3, 3] - frames.T_obs[k, :3, 3]).max()))
    assert moved > 1e-4  # the network did correct: the comparison is not of two observations


def test_local_measured_cp_is_the_pose_in_the_rcm_base(workspace):
    """local/measured_cp composed with the camera's view of the RCM base gives back measured_cp."""
    ws = workspace
    c = Corrector(ws / "data/models/tiny_no_kp", ws / "calib/seen")
    rng = np.random.default_rng(0)
    psm, ecm = np.array([0.02, -0.003, 0.118, 0.8, 0.35, 0.1]), np.array([0.01, 0.02, 0.05, 0.0])
    c.push_joints(0, psm, 0.3, ecm)
    c.push_joints(10_000_000, psm + 1e-3, 0.3, ecm)
    img = rng.integers(0, 255, (c.calib.height, c.calib.width, 3), np.uint8)
    pose = c.step(cv2.imencode(".jpg", img)[1].tobytes(), img, 5_000_000)
    T_cam_rcm = T_cam_psm_rcm(torch.as_tensor(ecm[None] + 0.0), Registration.read(ws / "calib/seen/registration.yaml"))[0]
    np.testing.assert_allclose(T_cam_rcm.numpy() @ pose.T_rcm_eef, pose.T_cam_eef, atol=1e-9)
    assert not np.allclose(pose.T_rcm_eef, pose.T_cam_eef)
    assert c.step(img, img, 1_000_000_000) is None  # joints a second stale: no pose


def test_bad_inputs_are_one_line_each(workspace, tmp_path):
    ws = workspace
    with pytest.raises(InputError, match=r"registration\.yaml: missing") as e:
        empty = tmp_path / "calib/none"
        empty.mkdir(parents=True)
        for f in ("left.yaml", "right.yaml"):
            (empty / f).write_text((ws / "calib/seen" / f).read_text())
        Corrector(ws / "data/models/tiny", empty)
    assert "\n" not in str(e.value)
    c = Corrector(ws / "data/models/tiny", ws / "calib/seen")
    c.push_joints(0, np.zeros(6), 0.0, np.zeros(4))
    small = np.zeros((c.calib.height // 2, c.calib.width // 2, 3), np.uint8)
    with pytest.raises(InputError, match=r"left image is .* left\.yaml says") as e:
        c.step(small, small, 0)
    assert "\n" not in str(e.value)
    full_size = np.zeros((c.calib.height, c.calib.width, 3), np.uint8)
    with pytest.raises(InputError, match=r"right image is .* right\.yaml says"):
        c.step_rectified(full_size, small, 0)
    full = np.zeros((c.calib.height, c.calib.width, 3), np.uint8)
    with pytest.raises(InputError, match=r"config\.json: the model uses keypoints") as e:
        c.step(full, full, 0)
    assert "\n" not in str(e.value)


def _hd_calibration(ws: Path, folder: Path) -> Path:
    """The workspace's calibration set at twice its pixels (1280x960: the tiny models' 4:3)."""
    from dvrkds.camera import read_ros_stereo
    from dvrkds.camera.ros_yaml import write_ros_stereo

    calib = read_ros_stereo(ws / "calib/seen")
    folder.mkdir(parents=True)
    scaled = dataclasses.replace(calib, left=_doubled(calib.left), right=_doubled(calib.right))
    write_ros_stereo(folder, scaled)
    shutil.copy(ws / "calib/seen/registration.yaml", folder / "registration.yaml")
    return folder


def _doubled(cam):
    to_double = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]])  # x' + 0.5 = 2 (x + 0.5)
    return dataclasses.replace(cam, width=2 * cam.width, height=2 * cam.height, K=to_double @ cam.K, P=to_double @ cam.P)


@pytest.mark.parametrize("parallel", [True, False])
def test_live_hd_runs_the_reduced_chain_and_gives_the_full_chains_poses(workspace, tmp_path, parallel):
    """At 1280x960 with the segmentation at 1/2 (segment.max_width 960), a live Corrector decodes and
    rectifies at 1/2, its priors rendered at 1/2; its poses are the full-size chain's (the offline
    path's) up to a resampling. Not when the images go through the stored JPEG (`dvrkds correct`),
    nor without a reduced segmentation, nor with lines searched at full size, nor when asked not to."""
    ws = workspace
    hd = _hd_calibration(ws, tmp_path / "calib/hd")
    model = ws / "data/models/tiny_no_kp"
    kw = dict(segment=dict(backend="hsv", max_width=960), hough=dict(max_width=960), parallel=parallel,
              segment_prior=True, lines_prior=True)
    live, full = Corrector(model, hd, **kw), Corrector(model, hd, reduced=False, **kw)
    assert [c.reduce for c in live.chains.values()] == [2, 2]
    assert [c.reduce for c in full.chains.values()] == [1, 1]
    assert Corrector(model, hd, stored_jpeg_quality=90, **kw).chains["left"].reduce == 1
    assert Corrector(model, hd, parallel=False).chains["left"].reduce == 1  # max_width 0: segmented at full size
    assert Corrector(model, hd, **dict(kw, hough={})).chains["left"].reduce == 1  # lines at full size
    joints = pq.read_table(ws / "data/interim/ingest" / TRAJ / "joints.parquet").to_pandas()
    by_role = {r: joints[joints.role == r] for r in ("psm", "jaw", "ecm")}
    for c in (live, full):
        for i in range(len(by_role["psm"])):
            c.push_joints(int(by_role["psm"].stamp_ns.iloc[i]), by_role["psm"].position.iloc[i],
                          by_role["jaw"].position.iloc[i][0], by_role["ecm"].position.iloc[i])
    sync = pq.read_table(ws / "data/interim/sync" / TRAJ / "frames.parquet").to_pandas()
    images = pq.read_table(ws / "data/interim/rectify" / TRAJ / "images.parquet").slice(5, 4)
    compared = 0
    for p, a, b in zip(images["pair_index"].to_pylist(), images["image_left"].to_pylist(), images["image_right"].to_pylist()):
        stamp = int(sync.stamp_ns[sync.pair_index == p].iloc[0])
        hd_jpegs = [cv2.imencode(".jpg", cv2.resize(cv2.imdecode(np.frombuffer(x, np.uint8), cv2.IMREAD_COLOR), None, fx=2, fy=2,
                                                    interpolation=cv2.INTER_LINEAR))[1].tobytes() for x in (a, b)]
        got, ref = live.step(*hd_jpegs, stamp), full.step(*hd_jpegs, stamp)
        if ref is None:
            continue
        assert np.abs(got.T_cam_eef[:3, 3] - ref.T_cam_eef[:3, 3]).max() < 2e-4
        assert np.abs(got.theta - ref.theta).max() < 0.05  # the tiny random head amplifies a line that moves
        assert not np.allclose(got.theta, got.theta_obs)
        compared += 1
    assert compared >= 3


_FAULTS_PER_FRAME = """
import resource, sys
import pyarrow.parquet as pq
from dvrkds.correction.corrector import Corrector
ws, keep = sys.argv[1], sys.argv[2] == "1"
c = Corrector.from_params(f"{ws}/data/models/tiny_no_kp", f"{ws}/calib/seen", f"{ws}/params.yaml", keep_heap=keep)
inter = f"{ws}/data/interim"
joints = pq.read_table(f"{inter}/ingest/plain_000/joints.parquet").to_pandas()
psm, jaw, ecm = (joints[joints.role == r] for r in ("psm", "jaw", "ecm"))
for i in range(len(psm)):
    c.push_joints(int(psm.stamp_ns.iloc[i]), psm.position.iloc[i], jaw.position.iloc[i][0], ecm.position.iloc[i])
stamps = dict(zip(*(pq.read_table(f"{inter}/sync/plain_000/frames.parquet").to_pydict()[k] for k in ("pair_index", "stamp_ns"))))
images = pq.read_table(f"{inter}/rectify/plain_000/images.parquet").to_pydict()
frames = list(zip(images["pair_index"], images["image_left"], images["image_right"]))[5:]
for p, left, right in frames[:3]:
    c.step(left, right, stamps[p])
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for p, left, right in frames[3:23]:
    c.step(left, right, stamps[p])
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc: the page faults counted are Linux's")
def test_a_live_corrector_frame_costs_few_page_faults(workspace):
    """glibc's malloc handed each frame's images fresh pages (about a thousand page faults a 640x480
    frame, most in the worker thread's arena); the Corrector keeps freed blocks in the heap
    (keep_heap). In a fresh process: the setting is process-wide."""
    out = subprocess.run([sys.executable, "-c", _FAULTS_PER_FRAME, str(workspace), "1"], capture_output=True, text=True,
                         check=True).stdout
    assert float(out.split()[-1]) < 50


# ---- dvrkds correct ----------------------------------------------------------------------------

def _correct(ws: Path, *args: str):
    from typer.testing import CliRunner

    from dvrkds.cli import app

    return CliRunner().invoke(app, ["correct", *args, "-w", str(ws)])


def test_dvrkds_correct_round_trip(workspace, evaluated, tmp_path):
    """OUT reads back with open_bag: four topics of their types, one message per stereo pair, each
    stamped with its left image; measured_cp is the evaluate stage's prediction."""
    from dvrkds.bags import iter_records, open_bag, image_record, pose_table, stack_column
    from dvrkds.bags.mcap_crc import verify_crcs

    ws, out = workspace, tmp_path / "corrected"
    r = _correct(ws, "plain_000", "--model", "data/models/tiny", "--out", str(out))
    assert r.exit_code == 0, r.output + repr(r.exception)
    assert "skipped: none" in r.output
    with open_bag(ws / "data/raw/plain_000/bag") as bag:
        left = [rec.stamp_ns for _, _, rec in iter_records(bag, "/jhu_daVinci/left/image_raw/compressed", image_record)]
    [mcap] = list(out.glob("*.mcap"))
    verify_crcs(mcap)
    with open_bag(out) as bag:
        assert {t: i.msgtype for t, i in bag.topics.items()} == {
            "/PSM1/corrected/measured_cp": "geometry_msgs/msg/PoseStamped",
            "/PSM1/corrected/local/measured_cp": "geometry_msgs/msg/PoseStamped",
            "/PSM1/corrected/jaw/measured_js": "sensor_msgs/msg/JointState",
            "/PSM1/corrected/theta_correction": "std_msgs/msg/Float64MultiArray"}
        poses = pose_table(bag, "/PSM1/corrected/measured_cp")
        local = pose_table(bag, "/PSM1/corrected/local/measured_cp")
    stamps = poses["stamp_ns"].to_numpy()
    frames, offline = evaluated
    assert f"{len(left)} corrected frames" in r.output and len(left) >= len(frames) >= 15
    assert stamps.tolist() == left and (local["stamp_ns"].to_numpy() == stamps).all()
    row = {int(s): i for i, s in enumerate(stamps)}
    pos = stack_column(poses, "position")
    d = np.array([np.linalg.norm(pos[row[int(s)]] - offline.T[k, :3, 3]) for k, s in enumerate(frames.stamp_ns)]) * 1e3
    correction = np.median(np.linalg.norm(offline.T[:, :3, 3] - frames.T_obs[:, :3, 3], axis=1)) * 1e3
    # mm: `dvrkds correct` passes each rectified image through the rectify stage's JPEG, as the offline
    # path read it, so it gives evaluate's poses (1e-5 m, the equivalence's bound; 0.14 / 0.52 mm
    # median / max without); the tiny model's correction is ~28 mm
    assert d.max() < 0.01 < correction
    _check_agreement(out, frames, offline, d, tmp_path)


def _check_agreement(out: Path, frames, offline, d: np.ndarray, tmp_path: Path) -> None:
    """evaluation.agreement on the round trip's bag: its position figures are the test's own
    differences `d` (mm), its rotation figures are those of the poses, and one prediction moved by
    3 mm moves the maximum to about 3 mm."""
    from dvrkds.evaluation.agreement import agreement
    from dvrkds.evaluation.report import write_predictions

    path = tmp_path / "predictions.parquet"
    write_predictions(path, frames, offline)
    a = agreement(out, path, TRAJ)
    assert a.frames == len(frames)
    assert a.median_mm == pytest.approx(float(np.median(d)), abs=1e-9) and a.max_mm == pytest.approx(float(d.max()), abs=1e-9)
    assert 0 <= a.median_deg <= a.max_deg < 5.0
    moved = dataclasses.replace(offline, T=offline.T.copy())
    moved.T[0, :3, 3] += [0.003, 0.0, 0.0]
    write_predictions(path, frames, moved)
    assert agreement(out, path, TRAJ).max_mm == pytest.approx(3.0, abs=d.max() + 1e-6)
    with pytest.raises(InputError, match="no predictions of nowhere_000"):
        agreement(out, path, "nowhere_000")


def _bad(ws: Path, out: Path, *args: str) -> str:
    r = _correct(ws, *args, "--out", str(out))
    assert isinstance(r.exception, InputError), r.output + repr(r.exception)
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))
    text = str(r.exception)
    assert "\n" not in text
    return text


def test_dvrkds_correct_bad_inputs_leave_no_out(workspace, tmp_path):
    ws, out = workspace, tmp_path / "corrected"
    assert "calib/nosuch" in _bad(ws, out, "plain_000", "--model", "data/models/tiny", "--calibration", "nosuch")
    bag = str(ws / "data/raw/plain_000/bag")  # a bare bag: no DeepLabCut files
    assert "uses keypoints" in _bad(ws, out, bag, "--model", "data/models/tiny", "--calibration", "seen")
    half = ws / "calib/half"
    half.mkdir(exist_ok=True)
    import yaml
    for f in ("left.yaml", "right.yaml", "registration.yaml"):
        text = (ws / "calib/seen" / f).read_text()
        if f != "registration.yaml":
            d = yaml.safe_load(text)
            d["image_width"], d["image_height"] = d["image_width"] // 2, d["image_height"] // 2
            text = yaml.safe_dump(d)
        (half / f).write_text(text)
    assert "left.yaml says" in _bad(ws, out, bag, "--model", "data/models/tiny_no_kp", "--calibration", "half")
    # registration: suj takes T_ecm_psm from the trajectory's setup joints (ingest's suj.parquet): this one has none
    suj = ws / "calib/sujset"
    shutil.copytree(ws / "calib/seen", suj, dirs_exist_ok=True)
    Registration.read(ws / "calib/seen/registration.yaml").write_suj(suj / "registration.yaml")
    assert "has no setup-joint poses" in _bad(ws, out, "plain_000", "--model", "data/models/tiny_no_kp", "--calibration", "sujset")
    assert "run `dvrkds run ingest`" in _bad(ws, out, bag, "--model", "data/models/tiny_no_kp", "--calibration", "sujset")


def test_T_ecm_psm_override_and_suj_registration(workspace, tmp_path):
    """A `registration: suj` set needs the recording's T_ecm_psm (one line without it); given, it
    replaces the fixed one; and it moves the observation as the registration says."""
    ws = workspace
    folder = ws / "data/models/tiny_no_kp"
    fixed = Registration.read(ws / "calib/seen/registration.yaml")
    suj = tmp_path / "calib/suj"
    shutil.copytree(ws / "calib/seen", suj)
    fixed.write_suj(suj / "registration.yaml")
    with pytest.raises(InputError, match=r"registration: suj; pass the recording's T_ecm_psm") as e:
        Corrector(folder, suj)
    assert "\n" not in str(e.value)
    with pytest.raises(InputError, match=r"T_ecm_psm: need a \(4, 4\) rigid transform"):
        Corrector(folder, suj, T_ecm_psm=np.eye(3))
    moved = fixed.T_ecm_psm.copy()
    moved[:3, 3] += (0.01, 0.0, 0.0)
    psm, ecm = np.array([0.02, -0.003, 0.118, 0.8, 0.35, 0.1]), np.zeros(4)
    img = np.zeros((480, 640, 3), np.uint8)
    obs = {}
    for name, c in (("suj", Corrector(folder, suj, T_ecm_psm=fixed.T_ecm_psm, parallel=False)),
                    ("fixed", Corrector(folder, ws / "calib/seen", parallel=False)),
                    ("moved", Corrector(folder, ws / "calib/seen", T_ecm_psm=moved, parallel=False))):
        c.push_joints(0, psm, 0.3, ecm)
        obs[name] = c.step(img, img, 0).theta_obs
    np.testing.assert_allclose(obs["suj"], obs["fixed"], atol=1e-12)
    # the PSM base 1 cm further along the ECM's x: the observed position moves by that distance
    assert np.linalg.norm(obs["moved"][:3] - obs["fixed"][:3]) == pytest.approx(0.01, abs=1e-9)


def test_from_params_names_the_arguments_that_params_yaml_gives(workspace):
    """A setting both in params.yaml and in the call is one line naming it, not a TypeError."""
    with pytest.raises(InputError, match=r"^Corrector.from_params: hough, segment come from .*params\.yaml") as e:
        Corrector.from_params(workspace / "data/models/tiny", workspace / "calib/seen", workspace / "params.yaml",
                              segment={}, hough={})
    assert "\n" not in str(e.value)
