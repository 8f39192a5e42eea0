"""`dvrkds demo`: the whole job on the embedded default, end to end.

1. A demo-sized simulated recording campaign (`dvrkds simulate data/raw`), unless one is there.
2. The pipeline through the shards, the training of every method and the evaluation
   (`dvrkds run evaluate -j 2`): the paper's tables under data/reports/.
3. The dataset measured against the simulator's hidden truth: label accuracy, the uncorrected
   observation's hand-eye error, segmentation IoU (`dvrkds.evaluation.dataset_quality`).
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
    _demo_corrected_bag(root)
    typer.echo("3. The dataset against the hidden truth")
    from dvrkds.evaluation.dataset_quality import measure_dataset

    for line in measure_dataset(root):
        typer.echo("   " + line)
    typer.echo("4. The differentiable simulator")
    simulator_check(root / "data/reports/demo", iterations)
    typer.echo(f"done in {time.perf_counter() - t0:.0f} s; reports in {root / 'data/reports'}")


def _demo_corrected_bag(root: Path) -> None:
    """`dvrkds correct` on the first test trajectory: a corrected bag under data/reports/demo/, its summary,
    and how far its poses lie from the evaluate stage's predictions of the same frames."""
    split = root / "data/interim/split.yaml"
    if not split.is_file() or not (root / "data/models/finetuned").is_dir():
        return
    import yaml

    tests = sorted(t for t, s in (yaml.safe_load(split.read_text()).get("trajectories") or {}).items() if s == "test")
    if not tests:
        return
    out = root / "data/reports/demo" / f"{tests[0]}_corrected"
    typer.echo(f"   dvrkds correct {tests[0]} --out {out.relative_to(root)}")
    _dvrkds(["correct", tests[0], "--model", "data/models/finetuned", "--out", str(out)], root)
    predictions = root / "data/reports/predictions/test/finetuned.parquet"
    if predictions.is_file():
        from dvrkds.evaluation.agreement import agreement

        typer.echo(f"   against evaluate's finetuned predictions: {agreement(out, predictions, tests[0]).line()}")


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
