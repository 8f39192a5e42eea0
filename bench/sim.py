"""Speed of the differentiable simulator on this machine (issue: simulator).

Prints each figure with its budget:
  - stereo soft silhouettes + keypoints + lines at 160x120, batch 16, forward + backward
  - stereo hard masks at 640x480, batch 1
  - psm_fk for a batch of 4096 (float32)
Run: .venv/bin/python bench/sim.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from dvrkds.correction import LossWeights, total_loss
from dvrkds.kinematics import psm_fk
from dvrkds.render import render_theta
from dvrkds.sim import Scene


def _time(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples) * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()

    scene = Scene()
    psm_q, jaw, ecm_q = scene.state()
    rng = np.random.default_rng(0)
    B = 16
    psm_b = psm_q.repeat(B, 1) + torch.as_tensor(rng.uniform(-0.05, 0.05, (B, 6)))
    ecm_b = ecm_q.repeat(B, 1)
    jaw_b = jaw.repeat(B)
    theta_ref = scene.theta(psm_b, jaw_b, ecm_b).float()
    cam_small = scene.camera.scaled(0.25)
    reference = render_theta(theta_ref, cam_small)
    reference.silhouettes = reference.silhouettes.detach()
    start = (theta_ref + 0.01).detach()

    def soft_step():
        theta = start.clone().requires_grad_(True)
        loss = total_loss(render_theta(theta, cam_small), reference, LossWeights()).sum()
        loss.backward()

    def hard_masks():
        scene.masks(psm_q, jaw, ecm_q)

    q4096 = torch.as_tensor(rng.uniform(-0.5, 0.5, (4096, 6)), dtype=torch.float32)
    q4096[:, 2] = 0.12

    def fk():
        psm_fk(q4096)

    rows = [
        ("stereo soft silhouettes+keypoints+lines, 160x120, batch 16, fwd+bwd", _time(soft_step, args.repeats), 250.0),
        ("stereo hard masks, 640x480, batch 1", _time(hard_masks, args.repeats * 5), 10.0),
        ("psm_fk, batch 4096 (float32)", _time(fk, args.repeats * 5), 5.0),
    ]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"{'figure':<72} {'ms':>8} {'budget':>8}  ok")
    for name, ms, budget in rows:
        print(f"{name:<72} {ms:8.2f} {budget:8.1f}  {'yes' if ms <= budget else 'NO'}")


if __name__ == "__main__":
    main()
