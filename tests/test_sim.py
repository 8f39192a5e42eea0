"""The SurRoL-like API: joint moves with limits, Cartesian moves by damped least squares, jaws,
and a scene whose frames agree with the world poses of its arms."""

import functools
import math

import numpy as np
import pytest
import torch

from dvrkds.errors import JointLimitError, UnreachableError
from dvrkds.geometry import dvrk_to_opencv_camera
from dvrkds.kinematics import psm_fk
from dvrkds.sim import DEFAULT_PSM_Q, Ecm, Psm, Scene


def test_move_joint_and_read_back():
    psm = Psm()
    q = np.array([0.1, -0.2, 0.12, 0.3, 0.4, -0.5])
    psm.move_joint(q)
    np.testing.assert_array_equal(psm.get_current_joint_position(), q)
    np.testing.assert_allclose(psm.get_current_position(), psm_fk(torch.as_tensor(q)[None])[0].numpy())
    psm.dmove_joint([0, 0, 0.01, 0, 0, 0])
    assert psm.get_current_joint_position()[2] == pytest.approx(0.13)
    assert psm.get_joint_number() == 6 and Ecm().get_joint_number() == 4


def test_move_joint_outside_limits_names_the_joint_and_keeps_the_state():
    psm = Psm(q0=DEFAULT_PSM_Q)
    with pytest.raises(JointLimitError, match=r"joint 'insertion' = 0.3 is outside its limits \[0, 0.24\]"):
        psm.move_joint([0, 0, 0.3, 0, 0, 0])
    np.testing.assert_array_equal(psm.get_current_joint_position(), DEFAULT_PSM_Q)
    with pytest.raises(JointLimitError, match="expected 4 joint values"):
        Ecm().move_joint([0, 0, 0])


def test_cartesian_move_converges_to_a_reachable_target():
    psm = Psm(q0=DEFAULT_PSM_Q)
    q_target = np.array([0.3, -0.25, 0.15, -0.6, 0.5, 0.4])
    target = psm_fk(torch.as_tensor(q_target)[None])[0].numpy()
    q = psm.move(target)
    reached = psm.get_current_position()
    assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) <= 1e-6
    assert np.linalg.norm(reached[:3, :3] - target[:3, :3]) <= 1e-5
    assert np.all(q >= psm.lower) and np.all(q <= psm.upper)


def test_cartesian_move_to_an_unreachable_target_is_a_clear_error(monkeypatch):
    psm = Psm(q0=DEFAULT_PSM_Q)
    target = np.eye(4)
    target[:3, 3] = [0.0, 0.0, -0.5]  # beyond the insertion range
    before = psm.get_current_joint_position()
    # the target is out of reach however long the search: a short iteration budget (every restart kept)
    # instead of the default 200 iterations from each of the 9 starts, which only spends seconds
    monkeypatch.setattr(psm, "inverse_kinematics", functools.partial(psm.inverse_kinematics, max_iterations=20))
    with pytest.raises(UnreachableError, match="out of reach"):
        psm.move(target)
    np.testing.assert_array_equal(psm.get_current_joint_position(), before)


def test_jaw_commands():
    psm = Psm()
    psm.open_jaw()
    assert psm.get_current_jaw_position() == pytest.approx(math.radians(40))
    psm.close_jaw()
    assert psm.get_current_jaw_position() == 0.0
    psm.move_jaw(1.0)
    assert psm.get_current_jaw_position() == 1.0
    with pytest.raises(JointLimitError, match="jaw"):
        psm.move_jaw(2.0)


def test_scene_frames_agree_with_the_arms_world_poses():
    scene = Scene()
    psm_q, jaw, ecm_q = scene.state()
    T_world_cam = scene.ecm.get_world_pose() @ dvrk_to_opencv_camera()
    T_cam_eef = np.linalg.inv(T_world_cam) @ scene.psm.get_world_pose()
    np.testing.assert_allclose(scene.T_cam_eef(psm_q, jaw, ecm_q)[0].numpy(), T_cam_eef, atol=1e-12)
    # the tool is in front of the camera, in the image
    assert 0.05 < T_cam_eef[2, 3] < 0.2
    u, v = scene.project_world_point(scene.psm.get_world_pose()[:3, 3])
    assert 0 < u < 640 and 0 < v < 480
    assert np.all(np.abs(scene.ecm.get_centroid_proj(scene.psm.get_world_pose()[:3, 3])) < 1)


def test_scene_renders_batched_stereo_outputs():
    scene = Scene()
    psm_q, jaw, ecm_q = scene.state()
    B = 3
    psm_b, jaw_b, ecm_b = psm_q.repeat(B, 1), jaw.repeat(B), ecm_q.repeat(B, 1)
    jaw_b[1] = 1.0
    cam = scene.camera.scaled(0.25)
    r = scene.render(psm_b, jaw_b, ecm_b, camera=cam)
    assert r.silhouettes.shape == (B, 2, 120, 160)
    assert r.keypoints.shape == (B, 2, 6, 2) and r.lines.shape == (B, 2, 2, 2)
    # stereo: same rows, positive disparity
    np.testing.assert_allclose(r.keypoints[:, 0, :, 1].numpy(), r.keypoints[:, 1, :, 1].numpy(), atol=1e-4)
    assert bool((r.keypoints[:, 0, :, 0] > r.keypoints[:, 1, :, 0]).all())
    # opening the jaw changes the silhouette
    assert float((r.silhouettes[1] - r.silhouettes[0]).abs().sum()) > 1.0
    images, masks = scene.images(psm_b[:1], jaw_b[:1], ecm_b[:1])
    assert images.shape == (1, 2, 480, 640, 3) and masks.shape == (1, 2, 480, 640)
    assert images[0, 0][masks[0, 0] > 0].mean() > images[0, 0][masks[0, 0] == 0].mean()
    rgb = scene.ecm.render_image(320, 240)
    assert rgb.shape == (240, 320, 3)
