"""Inference speed in the paper's Table III layout: batch size 1, warm-up frames first, then a
trajectory's frames timed one by one; the network's time includes rendering the uncorrected
(theta_obs) masks and features, as the paper's did; the gradient-descent baseline is timed with
its iterations."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import torch

from dvrkds.correction.losses import LossWeights
from dvrkds.correction.model import CorrectionNet
from dvrkds.correction.training import FrameBatch, predict
from dvrkds.evaluation.report import refine_batch


@dataclass
class SpeedRow:
    mode: str
    method: str
    ms: tuple[float, float]
    iterations: tuple[float, float]
    fps: tuple[float, float]

    def to_dict(self) -> dict:
        return {"mode": self.mode, "method": self.method, "ms_mean": self.ms[0], "ms_std": self.ms[1],
                "iterations_mean": self.iterations[0], "iterations_std": self.iterations[1],
                "fps_mean": self.fps[0], "fps_std": self.fps[1]}


def _stats(values: list[float]) -> tuple[float, float]:
    return (statistics.fmean(values), statistics.pstdev(values)) if values else (float("nan"), float("nan"))


def time_network(model: CorrectionNet, frames: list[FrameBatch], warmup: int = 100, sigma: float = 1.0) -> SpeedRow:
    """Per-frame time of the network on batch-1 frames (the first `warmup` untimed)."""
    model.eval()
    times = []
    with torch.no_grad():
        for i, f in enumerate(frames):
            t0 = time.perf_counter()
            predict(model, f, sigma)
            dt = time.perf_counter() - t0
            if i >= warmup:
                times.append(dt)
    ms = [t * 1000 for t in times]
    fps = [1.0 / t for t in times]
    return SpeedRow("Stereo" if model.cfg.stereo else "Mono", "network", _stats(ms), (1.0, 0.0), _stats(fps))


def time_gradient_descent(frames: list[FrameBatch], stereo: bool, stop_loss: float, weights: LossWeights,
                          warmup: int = 100, max_iterations: int = 100, lr: float = 0.3, sigma: float = 1.0) -> SpeedRow:
    """Per-frame gradient descent warm-started from the previous frame's correction (theta_obs plus
    the previous theta_hat - theta_obs; the first frame from theta_obs), stopping at `stop_loss` or
    `max_iterations`, as `dvrkds.evaluation.report.gradient_descent`."""
    times, iters = [], []
    previous = None
    for i, f in enumerate(frames):
        start = f.theta_obs if previous is None else f.theta_obs + previous
        t0 = time.perf_counter()
        r = refine_batch(f, start, stereo, weights, stop_loss, max_iterations, lr, sigma)
        dt = time.perf_counter() - t0
        previous = r.theta.detach() - f.theta_obs
        if i >= warmup:
            times.append(dt)
            iters.append(float(r.iterations[0]))
    ms = [t * 1000 for t in times]
    fps = [1.0 / t for t in times]
    return SpeedRow("Stereo" if stereo else "Mono", "gradient descent", _stats(ms), _stats(iters), _stats(fps))
