"""Inference speed in the paper's Table III layout: batch size 1, warm-up frames first, then a
trajectory's frames timed one by one; the network's time includes rendering the uncorrected
(theta_obs) masks and features, as the paper's did; the gradient-descent baseline is timed with
its iterations.

FPS is the frame rate that a run sustains, frames over their total time (1000 / mean ms), as the
paper's table computes it (46.62 ms: 21.45 FPS; 31.67 ms an iteration x 11.6 iterations: 2.72 FPS),
its spread the mean ms's relative spread; not the mean of per-frame 1 / time, which a few fast
frames inflate (gradient descent's frames are mostly fast, with slow ones among them).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import torch

from dvrkds.correction.gradient_descent import warm_start
from dvrkds.correction.losses import LossWeights
from dvrkds.correction.model import CorrectionNet
from dvrkds.correction.temporal import CorrectionFilter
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


def frame_rate(seconds: list[float]) -> tuple[float, float]:
    """(FPS, its spread) of per-frame times (s): frames / total time, and FPS x std / mean of the
    times (the paper's Table III)."""
    if not seconds:
        return float("nan"), float("nan")
    mean, std = _stats(seconds)
    return 1.0 / mean, std / mean / mean


def back_and_forth(i: int, n: int) -> int:
    """The i-th index of 0, 1, ..., n - 1, n - 2, ..., 1, 0, 1, ...: a trajectory of n frames played
    forwards and backwards, so that a longer run stays continuous."""
    if n <= 1:
        return 0
    k = i % (2 * n - 2)
    return k if k < n else 2 * n - 2 - k


def _row(mode: str, method: str, seconds: list[float], iterations: tuple[float, float]) -> SpeedRow:
    return SpeedRow(mode, method, _stats([t * 1000 for t in seconds]), iterations, frame_rate(seconds))


def time_network(model: CorrectionNet, frames: list[FrameBatch], warmup: int = 100, sigma: float = 1.0,
                 filter_time_constant_s: float | None = None, rate_hz: float = 30.0) -> SpeedRow:
    """Per-frame time of the network on batch-1 frames (the first `warmup` untimed); with
    `filter_time_constant_s`, each estimate also goes through the causal correction filter
    (`dvrkds.correction.temporal`, the frames stamped at `rate_hz`), row "network + filter"."""
    model.eval()
    times = []
    smoother = None if filter_time_constant_s is None else CorrectionFilter(filter_time_constant_s)
    with torch.no_grad():
        for i, f in enumerate(frames):
            t0 = time.perf_counter()
            theta_hat = predict(model, f, sigma)
            if smoother is not None:
                smoother.update(f.theta_obs[0].double().numpy(), theta_hat[0].double().numpy(), int(i * 1e9 / rate_hz))
            dt = time.perf_counter() - t0
            if i >= warmup:
                times.append(dt)
    method = "network" if smoother is None else "network + filter"
    return _row("Stereo" if model.cfg.stereo else "Mono", method, times, (1.0, 0.0))


def time_gradient_descent(frames: list[FrameBatch], stereo: bool, stop_loss: float, weights: LossWeights,
                          warmup: int = 100, max_iterations: int = 100, lr: float = 0.3, sigma: float = 1.0,
                          warm: str = "estimate", method: str = "gradient descent") -> SpeedRow:
    """Per-frame gradient descent warm-started from the previous frame's result
    (`dvrkds.correction.gradient_descent.warm_start`, the first frame from theta_obs), stopping at
    `stop_loss` or `max_iterations`, as `dvrkds.evaluation.report.gradient_descent` (which
    optimises in float64; here it runs in the frames' float32, the network's precision, its
    faster setting)."""
    times, iters = [], []
    previous = (None, None)
    for i, f in enumerate(frames):
        start = warm_start(f.theta_obs, *previous, how=warm)
        t0 = time.perf_counter()
        r = refine_batch(f, start, stereo, weights, stop_loss, max_iterations, lr, sigma)
        dt = time.perf_counter() - t0
        previous = (r.theta.detach(), f.theta_obs)
        if i >= warmup:
            times.append(dt)
            iters.append(float(r.iterations[0]))
    return _row("Stereo" if stereo else "Mono", method, times, _stats(iters))
