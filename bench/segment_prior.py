"""Segmentation with and without the kinematic prior against the simulator's hidden truth.

    python bench/segment_prior.py                        # the hard campaign plus tissue, 1 x 3 s each, seed 0
    python bench/segment_prior.py --workspace WS         # a workspace where `dvrkds run labels rectify` ran

A campaign of the hard scenarios (hard_tissue, white_drape, two_tools, close_up) and tissue is simulated
and `dvrkds run labels rectify` runs on it. For every `--every`-th pair of each trajectory, the rectified
left image is segmented by params.yaml's back-end without a prior and with the prior the segment stage
passes under `segment.prior`: the silhouette of the pair's theta_obs (measured joints, nominal
registration: off by the simulated hand-eye error), rasterised in the rectified camera. Printed: the mean
IoU with the truth mask per trajectory, without a prior (also on the frames without a second instrument)
and with it, and the time per image of each, alone and with the shaft lines (`shaft_lines`, with the
prior: the projected shaft of theta_obs as the features stage passes it). Targets: with prior >= 0.90
per scenario; without prior >= 0.85 on frames without a second instrument; segment + lines with the
priors <= 1.5x of an earlier version's without (run this script with that version's src on
PYTHONPATH for it). truth.parquet is read here only.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import yaml

from dvrkds.files import load_yaml
from dvrkds.params import Section
from dvrkds.camera import read_ros_stereo
from dvrkds.stages import features
from dvrkds.stages.segment import Settings, prior_inputs, rendered_priors
from dvrkds.vision.lines import shaft_lines
from dvrkds.vision.segmentation import make_segmenter

ROOT = Path(__file__).resolve().parents[1]


def _workspace(ws: Path, seed: int, duration: float, jobs: int) -> Path:
    dvrkds = str(Path(sys.executable).with_name("dvrkds"))
    ws.mkdir(parents=True)
    for f in ("stages.yaml", "params.yaml"):
        shutil.copy(ROOT / f, ws / f)
    shutil.copytree(ROOT / "pipeline", ws / "pipeline")
    subprocess.run([dvrkds, "simulate", str(ws / "data/raw"), "--scenarios", "hard", "--scenarios", "tissue", "-n", "1",
                    "--duration", str(duration), "--novel", "0", "--seed", str(seed), "-j", str(jobs)], check=True, cwd=ws)
    subprocess.run([dvrkds, "run", "labels", "rectify", "-j", str(jobs)], check=True, cwd=ws)
    return ws


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", type=Path)
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("-j", "--jobs", type=int, default=2)
    args = ap.parse_args()
    ws = args.workspace or _workspace(Path(tempfile.mkdtemp(prefix="dvrkds-bench-prior-")) / "ws", args.seed, args.duration, args.jobs)
    params = Section(load_yaml(ROOT / "params.yaml"), "")
    settings, hough = Settings.from_params(params), features.Settings.from_params(params).hough()
    cv2.setNumThreads(1)
    print(f"{'trajectory':18s} {'no prior':>8s} {'(no 2nd tool)':>13s} {'prior':>6s} {'ms/image':>9s} {'prior ms':>9s}"
          f" {'+lines ms':>9s} {'prior +lines':>12s}")
    for rec in yaml.safe_load((ws / "data/raw/manifest.yaml").read_text())["trajectories"]:
        name = rec["trajectory"]
        rect, labels = ws / "data/interim/rectify" / name, ws / "data/interim/labels" / name
        camera, thetas, tool = prior_inputs(rect, labels)
        seg = make_segmenter(settings.backend, **settings.options(name))
        imgs = pq.read_table(rect / "images.parquet").to_pandas().set_index("pair_index")
        stamps = pq.read_table(ws / "data/interim/sync" / name / "frames.parquet").to_pandas().set_index("pair_index")["stamp_ns"]
        truth = pq.read_table(ws / "data/raw" / rec["truth"]).to_pandas().set_index("stamp_ns")
        pairs = [int(p) for p in list(imgs.index)[:: args.every]]
        priors = rendered_priors(camera, thetas, tool, pairs)
        expected = features.expected_lines(labels, read_ros_stereo(ws / "calib" / rec["calibration"]).to_stereo_camera())
        iou = {"none": [], "none_single": [], "prior": []}
        spent = {"none": 0.0, "prior": 0.0, "none_lines": 0.0, "prior_lines": 0.0}
        for p in pairs:
            img = cv2.imdecode(np.frombuffer(imgs.loc[p, "image_left"], np.uint8), cv2.IMREAD_COLOR)
            row = truth.loc[stamps.loc[p]]
            tm = cv2.imdecode(np.frombuffer(row["mask_left_true"], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
            for key, prior in (("none", None), ("prior", priors[p][0] if p in priors else None)):
                t0 = time.perf_counter()
                m8 = seg.segment(img, "left", p) if prior is None else seg.segment(img, "left", p, prior=prior)
                t1 = time.perf_counter()
                e = expected.get(p) if key == "prior" else None
                shaft_lines(m8, **hough, expected=None if e is None else e[0])
                spent[key] += t1 - t0
                spent[key + "_lines"] += time.perf_counter() - t0
                m = m8 > 0
                score = float((m & tm).sum() / max((m | tm).sum(), 1))
                iou[key].append(score)
                if key == "none" and not bool(row.get("second_tool_in_view", False)):
                    iou["none_single"].append(score)
        mean = {k: (float(np.mean(v)) if v else float("nan")) for k, v in iou.items()}
        n = len(pairs)
        print(f"{name:18s} {mean['none']:8.3f} {mean['none_single']:13.3f} {mean['prior']:6.3f} "
              f"{1000 * spent['none'] / n:9.1f} {1000 * spent['prior'] / n:9.1f} {1000 * spent['none_lines'] / n:9.1f} "
              f"{1000 * spent['prior_lines'] / n:12.1f}")
    print(f"workspace: {ws}", file=sys.stderr)


if __name__ == "__main__":
    main()
