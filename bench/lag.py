"""The video-lag estimate against the simulator's injected lag, and the labels with and without a lag.

    python bench/lag.py                                  # 5 scenarios x 1 trajectory x 30 s, lags from [-500, 2500] ms
    python bench/lag.py -n 2 --duration 30 --lag=-500:2500 --seed 0
    python bench/lag.py --lagged WS1 --free WS2          # workspaces where `dvrkds run labels` ran (WS2: -S sync.lag=0)

Two campaigns of the same seed are simulated, one whose video lags its joints by a lag drawn per
trajectory (`dvrkds simulate --video-lag-ms`) and one without, and `dvrkds run labels` runs on each
(ingest, lag, sync, labels; the lag-free one with sync.lag 0, as without a lag stage). Printed per trajectory: the injected lag (truth.parquet metadata), the
estimate, its error and confidence; the lag-free campaign's estimate (target: 0); and the labels'
translation RMSE against the truth (mm) in both campaigns on the frames both share (the same recorded
images: the same pair_index). Targets: |error| <= 10 ms; labels' RMSE within 5 % of the lag-free one.
truth.parquet is read here only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _workspace(ws: Path, args: argparse.Namespace, lag: str, *run_args: str) -> Path:
    dvrkds = str(Path(sys.executable).with_name("dvrkds"))
    ws.mkdir(parents=True)
    for f in ("stages.yaml", "params.yaml"):
        shutil.copy(ROOT / f, ws / f)
    shutil.copytree(ROOT / "pipeline", ws / "pipeline")
    subprocess.run([dvrkds, "simulate", str(ws / "data/raw"), "-n", str(args.trajectories), "--duration", str(args.duration),
                    "--novel", "0", "--seed", str(args.seed), f"--video-lag-ms={lag}", "-j", str(args.jobs)], check=True, cwd=ws)
    subprocess.run([dvrkds, "run", "labels", "-j", str(args.jobs), *run_args], check=True, cwd=ws)
    return ws


def _rmse_mm(ws: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """pair_index (N,) of the frames with ground truth, and their translation errors (N,) in mm."""
    lab = pq.read_table(ws / "data/interim/labels" / name / "labels.parquet").to_pandas()
    truth = pq.read_table(ws / "data/raw" / name / "truth.parquet", columns=["stamp_ns", "T_cam_eef_true"]).to_pandas()
    m = lab[lab.gt_valid].merge(truth, on="stamp_ns")
    gt = np.stack(m.T_cam_eef_gt.map(np.asarray)).reshape(-1, 4, 4)
    tr = np.stack(m.T_cam_eef_true.map(np.asarray)).reshape(-1, 4, 4)
    return m.pair_index.to_numpy(), np.linalg.norm(gt[:, :3, 3] - tr[:, :3, 3], axis=1) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lagged", type=Path)
    ap.add_argument("--free", type=Path)
    ap.add_argument("-n", "--trajectories", type=int, default=1)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--lag", default="-500:2500")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-j", "--jobs", type=int, default=2)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="dvrkds-bench-lag-"))
    lagged = args.lagged or _workspace(tmp / "lagged", args, args.lag)
    free = args.free or _workspace(tmp / "free", args, "0", "-S", "sync.lag=0")  # the pipeline as without a lag stage
    names = [r["trajectory"] for r in yaml.safe_load((lagged / "data/raw/manifest.yaml").read_text())["trajectories"]]
    errs, free_errs, ratios = [], [], []
    print(f"{'trajectory':18s} {'injected':>9s} {'estimate':>9s} {'error':>7s} {'conf':>5s} {'lag-free':>9s} "
          f"{'labels mm':>9s} {'lag-free':>8s} {'ratio':>6s}")
    for name in names:
        meta = pq.read_schema(lagged / "data/raw" / name / "truth.parquet").metadata
        injected = float(meta[b"video_lag_ms"])
        rec = json.loads((lagged / "data/interim/lag" / name / "lag.json").read_text())
        rec0 = json.loads((free / "data/interim/lag" / name / "lag.json").read_text())
        p1, e1 = _rmse_mm(lagged, name)
        p0, e0 = _rmse_mm(free, name)
        both = np.intersect1d(p1, p0)
        r1 = float(np.sqrt(np.mean(e1[np.isin(p1, both)] ** 2)))
        r0 = float(np.sqrt(np.mean(e0[np.isin(p0, both)] ** 2)))
        err = rec["estimate_ms"] - injected
        errs.append(err)
        free_errs.append(rec0["estimate_ms"])
        ratios.append(r1 / r0)
        print(f"{name:18s} {injected:9.1f} {rec['estimate_ms']:9.1f} {err:+7.1f} {rec['confidence']:5.2f} "
              f"{rec0['estimate_ms']:+9.1f} {r1:9.3f} {r0:8.3f} {r1 / r0:6.3f}")
    errs, free_errs = np.abs(errs), np.abs(free_errs)
    print(f"lag error: median {np.median(errs):.1f} ms, max {errs.max():.1f} ms, within 10 ms: {int((errs <= 10).sum())} of "
          f"{len(errs)} (target: all); lag-free estimate: max |{free_errs.max():.1f}| ms (target <= 10)")
    print(f"labels RMSE lagged / lag-free on shared frames: max {max(ratios):.3f} (target <= 1.05)")
    print(f"workspaces: {lagged} {free}", file=sys.stderr)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
