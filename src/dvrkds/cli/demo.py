"""`dvrkds demo`: the README's main job on the embedded default.

Until the data pipeline lands, the demo exercises what exists end to end: the kinematics check
against the dVRK reference values, a rendered stereo scene (shaded images, hard masks, soft
silhouettes, keypoints and shaft lines) written as PNG files, and the recovery of a perturbed
pose by gradient descent through the renderer.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import typer

from dvrkds.cli import app


@app.command()
def demo(
    out: Path = typer.Option(Path("data/reports/demo"), "--out", help="Folder for the PNG files."),
    iterations: int = typer.Option(300, help="Gradient-descent iterations for the pose recovery."),
) -> None:
    """Run the embedded default: kinematics check, rendered scene, pose recovery."""
    import cv2
    import numpy as np
    import torch

    from dvrkds.correction import refine_pose
    from dvrkds.geometry import rotation_angle
    from dvrkds.kinematics import psm_fk, theta_to_eef
    from dvrkds.render import render_theta
    from dvrkds.sim import Scene

    out.mkdir(parents=True, exist_ok=True)
    typer.echo("1. PSM + Large Needle Driver forward kinematics against the dVRK check values")
    q = torch.tensor([[0.1, -0.2, 0.12, 0.3, 0.4, -0.5]], dtype=torch.float64)
    T = psm_fk(q)[0].numpy()
    expected = np.array([0.010060, 0.019088, -0.110755])
    typer.echo(f"   q = {q[0].tolist()}: p = {np.round(T[:3, 3], 6).tolist()} m (reference {expected.tolist()}),"
               f" |diff| = {np.abs(T[:3, 3] - expected).max():.1e} m (reference printed to 1e-6)")

    typer.echo("2. Stereo scene: shaded images, masks, soft silhouettes, keypoints and shaft lines")
    scene = Scene()
    h, w = scene.camera.height, scene.camera.width
    yy, xx = np.mgrid[0:h, 0:w]
    background = np.stack((60 + 40 * yy / h, 50 + 30 * xx / w, 110 + 60 * yy / h), axis=-1).astype(np.uint8)
    images, masks = scene.images(backgrounds=np.stack((background, background)))
    render = scene.render(dtype=torch.float64, silhouettes=False)
    small = scene.camera.scaled(0.25)
    soft = scene.render(camera=small, sigma=1.0).silhouettes[0].numpy()
    for c, side in enumerate(("left", "right")):
        overlay = images[0, c].copy()
        for x, y in render.keypoints[0, c].numpy():
            cv2.circle(overlay, (int(round(x)), int(round(y))), 4, (0, 255, 255), -1, cv2.LINE_AA)
        for theta, rho in render.lines[0, c].numpy():
            a, b = math.cos(theta), math.sin(theta)
            x0, y0 = a * rho, b * rho
            p1 = (int(x0 - 2000 * b), int(y0 + 2000 * a))
            p2 = (int(x0 + 2000 * b), int(y0 - 2000 * a))
            cv2.line(overlay, p1, p2, (0, 255, 0), 1, cv2.LINE_AA)
        cv2.imwrite(str(out / f"scene_{side}.png"), images[0, c])
        cv2.imwrite(str(out / f"mask_{side}.png"), masks[0, c])
        cv2.imwrite(str(out / f"features_{side}.png"), overlay)
        cv2.imwrite(str(out / f"soft_silhouette_{side}_160x120.png"), (soft[c] * 255).astype(np.uint8))
    typer.echo(f"   wrote {len(list(out.glob('*.png')))} PNG files to {out}/")

    typer.echo("3. Pose recovery by gradient descent through the renderer (160x120 stereo)")
    theta_true = scene.theta(*scene.state()).float()
    reference = render_theta(theta_true, small)
    reference.silhouettes = torch.as_tensor(scene.masks(camera=small) > 0, dtype=torch.float32)
    g = torch.Generator().manual_seed(0)
    start = theta_true.clone()
    start[0, :3] += 0.005 * torch.nn.functional.normalize(torch.randn(3, generator=g), dim=0)
    start[0, 3:6] += math.radians(5) * torch.nn.functional.normalize(torch.randn(3, generator=g), dim=0)
    start[0, 6:9] += math.radians(10)
    t0 = time.perf_counter()
    result = refine_pose(start, reference, small, iterations=iterations)
    elapsed = time.perf_counter() - t0

    def errors(theta):
        Ta, Tb = theta_to_eef(theta.double())[0], theta_to_eef(theta_true.double())[0]
        return float((Ta[:3, 3] - Tb[:3, 3]).norm()) * 1000, math.degrees(float(rotation_angle(Ta[:3, :3].T @ Tb[:3, :3])))

    e0, r0 = errors(start)
    e1, r1 = errors(result.theta)
    typer.echo(f"   end-effector error {e0:.2f} mm / {r0:.2f} deg -> {e1:.3f} mm / {r1:.3f} deg"
               f" in {iterations} iterations ({elapsed:.1f} s)")
