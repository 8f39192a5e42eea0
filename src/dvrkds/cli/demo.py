"""`dvrkds demo`: the README's main job on the embedded default.

1. A demo-sized simulated recording campaign (`dvrkds simulate data/raw`), unless one is there.
2. The pipeline through the shards, the training of every method and the evaluation
   (`dvrkds run evaluate -j 2`): the paper's tables under data/reports/.
3. The dataset measured against the simulator's hidden truth: label accuracy, the uncorrected
   observation's hand-eye error, segmentation IoU.
4. The differentiable simulator: the kinematics check against the dVRK values and the recovery of
   a perturbed pose by gradient descent through the renderer, with PNGs of the rendered scene.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import typer

from dvrkds.cli import app


def _dvrkds(args: list[str], cwd: Path) -> None:
    r = subprocess.run([sys.executable, "-c", "from dvrkds.cli import main; main()", *args], cwd=cwd)
    if r.returncode != 0:
        raise typer.Exit(r.returncode)


@app.command()
def demo(
    workspace: Path = typer.Option(Path("."), "--workspace", "-w", help="Workspace holding stages.yaml."),
    jobs: int = typer.Option(2, "--jobs", "-j", help="Worker processes."),
    iterations: int = typer.Option(300, help="Gradient-descent iterations for the pose recovery."),
) -> None:
    """Simulate a campaign, run the pipeline to the paper's tables, measure it, exercise the simulator."""
    root = workspace.resolve()
    if not (root / "stages.yaml").is_file():
        from dvrkds.errors import InputError

        raise InputError(f"{root}: no stages.yaml here; run the demo from the repository root or pass --workspace")
    t0 = time.perf_counter()
    if (root / "data/raw/manifest.yaml").is_file():
        typer.echo("1. data/raw/manifest.yaml exists: using that campaign (delete data/raw for a new one)")
    else:
        typer.echo("1. Simulated recording campaign (dvrkds simulate data/raw)")
        _dvrkds(["simulate", "data/raw", "-j", str(jobs)], root)
    typer.echo("2. Pipeline to the shards, training and evaluation (dvrkds run evaluate)")
    _dvrkds(["run", "evaluate", "-j", str(jobs)], root)
    for name in ("table1_translation", "table2_rotation", "table_novel", "table3_speed", "targets"):
        table = root / "data/reports" / f"{name}.md"
        if table.is_file():
            typer.echo(f"--- data/reports/{name}.md")
            typer.echo(table.read_text(encoding="utf-8"))
    typer.echo("3. The dataset against the hidden truth")
    for line in measure_dataset(root):
        typer.echo("   " + line)
    typer.echo("4. The differentiable simulator")
    simulator_check(root / "data/reports/demo", iterations)
    typer.echo(f"done in {time.perf_counter() - t0:.0f} s; reports in {root / 'data/reports'}")


def measure_dataset(root: Path) -> list[str]:
    """Label, observation and mask accuracy of the shards against truth.parquet (hidden truth)."""
    import json

    import cv2
    import numpy as np
    import pyarrow.parquet as pq
    import yaml

    from dvrkds.dataset import ShardReader

    manifest = {r["trajectory"]: r for r in yaml.safe_load((root / "data/raw/manifest.yaml").read_text())["trajectories"]}
    info = json.loads((root / "data/shards/meta/info.json").read_text())
    reader = ShardReader(root / "data/shards")
    cols = ["trajectory", "stamp_ns", "T_cam_eef_gt", "T_cam_eef_obs", "gt_valid", "mask_left"]
    gt_err, obs_err, ious = [], [], []
    for b in reader.iter_batches(512, cols):
        for name in dict.fromkeys(b["trajectory"].tolist()):
            sel = b["trajectory"] == name
            truth = pq.read_table(root / "data/raw" / manifest[name]["truth"], columns=["stamp_ns", "T_cam_eef_true", "mask_left_true"])
            row = {int(s): i for i, s in enumerate(truth.column("stamp_ns").to_numpy())}
            idx = np.array([row[int(s)] for s in b["stamp_ns"][sel]])
            T_true = np.asarray(truth.column("T_cam_eef_true").to_pylist()).reshape(-1, 4, 4)[idx]
            valid = b["gt_valid"][sel].astype(bool)
            gt_err.append(np.linalg.norm(b["T_cam_eef_gt"][sel][valid][:, :3, 3] - T_true[valid][:, :3, 3], axis=1))
            obs_err.append(b["T_cam_eef_obs"][sel][:, :3, 3] - T_true[:, :3, 3])
            masks_true = truth.column("mask_left_true").to_pylist()
            for k in range(0, int(sel.sum()), 10):
                m = cv2.imdecode(np.frombuffer(b["mask_left"][sel][k], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
                t = cv2.imdecode(np.frombuffer(masks_true[idx[k]], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
                ious.append((m & t).sum() / max((m | t).sum(), 1))
    gt = np.concatenate(gt_err) * 1000
    obs = np.concatenate(obs_err) * 1000
    counts = ", ".join(f"{k} {v['trajectories']} trajectories / {v['frames']} frames" for k, v in info["splits"].items() if v["frames"])
    lines = [f"shards: {reader.count()} stereo frames in {len(reader.files)} file(s) under data/shards: {counts}",
             f"tracker labels vs truth: translation RMSE {np.sqrt((gt ** 2).mean()):.2f} mm over {len(gt)} frames with gt_valid (target <= 0.5 mm)",
             "uncorrected observation vs truth (what the model must correct): RMS x {:.2f}, y {:.2f}, z {:.2f} mm".format(*np.sqrt((obs ** 2).mean(0))),
             f"segmentation (left, every 10th frame): mean IoU {np.mean(ious):.3f} against the true masks (target >= 0.90)"]
    return lines


def simulator_check(out: Path, iterations: int) -> None:
    import cv2
    import numpy as np
    import torch

    from dvrkds.correction import refine_pose
    from dvrkds.geometry import rotation_angle
    from dvrkds.kinematics import psm_fk, theta_to_eef
    from dvrkds.render import render_theta
    from dvrkds.sim import Scene

    out.mkdir(parents=True, exist_ok=True)
    q = torch.tensor([[0.1, -0.2, 0.12, 0.3, 0.4, -0.5]], dtype=torch.float64)
    T = psm_fk(q)[0].numpy()
    expected = np.array([0.010060, 0.019088, -0.110755])
    typer.echo(f"   PSM + LND forward kinematics at q = {q[0].tolist()}: p = {np.round(T[:3, 3], 6).tolist()} m"
               f" (dVRK reference {expected.tolist()}, |diff| {np.abs(T[:3, 3] - expected).max():.1e} m)")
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
            cv2.line(overlay, (int(x0 - 2000 * b), int(y0 + 2000 * a)), (int(x0 + 2000 * b), int(y0 - 2000 * a)), (0, 255, 0), 1, cv2.LINE_AA)
        cv2.imwrite(str(out / f"scene_{side}.png"), images[0, c])
        cv2.imwrite(str(out / f"mask_{side}.png"), masks[0, c])
        cv2.imwrite(str(out / f"features_{side}.png"), overlay)
        cv2.imwrite(str(out / f"soft_silhouette_{side}_160x120.png"), (soft[c] * 255).astype(np.uint8))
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

    def errors(theta):
        Ta, Tb = theta_to_eef(theta.double())[0], theta_to_eef(theta_true.double())[0]
        return float((Ta[:3, 3] - Tb[:3, 3]).norm()) * 1000, math.degrees(float(rotation_angle(Ta[:3, :3].T @ Tb[:3, :3])))

    e0, r0 = errors(start)
    e1, r1 = errors(result.theta)
    typer.echo(f"   pose recovery through the renderer (160x120 stereo): {e0:.2f} mm / {r0:.2f} deg -> {e1:.3f} mm / {r1:.3f} deg"
               f" in {iterations} Adam iterations ({time.perf_counter() - t0:.1f} s); scene PNGs in {out}")
