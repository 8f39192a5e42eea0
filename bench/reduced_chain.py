"""What the live Corrector's reduced chain costs in accuracy: at HD, with the segmentation at 1/2
(segment.max_width), `Corrector(reduced=True)` decodes and rectifies each image at 1/2 instead of at
full size. Both chains step the same simulated HD recording (raw JPEGs plus joints); printed: the
masks' IoU, the shaft lines' differences, and the corrected poses' differences (mm, degrees) and
their errors against the simulator's true tool pose, for each chain (a model that uses keypoints is
given the true ones).

    .venv/bin/python bench/reduced_chain.py [--model data/models/finetuned] [--size 1280x960] [--seconds 4]

--model: a trained model whose input has the recording's aspect ratio (the demo's 96x72 takes
1280x960); without it, an untrained network of params.yaml's shape (the features' figures hold, the
poses' differences say little).
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch

import pyarrow.parquet as pq

from dvrkds.bags import image_record, iter_records, joint_state_table, open_bag, stack_column
from dvrkds.correction.checkpoint import save_model
from dvrkds.correction.corrector import Corrector
from dvrkds.correction.model import CorrectionNet, ModelConfig
from dvrkds.evaluation.metrics import geodesic_deg
from dvrkds.files import load_yaml
from dvrkds.labels.observation import observed_pose
from dvrkds.sim.campaign import CampaignConfig, simulate_campaign

ROOT = Path(__file__).resolve().parents[1]


def recording(tmp: Path, size: tuple[int, int], seconds: float) -> tuple[Path, Path]:
    """(bag, calib set) of one simulated trajectory at `size`."""
    cfg = CampaignConfig(trajectories=1, duration=seconds, scenarios=("tissue",), seed=5, jobs=2, size=size)
    simulate_campaign(tmp / "raw", tmp / "calib", cfg)
    return next((tmp / "raw").glob("*/bag")), tmp / "calib/seen"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, help="a trained model folder (default: an untrained network)")
    parser.add_argument("--size", default="1280x960", help="the recording's image size WxH")
    parser.add_argument("--seconds", type=float, default=4.0, help="the recording's length")
    args = parser.parse_args()
    size = tuple(int(x) for x in args.size.lower().split("x"))
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="dvrkds-reduced-"))
    try:
        bag, calib = recording(tmp, size, args.seconds)
        model = args.model
        if model is None:
            torch.manual_seed(0)
            shape = dict(load_yaml(ROOT / "params.yaml")["train"]["model"], use_keypoints=False)
            model = save_model(CorrectionNet(ModelConfig.from_dict(shape)).eval(), tmp / "model")
        truth = pq.read_table(bag.parent / "truth.parquet")
        lag_ms = float(truth.schema.metadata[b"video_lag_ms"])
        chains = {r: Corrector.from_params(model, calib, ROOT / "params.yaml", reduced=r, parallel=False, lag_ms=lag_ms)
                  for r in (True, False)}
        print(f"{size[0]}x{size[1]}, model {model}; reduced chain at 1/{chains[True].chains['left'].reduce}")
        compare(bag, chains, truth)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def compare(bag: Path, chains: dict[bool, Corrector], truth) -> None:
    T_true = dict(zip(truth["stamp_ns"].to_pylist(), np.array(truth["T_cam_eef_true"].to_pylist()).reshape(-1, 4, 4)))
    kp = np.stack([np.array(truth[f"keypoints_{s}_true"].to_pylist()) for s in ("left", "right")], 1)  # (N, 2, K * 2)
    keypoints = dict(zip(truth["stamp_ns"].to_pylist(), kp.reshape(len(kp), 2, -1, 2)))
    with open_bag(bag) as b:
        joints = {r: joint_state_table(b, t) for r, t in (("psm", "/PSM1/measured_js"), ("jaw", "/PSM1/jaw/measured_js"),
                                                          ("ecm", "/ECM/measured_js"))}
        images = {}
        for side in ("left", "right"):
            topic = next(n for n in b.topics if f"/{side}/image" in n)
            images[side] = [(rec.stamp_ns, bytes(rec.data)) for _, _, rec in iter_records(b, topic, image_record)]
    stamps = joints["psm"]["stamp_ns"].to_numpy()
    psm, jaw, ecm = (stack_column(joints[r], "position") for r in ("psm", "jaw", "ecm"))
    for c in chains.values():
        for i in range(len(stamps)):
            c.push_joints(int(stamps[i]), psm[i], jaw[i, 0], ecm[i])
    d_pos, d_rot, iou, d_theta, d_rho = [], [], [], [], []
    err = {r: ([], []) for r in chains}
    for (stamp, left), (_, right) in zip(images["left"], images["right"]):
        poses, feats = {}, {}
        for r, c in chains.items():
            q = c.joints_at(stamp)
            if q is None:
                break
            _, theta_obs = observed_pose(q[0][None], [q[1]], q[2][None], c.registration)
            feats[r] = c.features(left, right, False, c.guides(theta_obs[0]))
            kp = keypoints.get(stamp) if c.cfg.use_keypoints else None  # the true ones, for a model that uses them
            if c.cfg.use_keypoints and kp is None:
                break
            poses[r] = c.step(left, right, stamp, kp)
        if len(poses) < 2 or poses[True] is None:
            continue
        a, b = poses[True], poses[False]
        d_pos.append(1e3 * np.linalg.norm(a.T_cam_eef[:3, 3] - b.T_cam_eef[:3, 3]))
        d_rot.append(float(geodesic_deg(a.T_cam_eef[None, :3, :3], b.T_cam_eef[None, :3, :3])[0]))
        if stamp in T_true:
            for r, p in poses.items():
                err[r][0].append(1e3 * np.linalg.norm(p.T_cam_eef[:3, 3] - T_true[stamp][:3, 3]))
                err[r][1].append(float(geodesic_deg(p.T_cam_eef[None, :3, :3], T_true[stamp][None, :3, :3])[0]))
        fr, ff = feats[True], feats[False]
        for s in range(2):
            up = cv2.resize(fr.masks[s], ff.masks[s].shape[::-1], interpolation=cv2.INTER_LINEAR) > 127
            full = ff.masks[s] > 0
            iou.append((up & full).sum() / max(int((up | full).sum()), 1))
            if fr.lines_valid[s] and ff.lines_valid[s]:
                d_theta.append(np.degrees(np.abs(fr.lines[s, :, 0] - ff.lines[s, :, 0]).max()))
                d_rho.append(np.abs(fr.lines[s, :, 1] - ff.lines[s, :, 1]).max())
    q = lambda x: f"median {np.median(x):.3f}, p95 {np.percentile(x, 95):.3f}, max {np.max(x):.3f}"  # noqa: E731
    print(f"{len(d_pos)} stereo frames")
    print(f"  mask IoU, reduced vs full: min {min(iou):.4f}, median {np.median(iou):.4f}")
    print(f"  shaft lines: angle (deg) {q(d_theta)}; offset (px) {q(d_rho)}")
    print(f"  corrected pose, reduced vs full: position (mm) {q(d_pos)}; rotation (deg) {q(d_rot)}")
    for r, (pos, rot) in err.items():
        if pos:
            print(f"  error against the truth, {'reduced' if r else 'full'} chain: position (mm) median {np.median(pos):.3f}, "
                  f"mean {np.mean(pos):.3f}; rotation (deg) median {np.median(rot):.3f}, mean {np.mean(rot):.3f}")


if __name__ == "__main__":
    main()
