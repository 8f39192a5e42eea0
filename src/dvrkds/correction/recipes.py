"""The training recipes of the train stage (paper II.F and III): which data, which variant, how long.

Methods (the names of the evaluation rows and of the model folders):

- `scratch_mono`, `scratch`: trained on the train shards only, from a random initialisation
  (mono: the left camera only).
- `finetuned`: pretrained on the simulator's in-memory sampler (k frozen for the first epochs),
  then fine-tuned on the train shards.
- `ablation_no_masks`, `ablation_no_keypoints`, `ablation_no_edges`: `scratch` without that input
  (and without its loss term).
- `novel_fewshot`: `finetuned`, fine-tuned again on the first `fewshot.trajectories` trajectories of
  the novel split (self-supervised: the loss uses only their image features, no labels); it is
  evaluated on the other novel trajectories.

Every method is trained once per seed; the model with the lowest validation loss is kept. No
ground truth is used anywhere in training. The shard phases (finetune, fewshot) can perturb theta_obs
of some training frames (`train.jitter`, `dvrkds.correction.augment`), and the fine-tunes move some
along the trajectory's correction as label-free gradient descent sees it (so that they need three
times it, `train.jitter.scale`), so that the correction has to be read from the images rather than
learnt as the set-up's constant error. Training
runs on `train.device` (CUDA when present by default).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch

from dvrkds.correction.augment import Jitter, error_scaled, jittered, registration_estimate
from dvrkds.correction.checkpoint import save_model
from dvrkds.correction.data import FrameSet
from dvrkds.correction.distributed import training_device, world, wrap
from dvrkds.correction.losses import LossWeights
from dvrkds.correction.model import CorrectionNet, ModelConfig
from dvrkds.correction.training import SCHEDULES, FitConfig, FitResult, FrameBatch, fit
from dvrkds.errors import InputError
from dvrkds.kinematics.parametrization import THETA_DIM

METHODS = ("scratch_mono", "scratch", "finetuned", "ablation_no_masks", "ablation_no_keypoints", "ablation_no_edges",
           "novel_fewshot")
VARIANTS: dict[str, dict[str, Any]] = {
    "scratch_mono": {"stereo": False},
    "scratch": {},
    "finetuned": {},
    "ablation_no_masks": {"use_masks": False},
    "ablation_no_keypoints": {"use_keypoints": False},
    "ablation_no_edges": {"use_edges": False},
    "novel_fewshot": {},
}


@dataclass
class Phase:
    epochs: int
    patience: int = 2
    freeze_k_epochs: int = 0
    lr: float | None = None  # None: the common lr
    steps: int | None = None  # at most this many batches per epoch (None: all), for large campaigns
    replay: float = 0.0  # finetune of `finetuned`: synthetic pretraining batches per shard batch (0: none)
    schedule: str = "constant"  # the learning rate: constant | cosine (annealed to 0 over epochs x steps)
    average: float = 0.0  # decay per step of the weights' moving average, which is validated and kept (0: off)


@dataclass
class TrainSettings:
    """params.yaml `train` (every field; see params.yaml for the meaning of each)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossWeights = field(default_factory=lambda: LossWeights(mask=1.0, keypoints=0.05, shaft=0.5, disparity=0.5))
    sigma: float = 1.0
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 1e-4
    seeds: tuple[int, ...] = (0,)
    methods: tuple[str, ...] = METHODS
    pretrain: Phase = field(default_factory=lambda: Phase(epochs=4, patience=2, freeze_k_epochs=1))
    pretrain_samples: int = 2048
    pretrain_val_samples: int = 256
    pretrain_scenes: int = 16
    finetune: Phase = field(default_factory=lambda: Phase(epochs=4, patience=2))
    fewshot: Phase = field(default_factory=lambda: Phase(epochs=3, patience=2))
    fewshot_trajectories: int = 1
    # on the shard phases of every method: the sampler's hand-eye translation spread on half the
    # frames, and half the frames moved to need three times the set-up's correction (not in the few-shot phase)
    jitter: Jitter = field(default_factory=lambda: Jitter(translation_mm=(4.0, 14.0, 14.0), rotation_deg=0.0, fraction=0.5,
                                                          scaled=0.5, scale=3.0))
    device: str = "auto"  # auto (CUDA when present) | cpu | cuda
    # the shard phases train on pairs of adjacent frames with their corrections' change penalised
    # (`dvrkds.correction.losses.temporal_consistency`, not the paper's); 0: off, single frames
    consistency: float = 0.01
    consistency_translation_only: bool = True

    @classmethod
    def from_params(cls, p: dict[str, Any], where: str = "params.yaml train") -> "TrainSettings":
        p = dict(p or {})
        d = cls()
        try:
            model = ModelConfig.from_dict({**d.model.to_dict(), **(p.pop("model", None) or {})})
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}.model: {exc}") from None
        loss = p.pop("loss", None) or {}
        unknown = set(loss) - {f.name for f in dataclasses.fields(LossWeights)}
        if unknown:
            raise InputError(f"{where}.loss: unknown key(s) {', '.join(sorted(unknown))} "
                             f"({', '.join(f.name for f in dataclasses.fields(LossWeights))})")
        weights = dataclasses.replace(d.loss, **{k: float(v) for k, v in loss.items()})
        negative = [f.name for f in dataclasses.fields(LossWeights) if getattr(weights, f.name) < 0]
        if negative:
            raise InputError(f"{where}.loss: {', '.join(negative)} must not be negative")

        def phase(name: str, default: Phase, extra: tuple[str, ...] = ()) -> tuple[Phase, dict]:
            q = dict(p.pop(name, None) or {})
            rest = {k: q.pop(k) for k in extra if k in q}
            try:
                return dataclasses.replace(default, **q), rest
            except TypeError as exc:
                raise InputError(f"{where}.{name}: {exc}") from None

        pre, pre_extra = phase("pretrain", d.pretrain, ("samples", "val_samples", "scenes"))
        fine, _ = phase("finetune", d.finetune)
        few, few_extra = phase("fewshot", d.fewshot, ("trajectories",))
        for name, ph in (("pretrain", pre), ("fewshot", few)):
            if ph.replay != d.pretrain.replay:
                raise InputError(f"{where}.{name}.replay: replay applies to the finetune phase only (train.finetune.replay)")
        if not _converts(float, fine.replay) or isinstance(fine.replay, bool) or float(fine.replay) < 0:
            raise InputError(f"{where}.finetune.replay: expected a number >= 0 (synthetic batches per shard batch), got {fine.replay!r}")
        fine = dataclasses.replace(fine, replay=float(fine.replay))
        for name, ph in (("pretrain", pre), ("finetune", fine), ("fewshot", few)):
            if ph.schedule not in SCHEDULES:
                raise InputError(f"{where}.{name}.schedule: expected one of {', '.join(SCHEDULES)}, got {ph.schedule!r}")
            if isinstance(ph.average, bool) or not _converts(float, ph.average) or not 0.0 <= float(ph.average) < 1.0:
                raise InputError(f"{where}.{name}.average: expected a decay in [0, 1) (0: no weight average), got {ph.average!r}")
        pre, fine, few = (dataclasses.replace(ph, average=float(ph.average)) for ph in (pre, fine, few))
        methods = p.pop("methods", d.methods)
        if not isinstance(methods, (list, tuple)):
            raise InputError(f"{where}.methods: expected a list of method names, got {methods!r}")
        methods = tuple(methods)
        bad = [m for m in methods if m not in METHODS]
        if bad:
            raise InputError(f"{where}.methods: unknown {', '.join(bad)} (known: {', '.join(METHODS)})")
        jitter = p.pop("jitter", None)
        jitter = Jitter.from_dict({} if jitter is None else jitter, d.jitter, f"{where}.jitter")
        consistency, translation_only = _consistency(p.pop("consistency", None), d, f"{where}.consistency")
        seeds = p.pop("seeds", list(d.seeds))
        seeds = tuple(int(s) for s in (seeds if isinstance(seeds, (list, tuple)) else range(int(seeds))))
        simple = {k: p.pop(k) for k in ("sigma", "batch_size", "lr", "weight_decay", "device") if k in p}
        p.pop("threads", None)  # the stages' settings of this process (`compile_setting`)
        p.pop("compile", None)
        if p:
            raise InputError(f"{where}: unknown key(s) {', '.join(sorted(p))}")
        try:
            typed = {k: type(getattr(d, k))(v) for k, v in simple.items()}
        except (TypeError, ValueError):
            bad_key = next(k for k, v in simple.items() if not _converts(type(getattr(d, k)), v))
            raise InputError(f"{where}.{bad_key}: {simple[bad_key]!r} is not a {type(getattr(d, bad_key)).__name__}") from None
        out = dataclasses.replace(d, model=model, loss=weights, seeds=seeds, methods=methods, pretrain=pre, finetune=fine,
                                  fewshot=few, jitter=jitter, consistency=consistency,
                                  consistency_translation_only=translation_only, **typed)
        out.pretrain_samples = int(pre_extra.get("samples", d.pretrain_samples))
        out.pretrain_val_samples = int(pre_extra.get("val_samples", d.pretrain_val_samples))
        out.pretrain_scenes = int(pre_extra.get("scenes", d.pretrain_scenes))
        out.fewshot_trajectories = int(few_extra.get("trajectories", d.fewshot_trajectories))
        return out

    def fit_config(self, phase: Phase, seed: int) -> FitConfig:
        return FitConfig(epochs=phase.epochs, lr=self.lr if phase.lr is None else phase.lr, weight_decay=self.weight_decay,
                         patience=phase.patience, freeze_k_epochs=phase.freeze_k_epochs, sigma=self.sigma,
                         weights=self.loss, seed=seed, max_steps_per_epoch=phase.steps, consistency=self.consistency,
                         consistency_dims=3 if self.consistency_translation_only else THETA_DIM,
                         schedule=phase.schedule, average=phase.average)


def resume_key(settings: TrainSettings, shards: Path) -> str:
    """The name of the resume state of these settings (the effective ones: a params.yaml that omits
    a key gets its default, so a changed default changes the key) on these shards (their
    meta/info.json and meta/stats.json)."""
    import hashlib
    import json

    h = hashlib.sha1(json.dumps(dataclasses.asdict(settings), sort_keys=True, default=str).encode())
    for name in ("info.json", "stats.json"):
        if (Path(shards) / "meta" / name).is_file():
            h.update((Path(shards) / "meta" / name).read_bytes())
    return h.hexdigest()[:12]


def compile_setting(p: dict[str, Any] | None, where: str = "params.yaml train") -> bool:
    """params.yaml train.compile (default true): whether the train and evaluate stages fuse the soft
    silhouettes with torch.compile (`dvrkds.render.soft.compile_silhouettes`)."""
    value = (p or {}).get("compile", True)
    if not isinstance(value, bool):
        raise InputError(f"{where}.compile: {value!r} is not true or false (true: torch.compile the renderer's "
                         f"soft silhouettes, false: run them eagerly)")
    return value


def _consistency(value: Any, default: "TrainSettings", where: str) -> tuple[float, bool]:
    """params.yaml train.consistency {weight, translation_only} -> (weight, translation_only)."""
    if value is None:
        return default.consistency, default.consistency_translation_only
    if not isinstance(value, dict) or set(value) - {"weight", "translation_only"}:
        raise InputError(f"{where}: expected {{weight: W, translation_only: true|false}} (weight 0: off), got {value!r}")
    weight = value.get("weight", default.consistency)
    only = value.get("translation_only", default.consistency_translation_only)
    if isinstance(weight, bool) or not _converts(float, weight) or float(weight) < 0:
        raise InputError(f"{where}.weight: expected a number >= 0 (0: off), got {weight!r}")
    if not isinstance(only, bool):
        raise InputError(f"{where}.translation_only: expected true or false, got {only!r}")
    return float(weight), only


def _converts(kind: type, value: Any) -> bool:
    try:
        kind(value)
        return True
    except (TypeError, ValueError):
        return False


# ---- data sources --------------------------------------------------------------------------------

def synthetic_pool(n: int, width: int, height: int, seed: int, batch_size: int, scenes: int = 0) -> list[FrameBatch]:
    """n in-view synthetic frames from the simulator (`dvrkds.sim.SyntheticSampler`), as
    FrameBatches of batch_size; drawn once, reused every epoch (reshuffled). scenes = 0: the
    nominal 'seen' rig; scenes = S > 0: S randomly placed setups (`dvrkds.sim.rig.random_scene`),
    n / S frames each (domain randomisation)."""
    from dvrkds.sim.rig import make_rig, random_scene
    from dvrkds.sim.sampler import SyntheticSampler

    rng = np.random.default_rng(seed)
    if scenes <= 0:
        samplers = [SyntheticSampler(make_rig("seen", seed).scene(), width, height, seed=seed)]
    else:
        samplers = [SyntheticSampler(random_scene(rng), width, height, seed=seed * 100 + k) for k in range(scenes)]
    out = []
    for i, start in enumerate(range(0, n, batch_size)):
        sampler = samplers[i % len(samplers)]
        b = sampler.sample(min(batch_size, n - start))
        out.append(FrameBatch(b.masks, b.keypoints, b.lines, b.theta_obs, sampler.camera, theta_true=b.theta_true,
                              feature_camera=sampler.feature_camera))
    return out


def reshuffled(pool: list[FrameBatch], seed: int) -> Callable[[int], Iterator[FrameBatch]]:
    """epoch -> the pool's frames in a new random order (seeded by seed and epoch), same batch sizes."""
    sizes = [len(b.theta_obs) for b in pool]
    names = [f.name for f in dataclasses.fields(FrameBatch) if torch.is_tensor(getattr(pool[0], f.name))]
    tensors = {k: torch.cat([getattr(b, k) for b in pool]) for k in names}  # once, not every epoch

    def epoch_batches(epoch: int) -> Iterator[FrameBatch]:
        rng = np.random.default_rng([seed, epoch])
        order = torch.as_tensor(rng.permutation(sum(sizes)))
        start = 0
        for size in sizes:
            idx = order[start:start + size]
            start += size
            yield dataclasses.replace(pool[0], **{k: v[idx] for k, v in tensors.items()})
    return epoch_batches


def shard_batches(frames: FrameSet | Callable[[int], FrameSet], cfg: ModelConfig, batch_size: int,
                  seed: int, paired: bool = False) -> Callable[[int], Iterator[FrameBatch]]:
    """epoch -> the frames (or the epoch's frames) shuffled into batches (paired: of adjacent-frame
    pairs, `FrameSet.pair_batches`)."""
    of = frames if callable(frames) else (lambda epoch: frames)
    if paired:
        return lambda epoch: of(epoch).pair_batches(batch_size, cfg.image_width, cfg.image_height, seed=seed * 1000 + epoch)
    return lambda epoch: of(epoch).batches(batch_size, cfg.image_width, cfg.image_height, shuffle=True, seed=seed * 1000 + epoch)


def shard_phase_batches(settings: "TrainSettings", phase: Phase, frames: FrameSet, cfg: ModelConfig, seed: int,
                        pool: list[FrameBatch] = (), estimate: np.ndarray | None = None) -> Callable[[int], Iterator[FrameBatch]]:
    """epoch -> the training batches of a shard phase: the shards shuffled, theta_obs moved along
    the registration `estimate` (N, 10) when given (`settings.jitter.scaled`) and jittered
    (`settings.jitter`), synthetic batches of `pool` replayed (`phase.replay`); in adjacent-frame pairs
    when `settings.consistency` is on (both frames moved alike)."""
    paired = settings.consistency > 0
    source = frames if estimate is None else error_scaled(frames, estimate, settings.jitter.scaled, seed, settings.jitter.scale,
                                                          pairs=paired)
    shards = jittered(shard_batches(source, cfg, settings.batch_size, seed, paired), settings.jitter, seed)
    return with_replay(shards, list(pool), phase.replay, seed)


def correction_estimate(settings: TrainSettings, frames: FrameSet) -> np.ndarray | None:
    """The registration estimate that `train.jitter.scaled` needs on these shard frames (None when
    scaled is 0), label-free (`dvrkds.correction.augment.registration_estimate`)."""
    if settings.jitter.scaled <= 0:
        return None
    cfg = settings.model
    return registration_estimate(frames, cfg.image_width, cfg.image_height, settings.loss, settings.sigma)


def this_rank(batches: Iterator[FrameBatch], equal_shares: bool = False) -> Iterator[FrameBatch]:
    """This torchrun process's share of the batches (round robin; all of them in one process).

    equal_shares: drop the last incomplete round, so that every process takes the same number of
    optimiser steps (DistributedDataParallel pairs each process's gradient all-reduce with the
    others'; one extra step on one process would pair it with the next collective of another).
    """
    rank, _, size = world()
    if size == 1:
        yield from batches
        return
    round_: list[FrameBatch] = []
    for b in batches:
        round_.append(b)
        if len(round_) == size:
            yield round_[rank]
            round_ = []
    if round_ and not equal_shares and rank < len(round_):
        yield round_[rank]


# ---- training ------------------------------------------------------------------------------------

@dataclass
class Trained:
    model: CorrectionNet
    record: dict[str, Any]


def pretrain(model: CorrectionNet, settings: TrainSettings, seed: int, on_epoch=None, resume: Path | None = None,
             forward: torch.nn.Module | None = None) -> tuple[FitResult, list[FrameBatch]]:
    """Synthetic pretraining of `model` in place (the simulator's sampler on `pretrain_scenes`
    random setups, k frozen for the first `pretrain.freeze_k_epochs` epochs); returns the fit and
    the synthetic training pool (for `finetune.replay`)."""
    W, H = model.cfg.image_width, model.cfg.image_height
    pool = synthetic_pool(settings.pretrain_samples, W, H, 1000 + seed, settings.batch_size, settings.pretrain_scenes)
    val_pool = synthetic_pool(settings.pretrain_val_samples, W, H, 2000 + seed, settings.batch_size, settings.pretrain_scenes)
    r = fit(model, lambda e: this_rank(reshuffled(pool, seed)(e), equal_shares=True), lambda: this_rank(iter(val_pool)),
            settings.fit_config(settings.pretrain, seed), on_epoch=on_epoch, resume=resume, forward=forward)
    return r, pool


def with_replay(shard: Callable[[int], Iterator[FrameBatch]], pool: list[FrameBatch], ratio: float,
                seed: int) -> Callable[[int], Iterator[FrameBatch]]:
    """epoch -> the shard batches with synthetic pretraining batches interleaved, `ratio` of them per
    shard batch (0.5: one every second shard batch), drawn in a new order every epoch. Rehearsing
    the randomly placed set-ups keeps the fine-tuned network reading the correction from the images
    instead of settling on the one set-up's registration error. (A phase's `steps` cap counts the
    replayed batches too.)"""
    if ratio <= 0 or not pool:
        return shard
    order = reshuffled(pool, seed + 7919)

    def epoch_batches(epoch: int) -> Iterator[FrameBatch]:
        passes = 0
        synthetic = order(epoch * 1000)
        for i, b in enumerate(shard(epoch)):
            yield b
            for _ in range(math.floor((i + 1) * ratio + 1e-9) - math.floor(i * ratio + 1e-9)):
                nxt = next(synthetic, None)
                if nxt is None:  # the pool is spent: another pass, in another order
                    passes += 1
                    synthetic = order(epoch * 1000 + passes)
                    nxt = next(synthetic)
                yield nxt
    return epoch_batches


def _seed_run(settings: TrainSettings, method: str, seed: int, train: FrameSet, val: FrameSet, resume_dir: Path | None,
              base: CorrectionNet | None, log: Callable[[str], None],
              estimate: np.ndarray | None) -> tuple[CorrectionNet, dict[str, Any]]:
    torch.manual_seed(seed)
    cfg = dataclasses.replace(settings.model, **VARIANTS[method])
    device = training_device(settings.device)
    model = (copy.deepcopy(base) if base is not None else CorrectionNet(cfg)).to(device)
    curves: dict[str, dict[str, list[float]]] = {}
    W, H = cfg.image_width, cfg.image_height

    def stem(phase: str) -> Path | None:
        if resume_dir is None:
            return None
        return resume_dir / f"{method}-seed{seed}-{phase}"

    def on_epoch(phase: str):
        return lambda e, tr, va: log(f"{method} seed {seed} {phase} epoch {e + 1}: train loss {tr:.4f}, validation loss {va:.4f}")

    # torchrun: DDP averages the gradients of the processes' shares
    forward = wrap(model, device) if world()[2] > 1 else None

    def shared(make: Callable[..., Iterator[FrameBatch]], training: bool = False) -> Callable[..., Iterator[FrameBatch]]:
        return lambda *a: this_rank(make(*a), equal_shares=training)

    pool: list[FrameBatch] = []
    if method == "finetuned":
        r, pool = pretrain(model, settings, seed, on_epoch=on_epoch("pretrain"), resume=stem("pretrain"), forward=forward)
        curves["pretrain"] = {"train": r.train_loss, "validation": r.val_loss}
    phase = settings.fewshot if method == "novel_fewshot" else settings.finetune
    name = "fewshot" if method == "novel_fewshot" else "finetune"
    shard_train = shard_phase_batches(settings, phase, train, cfg, seed, pool, estimate)
    r = fit(model, shared(shard_train, training=True),
            shared(lambda: val.batches(2 * settings.batch_size, W, H)), settings.fit_config(phase, seed),
            on_epoch=on_epoch(name), resume=stem(name), forward=forward)
    curves[name] = {"train": r.train_loss, "validation": r.val_loss}
    return model, {"seed": seed, "best_epoch": r.best_epoch, "best_validation_loss": r.best_val, "curves": curves,
                   "seconds": r.seconds}


def train_method(settings: TrainSettings, method: str, train: FrameSet, val: FrameSet, out_dir: Path,
                 resume_dir: Path | None = None, base: CorrectionNet | None = None,
                 log: Callable[[str], None] = print, extra: dict[str, Any] | None = None,
                 estimate: np.ndarray | None = None) -> Trained:
    """Train `method` once per seed, keep the lowest validation loss, write out_dir/<method>/.

    estimate: `correction_estimate(settings, train)` when already computed (it is computed here when
    `train.jitter.scaled` needs it); `novel_fewshot` adapts to its set-up, so its error is never scaled."""
    if len(train) == 0 or len(val) == 0:
        raise InputError(f"train: method {method} has no {'training' if len(train) == 0 else 'validation'} frames in the shards")
    if method == "novel_fewshot":
        estimate = None
    elif estimate is None:
        estimate = correction_estimate(settings, train)
    best: tuple[CorrectionNet, dict] | None = None
    runs = []
    for seed in settings.seeds:
        model, rec = _seed_run(settings, method, seed, train, val, resume_dir, base, log, estimate)
        runs.append({k: rec[k] for k in ("seed", "best_epoch", "best_validation_loss", "seconds")})
        if best is None or rec["best_validation_loss"] < best[1]["best_validation_loss"] or math.isnan(best[1]["best_validation_loss"]):
            best = (model, rec)
    model, rec = best
    record = {"method": method, **rec, "seeds": runs, "train_frames": len(train), "validation_frames": len(val),
              "loss": dataclasses.asdict(settings.loss), "sigma": settings.sigma, "jitter": settings.jitter.to_dict(),
              "finetune_replay": settings.finetune.replay, "device": str(next(model.parameters()).device),
              **(extra or {})}
    if world()[0] == 0:
        save_model(model, out_dir / method, record)
    return Trained(model, record)
