"""The video-lag estimate against the simulator's injected lag, and the labels with and without a lag.

    python bench/lag.py                                  # 5 scenarios x 1 trajectory x 30 s, lags from [-500, 2500] ms
    python bench/lag.py -n 2 --duration 30 --lag=-500:2500 --seed 0
    python bench/lag.py --lagged WS1 --free WS2          # workspaces where `dvrkds run labels` ran (WS2: -S sync.lag=0)
    python bench/lag.py -n 2 --model                     # also train and evaluate the finetuned model in both

Two campaigns of the same seed are simulated, one whose video lags its joints by a lag drawn per
trajectory (`dvrkds simulate --video-lag-ms`) and one without, and `dvrkds run labels` runs on each
(ingest, lag, sync, labels; the lag-free one with sync.lag 0, as without a lag stage). Printed per trajectory: the injected lag (truth.parquet metadata), the
estimate, its error and confidence; the lag-free campaign's estimate (target: 0); and the labels'
translation RMSE against the truth (mm) in both campaigns on the frames both share (the same recorded
images: the same pair_index). With --model, `dvrkds run evaluate` (the finetuned method only, on the
test split; MODEL_SETTINGS) runs in both and the finetuned model's test Euclidean RMSE against the truth
is compared on the frames both share. Targets: |error| <= 10 ms; labels' and model's RMSE within 5 % of
the lag-free ones. truth.parquet is read here only.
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
#: --model: params.yaml's training, for the finetuned method on the test split only, the baseline short
MODEL_SETTINGS = ("-S", "train.methods=[finetuned]", "-S", "evaluate.splits=[test]",
                  "-S", "evaluate.gradient_descent={max_iterations: 5, lr: 0.3, warm_start: estimate, other_warm_start: false}",
                  "-S", "evaluate.filter={time_constant_s: 1.0, max_gap_s: 1.0, methods: [finetuned]}",
                  "-S", "evaluate.speed={warmup: 2, frames: 10, gd_frames: 2}")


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


def _model_errors(ws: Path, run_args: tuple[str, ...], jobs: int) -> dict[tuple[str, int], float]:
    """{(trajectory, frame_index): the finetuned model's translation error (mm)} on the test split."""
    dvrkds = str(Path(sys.executable).with_name("dvrkds"))
    subprocess.run([dvrkds, "run", "evaluate", "-j", str(jobs), *run_args, *MODEL_SETTINGS], check=True, cwd=ws)
    pred = pq.read_table(ws / "data/reports/predictions/test/finetuned.parquet").to_pandas()
    out = {}
    for name, rows in pred.groupby("trajectory"):
        truth = pq.read_table(ws / "data/raw" / name / "truth.parquet", columns=["stamp_ns", "T_cam_eef_true"]).to_pandas()
        m = rows.merge(truth, on="stamp_ns")
        hat = np.stack(m.T_cam_eef_hat.map(np.asarray)).reshape(-1, 4, 4)
        tr = np.stack(m.T_cam_eef_true.map(np.asarray)).reshape(-1, 4, 4)
        err = np.linalg.norm(hat[:, :3, 3] - tr[:, :3, 3], axis=1) * 1000
        out.update({(name, int(f)): float(e) for f, e in zip(m.frame_index, err)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lagged", type=Path)
    ap.add_argument("--free", type=Path)
    ap.add_argument("-n", "--trajectories", type=int, default=1)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--lag", default="-500:2500")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument("--model", action="store_true", help="also train and evaluate the finetuned model in both")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="dvrkds-bench-lag-"))
    lagged = args.lagged or _workspace(tmp / "lagged", args, args.lag)
    free = args.free or _workspace(tmp / "free", args, "0", "-S", "sync.lag=0")  # the pipeline as without a lag stage
    names = [r["trajectory"] for r in yaml.safe_load((lagged / "data/raw/manifest.yaml").read_text())["trajectories"]]
    errs, free_errs, ratios, pooled = [], [], [], [[], []]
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
        pooled[0] += list(e1[np.isin(p1, both)])
        pooled[1] += list(e0[np.isin(p0, both)])
        err = rec["estimate_ms"] - injected
        errs.append(err)
        free_errs.append(rec0["estimate_ms"])
        ratios.append(r1 / r0)
        print(f"{name:18s} {injected:9.1f} {rec['estimate_ms']:9.1f} {err:+7.1f} {rec['confidence']:5.2f} "
              f"{rec0['estimate_ms']:+9.1f} {r1:9.3f} {r0:8.3f} {r1 / r0:6.3f}")
    errs, free_errs = np.abs(errs), np.abs(free_errs)
    print(f"lag error: median {np.median(errs):.1f} ms, max {errs.max():.1f} ms, within 10 ms: {int((errs <= 10).sum())} of "
          f"{len(errs)} (target: all); lag-free estimate: max |{free_errs.max():.1f}| ms (target <= 10)")
    c1, c0 = (float(np.sqrt(np.mean(np.square(e)))) for e in pooled)
    print(f"labels RMSE lagged / lag-free on shared frames: campaign {c1:.3f} / {c0:.3f} mm = {c1 / c0:.3f} "
          f"(target <= 1.05); per trajectory max {max(ratios):.3f}")
    if args.model:
        e1, e0 = _model_errors(lagged, (), args.jobs), _model_errors(free, ("-S", "sync.lag=0"), args.jobs)
        both = sorted(set(e1) & set(e0))
        r1 = float(np.sqrt(np.mean([e1[k] ** 2 for k in both])))
        r0 = float(np.sqrt(np.mean([e0[k] ** 2 for k in both])))
        print(f"finetuned test Euclidean RMSE on {len(both)} shared frames: lagged {r1:.3f} mm, lag-free {r0:.3f} mm, "
              f"ratio {r1 / r0:.3f} (target <= 1.05)")
    print(f"workspaces: {lagged} {free}", file=sys.stderr)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
