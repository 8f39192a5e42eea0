"""The renderer: projection against OpenCV, soft against hard masks, shaft lines against the edges
of rendered masks, gradients against finite differences, and pose recovery by gradient descent."""

import math
import os
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dvrkds.camera import StereoCamera, project_points
from dvrkds.correction import refine_pose
from dvrkds.geometry import rotation_angle
from dvrkds.kinematics import THETA_DIM, theta_to_eef
from dvrkds.render import hard_masks, rasterize_mask, render_theta, soft
from dvrkds.sim import Scene
from dvrkds.tool import LND_KEYPOINTS, lnd_mesh


@pytest.fixture(scope="module")
def scene():
    return Scene()


def _poses(scene, n=4, seed=0):
    """n in-view configurations around the default one: (psm_q, jaw, ecm_q) float64 tensors."""
    rng = np.random.default_rng(seed)
    psm_q, jaw, ecm_q = scene.state()
    psm = psm_q.repeat(n, 1) + torch.as_tensor([0, 0, 0.01, 0, 0, 0]) + torch.as_tensor(rng.uniform(-1, 1, (n, 6)) * [0.03, 0.03, 0.01, 0.8, 0.5, 0.5])
    ecm = ecm_q.repeat(n, 1) + torch.as_tensor(rng.uniform(-1, 1, (n, 4)) * [0.02, 0.02, 0.005, 0.2])
    return psm, torch.as_tensor(rng.uniform(0.0, 1.0, n)), ecm


def test_projection_matches_cv2_project_points():
    cam = StereoCamera()
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.05, -0.04, 0.05], [0.05, 0.04, 0.2], (50, 3))
    for side, tvec in (("left", np.zeros(3)), ("right", np.array([-cam.baseline, 0, 0]))):
        ours = project_points(torch.as_tensor(pts)[None], cam, side)[0].numpy()
        ref, _ = cv2.projectPoints(pts, np.zeros(3), tvec, cam.K, None)
        np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-9)
        P = cam.projection_matrix(side)
        h = (P @ np.c_[pts, np.ones(len(pts))].T).T
        np.testing.assert_allclose(ours, h[:, :2] / h[:, 2:], atol=1e-9)


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.mark.parametrize("scale", [0.25, 1.0])
def test_soft_silhouettes_agree_with_hard_masks(scene, scale):
    cam = scene.camera.scaled(scale)
    psm, jaw, ecm = _poses(scene, 3)
    soft = scene.render(psm, jaw, ecm, camera=cam, sigma=0.1).silhouettes.numpy() > 0.5
    hard = scene.masks(psm, jaw, ecm, camera=cam) > 0
    assert hard.sum() > 0.02 * hard.size  # the tool is in view
    for b in range(3):
        for c in range(2):
            assert _iou(soft[b, c], hard[b, c]) >= 0.97


def test_exact_capsule_masks_agree_with_the_triangle_mesh(scene):
    psm, jaw, ecm = _poses(scene, 2, seed=1)
    frames = scene.wrist_frames(psm, jaw, ecm)
    exact = hard_masks(frames, scene.camera) > 0
    for b in range(2):
        verts, faces, _ = lnd_mesh(frames[b].numpy(), segments=48, rings=8)
        for c, side in enumerate(("left", "right")):
            mesh = rasterize_mask(verts, faces, scene.camera, side) > 0
            assert _iou(exact[b, c], mesh) >= 0.97


def test_shaft_lines_lie_on_the_edges_of_the_rendered_mask(scene):
    # Masks at 4x the resolution, so that pixel quantisation of the edges stays far below the
    # tolerances (0.3 deg, 1 px of the 640x480 image).
    fine = scene.camera.scaled(4.0)
    psm, jaw, ecm = _poses(scene, 3, seed=2)
    r = scene.render(psm, jaw, ecm, camera=fine, silhouettes=False, dtype=torch.float64)
    masks = scene.masks(psm, jaw, ecm, camera=fine)
    H, W = masks.shape[-2:]
    ys, xs = np.mgrid[0:H, 0:W]
    for b in range(3):
        for c in range(2):
            edges = cv2.Canny(masks[b, c], 50, 150) > 0
            kp = r.keypoints[b, c].numpy()
            for theta, rho in r.lines[b, c].numpy():
                dist = np.abs(xs * math.cos(theta) + ys * math.sin(theta) - rho)
                # edge pixels near the line, away from the wrist (the shaft end keypoint)
                far = np.hypot(xs - kp[0, 0], ys - kp[0, 1]) > 200
                border = (xs > 20) & (xs < W - 21) & (ys > 20) & (ys < H - 21)
                sel = edges & (dist < 8) & far & border
                assert sel.sum() > 200, "the predicted edge has no mask edge along it"
                vx, vy, x0, y0 = cv2.fitLine(np.c_[xs[sel], ys[sel]].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
                fit_theta = math.atan2(vx, -vy) % math.pi
                fit_rho = x0 * math.cos(fit_theta) + y0 * math.sin(fit_theta)
                d_theta = (fit_theta - theta + math.pi / 2) % math.pi - math.pi / 2
                assert abs(math.degrees(d_theta)) < 0.3
                if abs(fit_theta - theta) > math.pi / 2:
                    fit_rho = -fit_rho
                assert abs(fit_rho - rho) / 4.0 < 1.0


def test_keypoints_outside_the_image_keep_their_coordinates(scene):
    psm, jaw, ecm = scene.state()
    ecm = ecm.clone()
    ecm[0, 0] -= 0.5  # swing the camera away: the tool leaves the image on the left
    r = scene.render(psm, jaw, ecm, silhouettes=False)
    kp = r.keypoints[0, 0]
    inside = (kp[:, 0] >= 0) & (kp[:, 0] < 640) & (kp[:, 1] >= 0) & (kp[:, 1] < 480)
    assert not bool(inside.any())
    assert bool((kp < 0).any())
    assert torch.isfinite(kp).all()


def _theta(scene, dtype=torch.float64):
    return scene.theta(*scene.state()).to(dtype)


def test_silhouette_gradients_reach_all_ten_parameters_and_match_finite_differences(scene):
    cam = scene.camera.scaled(0.25)
    theta0 = _theta(scene)
    target = render_theta(theta0 + 0.01, cam, sigma=2.0)

    def loss(th):
        r = render_theta(th, cam, sigma=2.0)
        return ((r.silhouettes - target.silhouettes) ** 2).sum()

    theta = theta0.clone().requires_grad_(True)
    loss(theta).backward()
    grad = theta.grad[0]
    assert bool((grad.abs() > 0).all()), f"zero gradient for some parameter: {grad}"
    for i in range(THETA_DIM):
        eps = 1e-4 if i < 3 else 1e-3
        d = torch.zeros_like(theta0)
        d[0, i] = eps
        fd = (loss(theta0 + d) - loss(theta0 - d)) / (2 * eps)
        assert float(grad[i]) == pytest.approx(float(fd), rel=0.02, abs=1e-3 * float(grad.abs().max()))


def test_keypoint_and_line_gradients_match_finite_differences(scene):
    cam = scene.camera
    theta0 = _theta(scene)

    def features(th):
        r = render_theta(th, cam, silhouettes=False)
        return torch.cat((r.keypoints.reshape(-1), r.lines.reshape(-1)))

    J = torch.autograd.functional.jacobian(features, theta0)[:, 0]  # (F, 10)
    for i in range(THETA_DIM):
        eps = 1e-6
        d = torch.zeros_like(theta0)
        d[0, i] = eps
        fd = (features(theta0 + d) - features(theta0 - d)) / (2 * eps)
        np.testing.assert_allclose(J[:, i].numpy(), fd.numpy(), rtol=1e-4, atol=1e-4)
    # the jaw moves only the jaw keypoints
    moved = J[:, 9].reshape(-1)[: 2 * 2 * len(LND_KEYPOINTS)].reshape(2, -1, 2).abs().sum((0, 2)) > 0
    assert moved.tolist() == [k.name.startswith("jaw") for k in LND_KEYPOINTS]


def test_compiled_silhouettes_and_their_gradients_equal_the_eager_ones(scene):
    """In float64 to rounding; in float32 (training's) no farther from float64 than eager float32 is."""
    cam = scene.camera.scaled(0.25)
    theta64 = scene.theta(*_poses(scene, n=3))
    target = render_theta(theta64 + 0.01, cam).silhouettes

    def silhouettes_and_gradient(theta0):
        theta = theta0.clone().requires_grad_(True)
        sil = render_theta(theta, cam).silhouettes
        ((sil - target.to(sil)) ** 2).sum().backward()
        return sil.detach().double(), theta.grad

    eager, eager32 = silhouettes_and_gradient(theta64), silhouettes_and_gradient(theta64.float())
    try:
        soft.compile_silhouettes(True)
        compiled, compiled32 = silhouettes_and_gradient(theta64), silhouettes_and_gradient(theta64.float())
        assert soft.silhouettes_compiled(), "torch.compile failed here: see the warning printed"
    finally:
        soft.compile_silhouettes(False)
    assert float(eager[0].max()) > 0.99 and float(eager[1].abs().min()) > 0
    torch.testing.assert_close(compiled[0], eager[0], rtol=0, atol=1e-9)
    torch.testing.assert_close(compiled[1], eager[1], rtol=1e-6, atol=1e-9 * float(eager[1].abs().max()))
    eager32_error = float((eager32[0] - eager[0]).abs().max())
    assert float((compiled32[0] - eager[0]).abs().max()) <= 2 * eager32_error + 1e-4
    torch.testing.assert_close(compiled32[1].double(), eager[1], rtol=0.02, atol=0.01 * float(eager[1].abs().max()))


def test_without_a_cxx_compiler_the_silhouettes_warn_once_and_render_eagerly(scene):
    """A real failure: inductor pointed at a compiler that does not exist, with an empty cache."""
    script = (
        "import torch\n"
        "from dvrkds.render import render_theta, soft\n"
        "from dvrkds.sim import Scene\n"
        "scene = Scene(); cam = scene.camera.scaled(0.125); theta = scene.theta(*scene.state()).float()\n"
        "eager = render_theta(theta, cam).silhouettes\n"
        "soft.compile_silhouettes(True)\n"
        "first, second = render_theta(theta, cam).silhouettes, render_theta(theta, cam).silhouettes\n"
        "print(soft.silhouettes_compiled(), bool(torch.equal(first, eager)), bool(torch.equal(second, eager)))\n"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "CXX": str(Path(cache) / "no-such-g++"), "TORCHINDUCTOR_CACHE_DIR": cache}
        done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["False", "True", "True"]
    warnings = [line for line in done.stderr.splitlines() if line.startswith("warning: torch.compile")]
    assert len(warnings) == 1 and "no-such-g++" in warnings[0] and "train.compile: false" in warnings[0]


def test_gradients_reach_the_camera(scene):
    fx = torch.tensor(219.685, dtype=torch.float64, requires_grad=True)
    baseline = torch.tensor(0.0055, dtype=torch.float64, requires_grad=True)
    cam = replace(scene.camera.scaled(0.25), fx=fx, fy=fx, baseline=baseline)
    r = render_theta(_theta(scene), cam, sigma=1.0)
    (r.silhouettes.sum() + r.keypoints[:, 1].sum() + r.lines[..., 1].sum()).backward()
    assert fx.grad is not None and float(fx.grad.abs()) > 0
    assert baseline.grad is not None and float(baseline.grad.abs()) > 0


def test_gradient_descent_recovers_a_perturbed_pose(scene):
    """5 mm / 5 deg on T_cam_psm and 10 deg on each wrist joint, back to <= 0.5 mm, <= 1 deg."""
    cam = scene.camera.scaled(0.25)
    theta_true = _theta(scene, torch.float32)[0]
    reference = render_theta(theta_true[None], cam)
    reference.silhouettes = torch.as_tensor(scene.masks(camera=cam) > 0, dtype=torch.float32)
    g = torch.Generator().manual_seed(1)
    unit = lambda n: (lambda v: v / v.norm())(torch.randn(n, generator=g))  # noqa: E731
    start = theta_true.clone()
    start[:3] += 0.005 * unit(3)
    start[3:6] += math.radians(5) * unit(3)
    start[6:9] += math.radians(10) * torch.sign(torch.randn(3, generator=g))
    result = refine_pose(start[None], reference, cam, iterations=300)
    assert result.iterations.tolist() == [300]
    assert result.history[-1] < 0.1 * result.history[0]
    with torch.no_grad():
        T_hat = theta_to_eef(result.theta.double())[0]
        T_true = theta_to_eef(theta_true[None].double())[0]
        T_start = theta_to_eef(start[None].double())[0]
    assert float((T_start[:3, 3] - T_true[:3, 3]).norm()) > 0.002  # the start was really off
    assert float((T_hat[:3, 3] - T_true[:3, 3]).norm()) <= 0.0005
    assert math.degrees(float(rotation_angle(T_hat[:3, :3].T @ T_true[:3, :3]))) <= 1.0


def test_refine_pose_renders_only_the_frames_still_going(scene, monkeypatch):
    """A frame that met the stop loss is no longer rendered, and the others' results do not depend on it."""
    import dvrkds.correction.gradient_descent as gd

    cam = scene.camera.scaled(0.25)
    theta_true = _theta(scene, torch.float32)[0]
    reference = render_theta(theta_true[None], cam)
    reference.silhouettes = torch.as_tensor(scene.masks(camera=cam) > 0, dtype=torch.float32)
    off = theta_true.clone()
    off[:3] += torch.tensor([0.002, -0.003, 0.004])
    batch = type(reference)(*(torch.cat([t, t]) for t in (reference.silhouettes, reference.keypoints, reference.lines)))
    stop = 1.05 * float(refine_pose(theta_true[None], reference, cam, iterations=0).loss[0])
    sizes: list[int] = []
    real = gd.render_theta_split
    monkeypatch.setattr(gd, "render_theta_split", lambda theta, *a, **k: sizes.append(len(theta)) or real(theta, *a, **k))
    both = refine_pose(torch.stack([theta_true, off]), batch, cam, iterations=12, stop_loss=stop, cosine=False)
    assert both.iterations[0] == 0 and both.iterations[1] > 0
    assert sizes[0] == 2 and set(sizes[1:]) == {1}  # only the unfinished frame after the first render
    alone = refine_pose(off[None], reference, cam, iterations=12, stop_loss=stop, cosine=False)
    assert both.iterations[1] == alone.iterations[0]
    torch.testing.assert_close(both.theta[1], alone.theta[0])
    torch.testing.assert_close(both.theta[0], theta_true)
