"""Run by tests/test_ddp.py under torchrun: two CPU processes (gloo) train the correction network
on different synthetic batches for a few steps; each rank writes its final parameters."""

import sys

import torch

from dvrkds.correction.distributed import process_group, shard, world, wrap
from dvrkds.correction.losses import LossWeights
from dvrkds.correction.model import CorrectionNet, ModelConfig
from dvrkds.correction.training import FrameBatch, corrector_loss
from dvrkds.sim.rig import make_rig
from dvrkds.sim.sampler import SyntheticSampler


def main(out_prefix: str) -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    cfg = ModelConfig(depth=1, dim=32, mlp_hidden=32, fusion_hidden=32, dropout=0.0)
    with process_group() as device:
        rank, _, size = world()
        model = CorrectionNet(cfg)
        torch.nn.init.normal_(model.fusion[-1].weight, std=0.01)
        ddp = wrap(model, device)
        opt = torch.optim.Adam(ddp.parameters(), lr=1e-3)
        scene = make_rig("seen", 0).scene()
        sampler = SyntheticSampler(scene, cfg.image_width, cfg.image_height, seed=10)
        batches = [sampler.sample(2) for _ in range(2 * size)]
        for b in shard(batches):
            fb = FrameBatch(b.masks, b.keypoints, b.lines, b.theta_obs, sampler.camera, feature_camera=sampler.feature_camera)

            class Wrapped:  # corrector_loss calls model(...) and reads model.cfg
                cfg = model.cfg

                def __call__(self, *a):
                    return ddp(*a)

            loss, _ = corrector_loss(Wrapped(), fb, LossWeights())
            opt.zero_grad()
            loss.mean().backward()
            opt.step()
        flat = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
        torch.save({"rank": rank, "size": size, "params": flat}, f"{out_prefix}{rank}.pt")


if __name__ == "__main__":
    main(sys.argv[1])
