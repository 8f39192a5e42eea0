"""Which label-free fine-tune keeps the corrector reading its correction from the images?
Side by side in one run, from one pretrained model: the pretrained model as it is, fine-tuned on
the train shards plainly, and fine-tuned with each variant given (theta_obs jitter,
dvrkds.correction.augment; replay of synthetic pretraining batches, finetune.replay), evaluated on
the test split (the set-up it was fine-tuned on) and zero-shot on the novel split (a recalibrated
set-up).

    python bench/jitter.py --workspace .                 # shards of a campaign in ./data/shards
    python bench/jitter.py --workspace . --jitter "4,14,14:4:0.5" --jitter=-@1 \
        --set pretrain.samples=8192 --set "finetune={epochs: 4, patience: 2, steps: 150}"

A variant is "tx,ty,tz:rotation_deg:fraction" (jitter in mm, deg, share of frames) or "-" (no
jitter), optionally followed by "@R" (R synthetic pretraining batches replayed per shard batch);
write --jitter=-@R, since a value starting with "-" reads as an option. The other training
settings are params.yaml's `train` with the --set overrides (YAML values). Prints, per variant, the
Euclidean and geodesic RMSE (mean across trajectories) and their reductions against the
uncorrected estimate. The novel figures are over the novel trajectories that the evaluate stage
scores zero-shot (all but the first `fewshot.trajectories`, which the few-shot model adapts on).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from dvrkds.correction.augment import Jitter
from dvrkds.correction.data import load_frames
from dvrkds.correction.model import CorrectionNet
from dvrkds.correction.recipes import TrainSettings, pretrain, shard_phase_batches
from dvrkds.correction.training import fit
from dvrkds.evaluation.report import network, per_trajectory, summaries, uncorrected


def parse_jitter(text: str) -> Jitter:
    t, r, f = text.split(":")
    return Jitter(tuple(float(x) for x in t.split(",")), float(r), float(f))


def finetune_from(settings: TrainSettings, base: CorrectionNet, pool, train, val, out: Path) -> CorrectionNet:
    """The `finetuned` recipe's shard phase from an already pretrained model."""
    model = copy.deepcopy(base)
    shards = shard_phase_batches(settings, settings.finetune, train, model.cfg, settings.seeds[0], pool)
    W, H = model.cfg.image_width, model.cfg.image_height
    fit(model, shards, lambda: val.batches(2 * settings.batch_size, W, H), settings.fit_config(settings.finetune, settings.seeds[0]))
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workspace", type=Path, default=Path("."))
    ap.add_argument("--jitter", action="append", default=[], help="tx,ty,tz:rot_deg:fraction[@replay] or -[@replay] (repeatable)")
    ap.add_argument("--set", action="append", default=[], help="train.KEY=YAML override (without 'train.')")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    raw = yaml.safe_load((args.workspace / "params.yaml").read_text())["train"]
    for item in args.set:
        key, value = item.split("=", 1)
        node = raw
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = yaml.safe_load(value)
    settings = TrainSettings.from_params(raw)
    cfg = settings.model
    shards = args.workspace / "data/shards"
    split = {s: load_frames(shards, s, cfg.image_width, cfg.image_height) for s in ("train", "validation", "test", "novel")}
    held = sorted(split["novel"].trajectories())[settings.fewshot_trajectories:]  # as the evaluate stage's zero-shot rows
    split["novel"] = split["novel"].subset(np.isin(split["novel"].trajectory, held))
    seed = settings.seeds[0]
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    base = CorrectionNet(cfg)
    _, pool = pretrain(base, settings, seed)
    print(f"pretrained in {time.perf_counter() - t0:.0f} s", flush=True)
    variants = [("pretrained only", None, 0.0), ("no jitter", Jitter(), 0.0)]
    variants += [(f"{j} replay {r}", parse_jitter(j) if j != "-" else Jitter(), float(r))
                 for j, r in (v.split("@") if "@" in v else (v, "0") for v in args.jitter)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, jitter, replay in variants:
            t1 = time.perf_counter()
            if jitter is None:
                model = base
            else:
                s = dataclasses.replace(settings, jitter=jitter, finetune=dataclasses.replace(settings.finetune, replay=replay))
                model = finetune_from(s, base, pool, split["train"], split["validation"], Path(tmp))
            row = [name, f"{time.perf_counter() - t1:.0f}"]
            for which in ("test", "novel"):
                frames = split[which]
                m = summaries(per_trajectory(frames, {"uncorrected": uncorrected(frames), "net": network(model, frames)}))
                u, n = m["uncorrected"], m["net"]
                row += [f"{u['rmse_euclidean'][0]:.2f} -> {n['rmse_euclidean'][0]:.2f} ({n['reduction_rmse_euclidean'][0]:.1f} %)",
                        f"{u['rot_rmse_geodesic'][0]:.2f} -> {n['rot_rmse_geodesic'][0]:.2f} ({n['reduction_rot_rmse_geodesic'][0]:.1f} %)",
                        f"{n['rmse_z'][0]:.2f}"]
            rows.append(row)
            print(" | ".join(row), flush=True)
    head = ["jitter (mm:deg:fraction)", "fine-tune s", "test Euclidean mm", "test geodesic deg", "test z mm",
            "novel Euclidean mm", "novel geodesic deg", "novel z mm"]
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
