"""Training the correction network through the differentiable renderer (paper II.E-II.F).

A `FrameBatch` holds references at the model's image size for one calibration set (one camera);
`corrector_loss` renders the features of theta_obs (the network's "noisy" inputs), runs the
network, renders theta_hat with gradients and returns the self-supervised loss: no ground truth
is used. `fit` runs Adam with early stopping on the validation loss, k frozen for a first phase.
The batches go to the model's device, the CPU or a GPU (several processes: torchrun,
`dvrkds.correction.distributed`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Iterator

import torch

from dvrkds.camera.model import StereoCamera
from dvrkds.correction.gradient_descent import THETA_STEP_SCALE
from dvrkds.correction.losses import LossWeights, temporal_consistency, total_loss
from dvrkds.correction.model import CorrectionNet
from dvrkds.render.tool_render import ToolRender, render_theta_split


@dataclass
class FrameBatch:
    """References of B frames for C cameras at the model's image size.

    masks: (B, C, H, W) in [0, 1]; camera: the rectified pair at the masks' size (W, H);
    keypoints: (B, C, K, 2) and lines: (B, C, 2, 2) in pixels of `feature_camera` (the full
    resolution, where the detectors ran; `camera` when None); keypoint_weights: (B, C, K);
    lines_valid: (B, C); theta_obs: (B, 10); theta_true: (B, 10) or None (never used for training);
    paired: rows [0, B/2) and [B/2, B) are adjacent frames of the same trajectories, in that order
    (`FrameSet.pair_batches`, for `train.consistency`).
    Keypoints and lines are cheap to render, so they stay at full resolution, where a millimetre of
    depth is still a measurable fraction of a pixel."""

    masks: torch.Tensor
    keypoints: torch.Tensor
    lines: torch.Tensor
    theta_obs: torch.Tensor
    camera: StereoCamera
    keypoint_weights: torch.Tensor | None = None
    lines_valid: torch.Tensor | None = None
    theta_true: torch.Tensor | None = None
    feature_camera: StereoCamera | None = None
    paired: bool = False

    @property
    def features_camera(self) -> StereoCamera:
        return self.camera if self.feature_camera is None else self.feature_camera

    def to(self, device) -> "FrameBatch":
        move = lambda x: None if x is None else x.to(device)  # noqa: E731
        return replace(self, masks=move(self.masks), keypoints=move(self.keypoints), lines=move(self.lines),
                       theta_obs=move(self.theta_obs), keypoint_weights=move(self.keypoint_weights),
                       lines_valid=move(self.lines_valid), theta_true=move(self.theta_true))


def sides_of(model: CorrectionNet) -> tuple[str, ...]:
    return ("left", "right") if model.cfg.stereo else ("left",)


def weights_for(model: CorrectionNet, weights: LossWeights) -> LossWeights:
    """Ablations drop the matching loss terms too (masks, keypoints, edges)."""
    cfg = model.cfg
    return replace(weights, mask=weights.mask if cfg.use_masks else 0.0,
                   keypoints=weights.keypoints if cfg.use_keypoints else 0.0,
                   disparity=weights.disparity if cfg.use_keypoints else 0.0,
                   shaft=weights.shaft if cfg.use_edges else 0.0)


def render_batch(theta: torch.Tensor, batch: FrameBatch, sides: tuple[str, ...], sigma: float,
                 translation_keypoints: bool = False) -> ToolRender:
    """Silhouettes at the masks' size, keypoints and lines at the features' resolution."""
    return render_theta_split(theta, batch.camera, batch.feature_camera, sides, sigma, translation_keypoints)


def observed_render(batch: FrameBatch, sides: tuple[str, ...], sigma: float) -> ToolRender:
    """What the robot's own estimate looks like: features rendered from theta_obs (no gradients)."""
    with torch.no_grad():
        return render_batch(batch.theta_obs, batch, sides, sigma)


def predict(model: CorrectionNet, batch: FrameBatch, sigma: float = 1.0, observed: ToolRender | None = None) -> torch.Tensor:
    """(B, 10) theta_hat for a batch (the network's input rendering included; observed: that
    rendering, `observed_render(batch, sides_of(model), sigma)`, when already made)."""
    sides = sides_of(model)
    C = len(sides)
    obs = observed_render(batch, sides, sigma) if observed is None else observed
    fc = batch.features_camera
    keypoints, lines = network_references(batch, obs, C)
    return model(batch.masks[:, :C], obs.silhouettes, keypoints, obs.keypoints, lines, obs.lines, batch.theta_obs,
                 (fc.width, fc.height))


def network_references(batch: FrameBatch, obs: ToolRender, C: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference keypoints (B, C, K, 2) and lines (B, C, 2, 2) as the network sees them: a
    missing or low-confidence keypoint and an invalid line pair (NaN in the shards) are replaced by
    their rendering from theta_obs, so that they read as "no difference" rather than as NaN."""
    kp, ln = batch.keypoints[:, :C], batch.lines[:, :C]
    kp_ok = torch.isfinite(kp).all(-1)
    if batch.keypoint_weights is not None:
        kp_ok &= batch.keypoint_weights[:, :C] > 0
    ln_ok = torch.isfinite(ln).flatten(2).all(-1)
    if batch.lines_valid is not None:
        ln_ok &= batch.lines_valid[:, :C].bool()
    kp = torch.where(kp_ok[..., None], kp, obs.keypoints)
    ln = torch.where(ln_ok[..., None, None], ln, obs.lines)
    return kp, ln


def corrector_loss(model: CorrectionNet, batch: FrameBatch, weights: LossWeights, sigma: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample self-supervised loss of theta_hat (B,), and theta_hat (B, 10)."""
    sides = sides_of(model)
    C = len(sides)
    theta_hat = predict(model, batch, sigma)
    w = weights_for(model, weights)
    render = render_batch(theta_hat, batch, sides, sigma, translation_keypoints=bool(w.disparity) and C == 2)
    reference = ToolRender(batch.masks[:, :C], batch.keypoints[:, :C], batch.lines[:, :C])
    kw = None if batch.keypoint_weights is None else batch.keypoint_weights[:, :C]
    lv = None if batch.lines_valid is None else batch.lines_valid[:, :C]
    return total_loss(render, reference, w, kw, lv), theta_hat


#: the units of `temporal_consistency`: the baseline's optimisation units (1 mm, about 1.15 degrees)
_STEP_SCALE = torch.tensor(THETA_STEP_SCALE)


@dataclass
class FitConfig:
    epochs: int = 10
    lr: float = 1e-4
    weight_decay: float = 1e-4
    patience: int = 3
    freeze_k_epochs: int = 0
    sigma: float = 1.0
    weights: LossWeights = field(default_factory=LossWeights)
    max_steps_per_epoch: int | None = None
    seed: int = 0  # dropout and shuffling of epoch e draw from seed and e (so a resumed run is the same run)
    consistency: float = 0.0  # weight of `temporal_consistency` on paired batches (0: off)
    consistency_dims: int = 10  # its leading theta components (3: translation only)
    schedule: str = "constant"  # constant | cosine: lr annealed to 0 over epochs x max_steps_per_epoch steps
    average: float = 0.0  # decay per step of an exponential moving average of the weights (0: off); when
    # on, the averaged weights are the ones validated, early-stopped on and returned


SCHEDULES = ("constant", "cosine")


def scheduled_lr(lr: float, schedule: str, epoch: int, step: int, epochs: int, steps_per_epoch: int | None) -> float:
    """The learning rate of a step: `lr` (constant), or cosine-annealed from lr towards 0 over the
    run's epochs x steps_per_epoch steps (per epoch when the number of steps is not fixed)."""
    if schedule == "constant":
        return lr
    if schedule != "cosine":
        raise ValueError(f"unknown learning-rate schedule {schedule!r} ({', '.join(SCHEDULES)})")
    done = epoch + (step / steps_per_epoch if steps_per_epoch else 0.0)
    return lr * 0.5 * (1.0 + math.cos(math.pi * min(done / max(epochs, 1), 1.0)))


class WeightAverage:
    """Exponential moving average of a model's weights (floating-point parameters and buffers),
    updated after each optimiser step: avg <- decay avg + (1 - decay) weights. It starts from the
    weights it is given (a fine-tune: the pretrained model's). The average of the last ~1 / (1 -
    decay) steps has less of the last steps' gradient noise than the weights themselves."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"the weight average's decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.state = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for k, v in model.state_dict().items():
            avg = self.state[k]
            if avg.is_floating_point():
                avg.lerp_(v.detach(), 1.0 - self.decay)
            else:
                avg.copy_(v)

    def evaluate(self, model: torch.nn.Module, measure: Callable[[], float]) -> float:
        """measure() with the averaged weights loaded into model; its own weights are put back."""
        live = {k: v.detach().clone() for k, v in model.state_dict().items()}
        model.load_state_dict(self.state)
        try:
            return measure()
        finally:
            model.load_state_dict(live)


@dataclass
class FitResult:
    train_loss: list[float]
    val_loss: list[float]
    best_epoch: int
    best_val: float
    best_state: dict
    seconds: float


class _Forward:
    """What `corrector_loss` calls: the (possibly DDP-wrapped) module, with the bare model's cfg."""

    def __init__(self, model: CorrectionNet, forward: torch.nn.Module) -> None:
        self.cfg, self._forward = model.cfg, forward

    def __call__(self, *args):
        return self._forward(*args)


def _all_sum(values: list[float]) -> list[float]:
    """Sums across torchrun processes (identity in a single process)."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()):
        return values
    device = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else torch.device("cpu")
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return t.tolist()


def _is_main_process() -> bool:
    import torch.distributed as dist

    return not (dist.is_available() and dist.is_initialized()) or dist.get_rank() == 0


def _device_of(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device


def evaluate_loss(model: CorrectionNet, batches: Iterable[FrameBatch], weights: LossWeights, sigma: float) -> float:
    """Mean per-sample loss over batches, in eval mode, without gradients (summed over torchrun
    processes when each holds a share of the batches)."""
    model.eval()
    device = _device_of(model)
    total, n = 0.0, 0
    with torch.no_grad():
        for b in batches:
            loss, _ = corrector_loss(model, b.to(device), weights, sigma)
            total += float(loss.sum())
            n += len(loss)
    total, n = _all_sum([total, float(n)])
    return total / max(n, 1)


def fit(
    model: CorrectionNet,
    train_batches: Callable[[int], Iterator[FrameBatch]],
    val_batches: Callable[[], Iterator[FrameBatch]],
    cfg: FitConfig,
    on_epoch: Callable[[int, float, float], None] | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    resume: "str | Path | None" = None,
    forward: torch.nn.Module | None = None,
) -> FitResult:
    """Adam (lr, weight decay) with early stopping on the validation loss; k frozen for the first
    `freeze_k_epochs` epochs; the learning rate follows `cfg.schedule`; with `cfg.average` the
    moving average of the weights is validated and kept. Returns the curves and the best model's
    state (also loaded).

    Args:
        train_batches: epoch -> that epoch's (shuffled) training batches.
        resume: a file stem (`dvrkds.correction.checkpoint.save_resume`): the state is written
            after every epoch (by process 0 under torchrun) and, when present at the start,
            training continues from it (every process from the same file).
        forward: a DistributedDataParallel wrapper of `model` under torchrun (each process
            passing its share of the batches); the bare model otherwise.
    """
    from dvrkds.correction.checkpoint import load_resume, save_resume

    t0 = time.perf_counter()
    opt = optimizer or torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    net = _Forward(model, forward if forward is not None else model)
    device = _device_of(model)
    best_val, best_epoch, best_state = math.inf, -1, {k: v.detach().clone() for k, v in model.state_dict().items()}
    train_curve: list[float] = []
    val_curve: list[float] = []
    stale, start = 0, 0
    averager = WeightAverage(model, cfg.average) if cfg.average else None
    restored = load_resume(Path(resume), model, opt, averager) if resume is not None else None
    if restored is not None:
        best_state, prog = restored
        train_curve, val_curve = list(prog["train_loss"]), list(prog["val_loss"])
        best_val, best_epoch, stale, start = prog["best_val"], prog["best_epoch"], prog["stale"], prog["epoch"] + 1
        if prog.get("stopped"):
            start = cfg.epochs
    for epoch in range(start, cfg.epochs):
        torch.manual_seed(cfg.seed * 1000 + epoch)
        frozen = epoch < cfg.freeze_k_epochs
        if forward is None:  # (under DDP every parameter must keep requires_grad: k's gradient is dropped instead)
            model.set_k_trainable(not frozen)
        model.train()
        total, n = 0.0, 0
        for step, batch in enumerate(train_batches(epoch)):
            if cfg.max_steps_per_epoch is not None and step >= cfg.max_steps_per_epoch:
                break
            batch = batch.to(device)
            if cfg.schedule != "constant":  # (a constant lr leaves a caller's optimizer as it was given)
                for group in opt.param_groups:
                    group["lr"] = scheduled_lr(cfg.lr, cfg.schedule, epoch, step, cfg.epochs, cfg.max_steps_per_epoch)
            loss, theta_hat = corrector_loss(net, batch, cfg.weights, cfg.sigma)
            objective = loss.mean()
            if cfg.consistency and batch.paired:  # a regulariser: the curves and validation keep the image loss
                half = len(loss) // 2
                correction = theta_hat - batch.theta_obs
                objective = objective + cfg.consistency * temporal_consistency(
                    correction[:half], correction[half:], _STEP_SCALE, cfg.consistency_dims).mean()
            opt.zero_grad()
            objective.backward()
            if frozen:
                model.log_k.grad = None
            opt.step()
            if averager is not None:
                averager.update(model)
            total += float(loss.detach().sum())
            n += len(loss)
        total, n = _all_sum([total, float(n)])
        train_curve.append(total / max(n, 1))
        measure = lambda: evaluate_loss(model, val_batches(), cfg.weights, cfg.sigma)  # noqa: E731
        val = measure() if averager is None else averager.evaluate(model, measure)
        val_curve.append(val)
        if on_epoch:
            on_epoch(epoch, train_curve[-1], val)
        if val < best_val:
            best_val, best_epoch, stale = val, epoch, 0
            kept = model.state_dict() if averager is None else averager.state
            best_state = {k: v.detach().clone() for k, v in kept.items()}
        else:
            stale += 1
        stop = stale >= cfg.patience
        if resume is not None and _is_main_process():  # the replicas are identical: one state for all
            save_resume(Path(resume), model, best_state, opt, averager, {
                "epoch": epoch, "train_loss": train_curve, "val_loss": val_curve, "best_val": best_val,
                "best_epoch": best_epoch, "stale": stale, "stopped": stop})
        if stop:
            break
    model.load_state_dict(best_state)
    return FitResult(train_curve, val_curve, best_epoch, best_val, best_state, time.perf_counter() - t0)
