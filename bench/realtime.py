"""Real-time correction: the per-frame latency from two compressed JPEGs plus joints to the corrected
pose (`dvrkds.correction.Corrector.step`, batch 1, frames one at a time in recording order), with the
share of each step (decode, rectify, priors, segment, lines, render theta_obs, network), mean and p95, beside
the network alone; at 640x480 (a simulated recording) and 1280x1024 (its images upscaled, its
calibration scaled).

Targets (issue 29): >= 30 Hz end to end at 640x480 (mean <= 33 ms); goal >= 60 Hz (mean <= 16.7 ms,
p95 <= 25 ms); >= 25 Hz (mean <= 40 ms) at 1280x1024.

    .venv/bin/python bench/realtime.py [--frames 60] [--threads 1] [--plain-heap]

Two cores: the Corrector's worker thread decodes and rectifies both images while the calling thread
computes theta_obs's priors and rendering, then each segments one image and finds its lines, so
torch and OpenCV get one intra-op thread each (--threads). The HD images are decoded and rectified
at the segmentation's half size (the live reduced chain). Each frame is also timed with a one-thread
Corrector (parallel=False); the steps one after another are that Corrector's. On a shared
machine, torch's OpenMP threads wait for each other whenever one is descheduled: at 2 intra-op
threads and a load of 5 on 2 cores the tiny network's forward pass took 95 ms instead of 5.
The load average is printed before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dvrkds.bags import decode_image, image_record, iter_records, joint_state_table, open_bag, stack_column
from dvrkds.camera import read_ros_stereo
from dvrkds.camera.presets import stereo_calibration_from_physical
from dvrkds.camera.ros_yaml import write_ros_stereo
from dvrkds.correction.checkpoint import save_model
from dvrkds.correction.corrector import Corrector
from dvrkds.correction.frame import PairFeatures, pair_batch
from dvrkds.correction.model import CorrectionNet, ModelConfig
from dvrkds.correction.training import network_references, observed_render, sides_of
from dvrkds.files import load_yaml
from dvrkds.labels.observation import observed_pose
from dvrkds.sim.campaign import CampaignConfig, simulate_campaign

ROOT = Path(__file__).resolve().parents[1]
SIDES = ("left", "right")
#: priors: the observation from the joints, its silhouette and shaft edges at full size (segment.prior, features.prior);
#: lines includes the mask's resizing to the model's size; render theta_obs: its rendering at the model's size
STEPS = ("decode", "rectify", "priors", "segment", "lines", "render theta_obs", "network")


def recording(tmp: Path) -> tuple[Path, Path]:
    """(bag, calib set) of one simulated 2 s trajectory."""
    simulate_campaign(tmp / "raw", tmp / "calib", CampaignConfig(trajectories=1, duration=2.0, scenarios=("plain",), seed=1, jobs=2))
    return next((tmp / "raw").glob("*/bag")), tmp / "calib/seen"


def frames_of(bag: Path, scale: tuple[float, float] | None) -> tuple[list, dict]:
    """[(stamp, left JPEG, right JPEG)] in order (upscaled when `scale`) and the joint streams."""
    with open_bag(bag) as b:
        imgs = {}
        for side in ("left", "right"):
            t = next(n for n in b.topics if f"/{side}/image" in n)
            imgs[side] = [(rec.stamp_ns, rec) for _, _, rec in iter_records(b, t, image_record)]
        joints = {r: joint_state_table(b, t) for r, t in (("psm", "/PSM1/measured_js"), ("jaw", "/PSM1/jaw/measured_js"),
                                                          ("ecm", "/ECM/measured_js"))}
    out = []
    for (stamp, lrec), (_, rrec) in zip(imgs["left"], imgs["right"]):
        pair = []
        for rec in (lrec, rrec):
            data = rec.data if hasattr(rec, "data") else cv2.imencode(".jpg", rec.image)[1].tobytes()
            if scale:
                img = cv2.resize(decode_image(rec), None, fx=scale[0], fy=scale[1], interpolation=cv2.INTER_LINEAR)
                data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            pair.append(bytes(data))
        out.append((int(stamp), *pair))
    return out, joints


def scaled_calibration(src: Path, dst: Path, width: int, height: int) -> Path:
    calib = read_ros_stereo(src)
    sx, sy = width / calib.width, height / calib.height

    def intr(cam):
        K = cam.K
        return (K[0, 0] * sx, K[1, 1] * sy, K[0, 2] * sx, K[1, 2] * sy)

    dst.mkdir(parents=True, exist_ok=True)
    write_ros_stereo(dst, stereo_calibration_from_physical(width, height, intr(calib.left), intr(calib.right)))
    shutil.copy(src / "registration.yaml", dst / "registration.yaml")
    return dst


def measure(corrector: Corrector, serial: Corrector, frames: list, joints: dict, n: int) -> dict[str, Any]:
    """Per frame, in seconds: `Corrector.step` end to end (wall, and the process's CPU time over
    both threads) with `corrector` (parallel), then with `serial` (one thread) on the same frame, so
    that both meet the same load; then the same frame step by step with the functions the
    Corrector calls. {"end", "cpu", "serial", "serial_cpu", "net": (n,), "steps": {step: (n,)}}."""
    stamps = joints["psm"]["stamp_ns"].to_numpy()
    psm, jaw, ecm = (stack_column(joints[r], "position") for r in ("psm", "jaw", "ecm"))
    for c in (corrector, serial):
        for i in range(len(stamps)):
            c.push_joints(int(stamps[i]), psm[i], jaw[i, 0], ecm[i])
    frames = [f for f in frames if stamps[0] <= f[0] <= stamps[-1]]
    c, size = serial, serial.size
    sides = sides_of(c.model)
    out: dict[str, Any] = {"end": [], "cpu": [], "serial": [], "serial_cpu": [], "steps": {s: [] for s in STEPS}, "net": []}
    with torch.no_grad():
        for k in range(n + 5):  # 5 warm-up frames
            stamp, lj, rj = frames[k % len(frames)]
            t0, cpu0 = time.perf_counter(), time.process_time()
            pose = corrector.step(lj, rj, stamp)
            t1, cpu1 = time.perf_counter(), time.process_time()
            serial.step(lj, rj, stamp)
            t2, cpu2 = time.perf_counter(), time.process_time()
            # the same frame again, step by step, with the functions the serial Corrector's chains call
            chains = [c.chains[s] for s in SIDES]
            a = time.perf_counter()
            imgs = [ch.decode(x) for ch, x in zip(chains, (lj, rj))]
            b = time.perf_counter()
            rect = [ch.remap(im) for ch, im in zip(chains, imgs)]
            cc = time.perf_counter()
            q = c.joints_at(stamp)
            _, theta_obs = observed_pose(q[0][None], [q[1]], q[2][None], c.registration)
            g_all = c.guides(theta_obs[0])
            guides = [ch.guide(g_all.get(ch.side), ch.reduce) for ch in chains]  # both silhouettes rendered here, in turn
            pr = time.perf_counter()
            masks = [c.segmenter.segment(im, s, 0, prior=g[0]) for im, s, g in zip(rect, SIDES, guides)]
            d = time.perf_counter()
            fixed = _Fixed(masks)
            feats = PairFeatures.of(*(dataclasses.replace(ch, segmenter=fixed).features_of(im, ch.reduce, *g)
                                      for ch, im, g in zip(chains, rect, guides)))
            e = time.perf_counter()
            batch = pair_batch(feats, np.full((2, 6, 2), np.nan), np.zeros((2, 6)), theta_obs[0], c.camera, *size)
            obs = observed_render(batch, sides, 1.0)
            f = time.perf_counter()
            kps, lns = network_references(batch, obs, len(sides))  # the rest of training.predict
            fc = batch.features_camera
            c.model(batch.masks[:, :len(sides)], obs.silhouettes, kps, obs.keypoints, lns, obs.lines, batch.theta_obs, (fc.width, fc.height))
            g = time.perf_counter()
            if k < 5 or pose is None:
                continue
            out["end"].append(t1 - t0)
            out["cpu"].append(cpu1 - cpu0)
            out["serial"].append(t2 - t1)
            out["serial_cpu"].append(cpu2 - cpu1)
            for s, dt in zip(STEPS, (b - a, cc - b, pr - cc, d - pr, e - d, f - e, g - f)):
                out["steps"][s].append(dt)
            out["net"].append(g - f)
    return {k: ({s: np.array(x) for s, x in v.items()} if isinstance(v, dict) else np.array(v)) for k, v in out.items()}


class _Fixed:
    """A segmenter that returns the masks already computed (to time the lines alone)."""

    def __init__(self, masks: list) -> None:
        self.masks = dict(zip(SIDES, masks))

    def segment(self, image, side, pair_index=0, prior=None):
        return self.masks[side]


def report(label: str, m: dict[str, Any], target_ms: float) -> None:
    ms = lambda x: (1e3 * float(np.mean(x)), 1e3 * float(np.percentile(x, 95)))  # noqa: E731
    mean, p95 = ms(m["end"])
    print(f"\n{label}: end to end mean {mean:.1f} ms ({1e3 / mean:.1f} Hz), p95 {p95:.1f} ms; target mean <= {target_ms:.1f} ms: "
          f"{'met' if mean <= target_ms else 'NOT met'}")
    cpu, sm, scpu = 1e3 * float(np.mean(m["cpu"])), ms(m["serial"])[0], 1e3 * float(np.mean(m["serial_cpu"]))
    print(f"  CPU time per frame {cpu:.1f} ms (all threads); the same frames on one thread (parallel=False): mean "
          f"{sm:.1f} ms ({1e3 / sm:.1f} Hz), CPU time {scpu:.1f} ms (its latency on an idle core)")
    total = sum(float(np.mean(v)) for v in m["steps"].values())
    print("  the steps one after another:")
    for s, v in m["steps"].items():
        a, b = ms(v)
        print(f"  {s:<17} mean {a:6.2f} ms  p95 {b:6.2f} ms  share {100 * float(np.mean(v)) / total:5.1f} %")
    nm, np95 = ms(m["net"])
    print(f"  the network alone: {1e3 / nm:.0f} Hz (mean {nm:.2f} ms, p95 {np95:.2f} ms) against {1e3 / mean:.1f} Hz end to end")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=60, help="frames timed per resolution (after 5 warm-up frames)")
    parser.add_argument("--threads", type=int, default=1, help="torch and OpenCV intra-op threads")
    parser.add_argument("--plain-heap", action="store_true", help="leave malloc's thresholds as they are (Corrector keep_heap=False)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.1f}" for x in os.getloadavg()) + f" on {os.cpu_count()} cores")
    tmp = Path(tempfile.mkdtemp(prefix="dvrkds-realtime-"))
    try:
        bag, calib = recording(tmp)
        torch.manual_seed(0)
        params = load_yaml(ROOT / "params.yaml")
        configured = dict(params["train"]["model"], use_keypoints=False)
        print(f"{args.threads} intra-op thread(s); {args.frames} frames; model {configured}")
        # the model's input keeps the camera's aspect ratio: 96x72 for 4:3, 120x96 for 5:4 (timing needs no training)
        for label, size, target, model_size in (("640x480", None, 1e3 / 30, None), ("1280x1024", (1280, 1024), 40.0, (120, 96))):
            cfg = ModelConfig.from_dict(configured if model_size is None else
                                        dict(configured, image_width=model_size[0], image_height=model_size[1]))
            model_dir = save_model(CorrectionNet(cfg).eval(), tmp / f"model_{label}")
            cdir = calib if size is None else scaled_calibration(calib, tmp / "calib/hd", *size)
            c, one = (Corrector.from_params(model_dir, cdir, ROOT / "params.yaml", parallel=p, keep_heap=not args.plain_heap)
                      for p in (True, False))
            label = f"{label} (model input {cfg.image_width}x{cfg.image_height})"
            base = read_ros_stereo(calib)
            scale = None if size is None else (size[0] / base.width, size[1] / base.height)
            frames, joints = frames_of(bag, scale)
            report(label, measure(c, one, frames, joints, args.frames), target)
            c.close()
            one.close()
        print("load average (1, 5, 15 min): " + ", ".join(f"{x:.1f}" for x in os.getloadavg()))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
