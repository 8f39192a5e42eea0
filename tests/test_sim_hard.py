"""The hard campaign's appearance options (sim.hard): each does what it says, is measured against
the hidden truth, and leaves the scenarios without them as they were."""

from __future__ import annotations

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from dvrkds.errors import InputError
from dvrkds.render.hard import rasterize_capsules
from dvrkds.sim.campaign import CampaignConfig, check_size, plan
from dvrkds.sim.hard import Appearance, HardLook, expand_scenarios, second_tool_in_view
from dvrkds.sim.imaging import FrameExtras, StereoImager
from dvrkds.sim.recorder import RecordingSpec, record_trajectory
from dvrkds.sim.rig import make_rig
from dvrkds.sim.scenarios import make_layout
from dvrkds.tool import LND_CAPSULES, capsule_endpoints

RADII = np.array([c.radius for c in LND_CAPSULES])


def _setup(size=(640, 480)):
    rig = make_rig("seen", 0, size)
    scene = rig.scene()
    q, jaw, e = scene.state()
    frames = scene.wrist_frames(q, jaw, e)
    T_world_cam = rig.T_world_cam(e.numpy())[0]
    layout = make_layout("tissue", np.random.default_rng(1), (T_world_cam @ frames[0, 2].numpy())[:3, 3])
    caps = capsule_endpoints(frames).numpy()[0]
    return rig, scene, layout, caps, np.linalg.inv(T_world_cam), frames[0, 2].numpy()


def _rectified(rig, raw, side="left"):
    return rig.camera_true.rectify_image(raw, side)


def test_the_second_instrument_hides_ours_is_grey_and_is_not_in_the_truth_mask():
    rig, scene, layout, caps, T_cw, T_yaw = _setup()
    near = 0.6 * caps + np.array([0.003, 0.0, 0.0])  # a copy at 0.6 x the depth, shifted right
    imager = StereoImager(layout, rig.camera_true, np.random.default_rng(0), look=HardLook(Appearance(second_tool=True)))
    frame = imager.render(caps, T_cw, T_yaw, "left", extras=FrameExtras(second_capsules=near))
    ours = rasterize_capsules(caps, RADII, scene.camera) > 0
    second = rasterize_capsules(near, RADII, scene.camera) > 0
    wrist = rasterize_capsules(caps[1:], RADII[1:], scene.camera) > 0  # ours without the shaft: 10-11 cm away
    truth = frame.mask > 0
    assert frame.second_tool_px == int(second.sum())
    inner = cv2.erode(((second & wrist) * 255).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0  # (edge pixels: rays)
    assert inner.sum() > 200 and not truth[inner].any()  # nearer there: ours hidden
    assert truth[ours & ~second].all() and not truth[~ours].any()
    only_second = cv2.erode(((second & ~ours) * 255).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    hsv = cv2.cvtColor(_rectified(rig, frame.raw), cv2.COLOR_BGR2HSV)
    assert only_second.sum() > 500 and np.median(hsv[..., 1][only_second]) < 50  # grey, as our tool is
    plain = StereoImager(layout, rig.camera_true, np.random.default_rng(0)).render(caps, T_cw, T_yaw, "left")
    assert ((plain.mask > 0) == ours).all() and plain.second_tool_px == 0


def test_metal_highlights_are_small_nearly_white_spots_on_the_tool():
    rig, scene, layout, caps, T_cw, T_yaw = _setup()
    ours = rasterize_capsules(caps, RADII, scene.camera) > 0
    white = {}
    for on in (False, True):
        imager = StereoImager(layout, rig.camera_true, np.random.default_rng(0), noise_std=0.0,
                              look=HardLook(Appearance(metal_highlights=on)))
        img = _rectified(rig, imager.render(caps, T_cw, T_yaw, "left").raw).astype(int)
        white[on] = (img.min(-1) >= 235) & (img.max(-1) - img.min(-1) < 20)
    added = white[True] & ~white[False]
    assert added.sum() > 20 and added.sum() < 0.2 * ours.sum()
    assert (added & ours).sum() >= 0.9 * added.sum()


def test_hd_size_scales_the_intrinsics_and_the_truth_mask_is_the_hard_mask_of_the_truth_pose():
    sd, hd = make_rig("seen", 0), make_rig("seen", 0, (1920, 1080))
    assert hd.camera_true.size == (1920, 1080)
    assert hd.camera_true.fx == pytest.approx(2.25 * sd.camera_true.fx, rel=1e-3)  # SD field of view kept whole
    rig, scene, layout, caps, T_cw, T_yaw = _setup((1920, 1080))
    frame = StereoImager(layout, rig.camera_true, np.random.default_rng(0)).render(caps, T_cw, T_yaw, "right")
    assert frame.raw.shape == (1080, 1920, 3)
    q, jaw, e = scene.state()
    ref = scene.masks(q, jaw, e, sides=("right",))[0, 0] > 0
    m = frame.mask > 0
    assert ref.sum() > 20000 and (m & ref).sum() / (m | ref).sum() > 0.98


def test_a_hard_scenario_draws_nothing_from_the_recordings_stream(tmp_path):
    rig = make_rig("seen", 3)
    spec = lambda name, scenario, look=None: RecordingSpec(name, scenario, "seen", "seen", 0.2, 21, appearance=look)  # noqa: E731
    record_trajectory(spec("base", "tissue"), rig, tmp_path)
    record_trajectory(spec("off", "two_tools", Appearance()), rig, tmp_path)
    record_trajectory(spec("on", "two_tools"), rig, tmp_path)
    bag = {n: next((tmp_path / n / "bag").glob("*.db3")).read_bytes() for n in ("base", "off", "on")}
    assert bag["off"] == bag["base"]  # every option off: the base scenario, byte for byte
    assert bag["on"] != bag["base"]
    t = {n: pq.read_table(tmp_path / n / "truth.parquet") for n in ("base", "on")}
    for col in ("psm_q_true", "ecm_q_true", "jaw_true", "psm_q_measured", "keypoints_left_true", "stamp_ns"):
        assert t["on"][col].equals(t["base"][col])  # the same motion, errors and stamps
    assert second_tool_in_view(t["on"]).any() and not second_tool_in_view(t["base"]).any()
    assert t["on"].schema.metadata[b"appearance"].decode().split(",") == list(Appearance(
        second_tool=True, metal_highlights=True, wet_highlights=True, vignetting=True, motion_blur=True).names())


def test_hard_names_sizes_and_their_errors():
    assert expand_scenarios(("tissue", "hard")) == ("tissue", "hard_tissue", "white_drape", "two_tools", "close_up")
    specs = plan(CampaignConfig(trajectories=1, duration=1.0, scenarios=("hard",), novel=1))
    assert [s.trajectory for s in specs] == ["hard_tissue_000", "white_drape_000", "two_tools_000", "close_up_000", "novel_000"]
    with pytest.raises(InputError, match="unknown scenario 'moon'.*or hard \\(hard_tissue"):
        plan(CampaignConfig(scenarios=("moon",)))
    check_size((1920, 1080))
    for bad in ((10, 480), (640, 480.5), (0, 0)):
        with pytest.raises(InputError, match="--size"):
            check_size(bad)
    from dvrkds.cli.simulate import _size

    assert _size("1920x1080") == (1920, 1080)
    with pytest.raises(InputError, match="--size: need WxH"):
        _size("1920")
