"""Measure the ingest, lag, sync, rectify, labels, segment and features stages on a fresh simulated campaign
against its hidden truth.parquet files, and print each figure next to its target.

    .venv/bin/python bench/measure_stages_a.py [--trajectories 1] [--duration 3] [--novel 1] [-j 2] [--keep DIR]
        [--scenarios NAME ...]   (e.g. --scenarios hard: the hard campaign, docs/simulator.md)
        [-S segment.prior=true -S features.prior=true]   (params.yaml overrides for every stage run)

What is measured (truth.parquet is read here only, never by the pipeline):
- sync: max |joint - truth measured joint| at the pair stamps (rotary rad, insertion m), the pairs
  with valid joints, with sync run again at the truth's video lag (sync's interpolation alone);
  pairs present in both streams that were matched; unmatched frames counted in QC = frames whose
  partner was dropped.
- lag: the largest |applied - true| video lag, and the joint error of the pipeline's own sync (the
  lag stage's estimate applied): at joint speeds of 3 rad/s every ms of lag error is 3e-3 rad.
- rectify, truth-based: the truth's rectified keypoints (TRUE camera) are mapped to raw pixels with
  the TRUE calibration (the simulator's rig, rebuilt from the campaign seed), then rectified with
  the calib/<set>/ files the pipeline uses; figure: |y_left - y_right| over visible keypoints.
  Image-based: the vertical shift that best aligns the row profiles (tool pixels per row) of the
  pipeline's left and right rectified masks, per pair (sub-pixel, parabolic peak); reported next to
  the same figure on the truth masks (the method's floor: perspective makes profiles differ a bit).
- segment: IoU of the default back-end's masks with the true masks, mean per scenario.
- features: shaft lines vs the truth's (theta, rho), the truth mapped from the true camera's rectified
  pixels into those of the calibration the pipeline used (edges matched by the better of the two
  orderings), median errors; detection rate on frames where the shaft is visible over 50 px (length
  of the shaft axis from the shaft-end keypoint to the image border, inside the image); rectified
  DeepLabCut keypoints vs the truth's (informational: the detections carry 1-3 px noise).
- speed: wall time per stage through `dvrkds run` (on the campaign, and on one --speed-duration
  trajectory, 60 s by default), stereo frames per second for ingest..features, and a single-pass reference (read every message, decode each image once, rectify, threshold,
  Canny + Hough on the mask, encode the mask PNG and the rectified JPEG, no intermediate files)
  on the same machine, in the same run.
"""

from __future__ import annotations

import argparse
import math
import os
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

MAIN = Path(__file__).resolve().parents[1]
STAGES = ("ingest", "lag", "sync", "rectify", "labels", "segment", "features")


def sh(cmd, cwd, env=None):
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout[-3000:], r.stderr[-3000:])
        raise SystemExit(f"failed: {' '.join(map(str, cmd))}")
    return time.perf_counter() - t


def line_in_calibration(line: np.ndarray, true_cam, calib, side: str, size=(640, 480)) -> np.ndarray:
    """A true shaft edge (theta, rho) in the TRUE camera's rectified pixels, expressed in the rectified
    pixels of the calibration the pipeline used (what its lines are in): points along the line in
    the image, through the true camera to raw pixels, rectified with the calibration, refitted."""
    th, rho = float(line[0]), float(line[1])
    n, d = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    t = np.linspace(-1000.0, 1000.0, 801)
    pts = rho * n + t[:, None] * d
    W, H = size
    pts = pts[(pts[:, 0] >= 0) & (pts[:, 0] <= W - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= H - 1)]
    if len(pts) < 2:
        return np.array([th, rho])
    q = calib.rectify_points(true_cam.distort_points(pts, side), side).astype(np.float32)
    vx, vy, x0, y0 = cv2.fitLine(q, cv2.DIST_L2, 0, 0.01, 0.01).ravel()
    th2 = math.atan2(float(vx), -float(vy)) % math.pi
    r2 = float(x0) * math.cos(th2) + float(y0) * math.sin(th2)
    return np.array([th2, r2])


def line_errors(est: np.ndarray, tru: np.ndarray) -> tuple[float, float, float, float]:
    """(angle err edge a, edge b (rad), rho err a, b (px)), best of the two orderings."""
    def one(e, t):
        dt = (e[0] - t[0]) % math.pi
        flip = dt > math.pi / 2
        dt = abs(dt - math.pi) if flip else dt
        # same line expressed on the other theta branch has rho negated
        rho = -e[1] if abs(e[0] - t[0]) > math.pi / 2 else e[1]
        return dt, abs(rho - t[1])
    E, T = est.reshape(2, 2), tru.reshape(2, 2)
    best = None
    for perm in ((0, 1), (1, 0)):
        a = [one(E[i], T[j]) for i, j in zip((0, 1), perm)]
        s = sum(x[0] * 100 + x[1] for x in a)
        if best is None or s < best[0]:
            best = (s, a)
    (a0, r0), (a1, r1) = best[1]
    return a0, a1, r0, r1


def shaft_visible_px(kp: np.ndarray, size=(640, 480)) -> float:
    """Length (px) of the shaft axis inside the image: from the shaft-end keypoint away from the wrist."""
    p0, p1 = kp[0], kp[1]
    d = p0 - p1
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-6:
        return 0.0
    far = p0 + d / n * 5000
    ok, a, b = cv2.clipLine((0, 0, size[0], size[1]), tuple(int(round(x)) for x in p0), tuple(int(round(x)) for x in far))
    return float(np.hypot(b[0] - a[0], b[1] - a[1])) if ok else 0.0


def vertical_shift(ml: np.ndarray, mr: np.ndarray) -> float | None:
    a = (ml > 0).sum(1).astype(np.float64)
    b = (mr > 0).sum(1).astype(np.float64)
    if a.sum() < 500 or b.sum() < 500:
        return None
    a -= a.mean(); b -= b.mean()
    best, arg = -np.inf, 0
    sc = {}
    for s in range(-6, 7):
        v = float(np.dot(a[max(0, s):len(a) + min(0, s)], b[max(0, -s):len(b) + min(0, -s)]))
        sc[s] = v
        if v > best:
            best, arg = v, s
    if -6 < arg < 6:
        y0, y1, y2 = sc[arg - 1], sc[arg], sc[arg + 1]
        den = y0 - 2 * y1 + y2
        return arg + (0.5 * (y0 - y2) / den if den != 0 else 0.0)
    return float(arg)


def reference_pass(bag_dir: Path, calib_dir: Path) -> tuple[float, int]:
    """Single pass: every message read, each image decoded once, rectified, thresholded, Canny +
    Hough, mask PNG and rectified JPEG encoded. Returns (seconds, stereo frames)."""
    from dvrkds.bags import open_bag
    from dvrkds.bags.records import decode_image, image_record
    from dvrkds.camera import read_ros_stereo

    calib = read_ros_stereo(calib_dir)
    maps = {s: calib.rectification_maps(s, cv2.CV_16SC2) for s in ("left", "right")}
    k5 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    t = time.perf_counter()
    n = 0
    with open_bag(bag_dir) as bag:
        for topic, _, msg in bag.iter_messages():
            if "image" not in topic:
                continue
            side = "left" if "/left/" in topic else "right"
            img = decode_image(image_record(msg))
            rect = cv2.remap(img, *maps[side], cv2.INTER_LINEAR)
            m = cv2.inRange(cv2.cvtColor(rect, cv2.COLOR_BGR2HSV), (0, 0, 1), (180, 60, 255))
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k5)
            cv2.HoughLines(cv2.Canny(m, 50, 150), 1, math.pi / 180, 20)
            cv2.imencode(".png", m)
            cv2.imencode(".jpg", rect, [cv2.IMWRITE_JPEG_QUALITY, 95])
            n += 1
    return time.perf_counter() - t, n // 2


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trajectories", "-n", type=int, default=1)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--novel", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument("--speed-duration", type=float, default=60.0,
                    help="also time the stages on one trajectory this long (s); 0: skip")
    ap.add_argument("--keep", type=Path, default=None, help="workspace folder to keep (default: a temporary one)")
    ap.add_argument("--scenarios", action="append", default=None,
                    help="scenarios to simulate (repeat; 'hard' for the hard ones; default: dvrkds simulate's)")
    ap.add_argument("--set", "-S", action="append", default=[], metavar="KEY=VALUE",
                    help="a params.yaml override for every stage run (repeat), e.g. segment.prior=true")
    args = ap.parse_args()
    ws = args.keep or Path(tempfile.mkdtemp(prefix="dvrkds-measure-a-"))
    ws.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}")
    dv = str(Path(sys.executable).parent / "dvrkds")
    print(f"workspace {ws}")
    sim_s = sh([dv, "simulate", "data/raw", "-n", str(args.trajectories), "--duration", str(args.duration), "--novel",
                str(args.novel), "-j", str(args.jobs), "--seed", str(args.seed), "--calib-out", "calib"]
               + [x for s in (args.scenarios or []) for x in ("--scenarios", s)], ws, env)
    spec = yaml.safe_load((MAIN / "stages.yaml").read_text())
    spec["stages"] = {k: v for k, v in spec["stages"].items() if k in STAGES}
    (ws / "stages.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    shutil.copy(MAIN / "params.yaml", ws / "params.yaml")
    if not (ws / "pipeline").exists():
        (ws / "pipeline").symlink_to(MAIN / "pipeline")
    times = {}
    overrides = [x for kv in args.set for x in ("-S", kv)]
    for st in STAGES:
        times[st] = sh([dv, "run", st, "-j", str(args.jobs)] + overrides, ws, env)
    records = yaml.safe_load((ws / "data/raw/manifest.yaml").read_text())["trajectories"]
    print(f"campaign: {len(records)} trajectories x {args.duration:g} s (seed {args.seed}, simulated in {sim_s:.0f} s): "
          + ", ".join(f"{r['trajectory']}" for r in records))

    from dvrkds.camera import read_ros_stereo
    from dvrkds.sim.rig import make_rig

    from dataclasses import replace

    from dvrkds.params import Section
    from dvrkds.stages.sync import Settings as SyncSettings, sync_trajectory

    rigs = {"seen": make_rig("seen", args.seed), "novel": make_rig("novel", args.seed + 1)}
    sync_settings = SyncSettings.from_params(Section(yaml.safe_load((ws / "params.yaml").read_text()), ""))
    at_true_lag = Path(tempfile.mkdtemp(prefix="dvrkds-sync-true-lag-"))
    joint_err = {"rot": 0.0, "ins": 0.0}  # sync at the true lag
    auto_err = {"rot": 0.0, "ins": 0.0}  # the pipeline's sync (the lag stage's estimate)
    lag_err_ms, joints_invalid = 0.0, 0

    def joint_errors(fr, truth) -> tuple[float, float]:
        """(rotary rad, insertion m) max |joint - truth measured joint| over the pairs with valid joints."""
        mm = fr.merge(truth, on="stamp_ns", suffixes=("", "_t"))
        mm = mm[mm.joints_valid]
        e = np.abs(np.stack(mm.psm_q) - np.stack(mm.psm_q_measured))
        ee = np.abs(np.stack(mm.ecm_q) - np.stack(mm.ecm_q_measured))
        ej = np.abs(mm.jaw - mm.jaw_measured).to_numpy()
        return (float(max(e[:, [0, 1, 3, 4, 5]].max(), ee[:, [0, 1, 3]].max(), ej.max())),
                float(max(e[:, 2].max(), ee[:, 2].max())))

    pairs_expected = pairs_found = pairs_right = 0
    unmatched_ok = True
    rows_truth, shift_pipe, shift_true = [], [], []
    iou = {}
    ang, rho, det_n, det_ok = [], [], 0, 0
    per_sc: dict[str, dict[str, list]] = {}  # scenario -> shaft-line detections (0/1) and angle errors (deg)
    kp_err = []
    for r in records:
        name = r["trajectory"]
        truth = pq.read_table(ws / "data/raw" / r["truth"]).to_pandas()
        frames = pq.read_table(ws / "data" / "interim" / "sync" / name / "frames.parquet").to_pandas()
        qc = yaml.safe_load((ws / "data" / "interim" / "sync" / name / "qc.json").read_text())
        both = truth[(truth.left_frame_index >= 0) & (truth.right_frame_index >= 0)]
        m = frames.merge(truth, on="stamp_ns", suffixes=("", "_t"))
        pairs_expected += len(both)
        pairs_found += len(frames)
        pairs_right += int(((m.left_frame_index == m.left_frame_index_t) & (m.right_frame_index == m.right_frame_index_t)).sum())
        unmatched_ok &= qc["unmatched_left"] == int(((truth.left_frame_index >= 0) & (truth.right_frame_index < 0)).sum())
        unmatched_ok &= qc["unmatched_right"] == int(((truth.right_frame_index >= 0) & (truth.left_frame_index < 0)).sum())
        true_lag = float(pq.read_schema(ws / "data/raw" / r["truth"]).metadata[b"video_lag_ms"])
        lag_err_ms = max(lag_err_ms, abs(float(qc["video_lag_ms"]) - true_lag))
        joints_invalid += int((~frames.joints_valid).sum())
        a = joint_errors(frames, truth)
        auto_err = {"rot": max(auto_err["rot"], a[0]), "ins": max(auto_err["ins"], a[1])}
        sync_trajectory(ws / "data/interim/ingest" / name, None, at_true_lag / name, replace(sync_settings, lag_ms=true_lag))
        b = joint_errors(pq.read_table(at_true_lag / name / "frames.parquet").to_pandas(), truth)
        joint_err = {"rot": max(joint_err["rot"], b[0]), "ins": max(joint_err["ins"], b[1])}

        # rectification, truth-based
        true_cam = rigs[r["configuration"]].camera_true
        calib = read_ros_stereo(ws / "calib" / r["calibration"])
        kl = np.stack(m.keypoints_left_true).reshape(-1, 2)
        kr = np.stack(m.keypoints_right_true).reshape(-1, 2)
        vis = np.all((kl > 0) & (kl < [639, 479]) & (kr > 0) & (kr < [639, 479]), axis=1)
        yl = calib.rectify_points(true_cam.distort_points(kl[vis], "left"), "left")[:, 1]
        yr = calib.rectify_points(true_cam.distort_points(kr[vis], "right"), "right")[:, 1]
        rows_truth += list(np.abs(yl - yr))

        masks = pq.read_table(ws / "data" / "interim" / "segment" / name / "masks.parquet").to_pandas()
        feats = pq.read_table(ws / "data" / "interim" / "features" / name / "features.parquet").to_pandas()
        mm = m.merge(masks, on="pair_index").merge(feats, on="pair_index")
        ious = []
        for _, row in mm.iterrows():
            dec = {k: cv2.imdecode(np.frombuffer(row[k], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
                   for k in ("mask_left", "mask_right", "mask_left_true", "mask_right_true")}
            for s in ("left", "right"):
                p, t = dec[f"mask_{s}"], dec[f"mask_{s}_true"]
                u = (p | t).sum()
                if u:
                    ious.append((p & t).sum() / u)
            v = vertical_shift(dec["mask_left"], dec["mask_right"])
            vt = vertical_shift(dec["mask_left_true"], dec["mask_right_true"])
            if v is not None and vt is not None:
                shift_pipe.append(abs(v)); shift_true.append(abs(vt))
            for s in ("left", "right"):
                kp = np.asarray(row[f"keypoints_{s}_true"]).reshape(6, 2)
                if shaft_visible_px(kp) > 50:
                    det_n += 1
                    sc = per_sc.setdefault(r["scenario"], {"det": [], "ang": []})
                    sc["det"].append(int(bool(row[f"lines_valid_{s}"])))
                    if row[f"lines_valid_{s}"]:
                        det_ok += 1
                        tl = np.asarray(row[f"lines_{s}_true"]).reshape(2, 2)
                        tl = np.stack([line_in_calibration(e, true_cam, calib, s) for e in tl]).reshape(-1)
                        a0, a1, r0, r1 = line_errors(np.asarray(row[f"lines_{s}"]), tl)
                        ang += [math.degrees(a0), math.degrees(a1)]
                        sc["ang"] += [math.degrees(a0), math.degrees(a1)]
                        rho += [r0, r1]
                est = np.asarray(row[f"keypoints_{s}"]).reshape(6, 2)
                conf = np.asarray(row[f"keypoint_conf_{s}"])
                d = np.linalg.norm(est - kp, axis=1)
                kp_err += list(d[conf > 0])
        iou.setdefault(r["scenario"], []).append(float(np.mean(ious)))

    # speed: the campaign above (short trajectories: start-up heavy), and one longer trajectory
    first = records[0]
    ref_s, ref_frames = reference_pass(ws / "data/raw" / first["bag"], ws / "calib" / first["calibration"])
    total_frames = sum(len(pq.read_table(ws / "data" / "interim" / "sync" / r["trajectory"] / "frames.parquet", columns=["pair_index"]))
                       for r in records)
    pipe_s = sum(times.values())
    long = None
    if args.speed_duration > 0:
        sp = ws / "speed"
        sp.mkdir(exist_ok=True)
        # simulated with -j 1: one trajectory with -j 2 uses the simulator's per-frame fork pool,
        # which was seen to hang (futex wait) on a loaded machine
        sh([dv, "simulate", "data/raw", "-n", "1", "--duration", str(args.speed_duration), "--scenarios", "tissue", "--novel", "0",
            "-j", "1", "--seed", str(args.seed + 1), "--calib-out", "calib"], sp, env)
        shutil.copy(ws / "stages.yaml", sp / "stages.yaml")
        shutil.copy(ws / "params.yaml", sp / "params.yaml")
        (sp / "pipeline").symlink_to(MAIN / "pipeline")
        lt = {st: sh([dv, "run", st, "-j", str(args.jobs)] + overrides, sp, env) for st in STAGES}
        rec = yaml.safe_load((sp / "data/raw/manifest.yaml").read_text())["trajectories"][0]
        n_long = len(pq.read_table(sp / "data" / "interim" / "sync" / rec["trajectory"] / "frames.parquet", columns=["pair_index"]))
        lref_s, lref_frames = reference_pass(sp / "data/raw" / rec["bag"], sp / "calib" / rec["calibration"])
        long = (lt, n_long, lref_s, lref_frames)

    def line(label, value, target, ok):
        print(f"  {label:<58} {value:<26} target {target:<18} {'MET' if ok else 'NOT MET'}")

    print("figures (measured | target):")
    line("sync (at the true lag): max joint error, rotary (rad)", f"{joint_err['rot']:.2e}", "<= 1e-4", joint_err["rot"] <= 1e-4)
    line("sync (at the true lag): max joint error, insertion (m)", f"{joint_err['ins']:.2e}", "<= 1e-5", joint_err["ins"] <= 1e-5)
    print(f"  lag: max |applied - true| {lag_err_ms:.1f} ms; with it the joint error is {auto_err['rot']:.2e} rad / "
          f"{auto_err['ins']:.2e} m; pairs with joints_valid false: {joints_invalid}")
    line("sync: pairs present in both streams matched", f"{pairs_right}/{pairs_expected} (found {pairs_found})", "all",
         pairs_right == pairs_expected == pairs_found)
    line("sync: unmatched frames counted in QC = dropped partners", str(unmatched_ok), "yes", unmatched_ok)
    rt = np.array(rows_truth)
    line("rectify (truth-based): |y_left - y_right| max (px)", f"{rt.max():.3f} (median {np.median(rt):.3f})", "<= 0.5", rt.max() <= 0.5)
    sp, st_ = np.array(shift_pipe), np.array(shift_true)
    line("rectify (image-based): mask row-profile shift, median (px)", f"{np.median(sp):.3f} (truth masks {np.median(st_):.3f})",
         "<= 0.5", np.median(sp) <= 0.5)
    for sc, v in iou.items():
        line(f"segment: IoU hsv vs true masks, {sc}", f"{np.mean(v):.3f}", ">= 0.90", np.mean(v) >= 0.90)
    a, rr = np.array(ang), np.array(rho)
    line("features: median shaft-line angle error (deg)", f"{np.median(a):.3f} (p90 {np.percentile(a, 90):.2f})", "<= 0.5", np.median(a) <= 0.5)
    line("features: median shaft-line rho error (px)", f"{np.median(rr):.3f} (p90 {np.percentile(rr, 90):.2f})", "<= 2", np.median(rr) <= 2)
    rate = det_ok / max(det_n, 1)
    line("features: detection rate, shaft visible > 50 px", f"{100 * rate:.1f} % of {det_n}", ">= 95 %", rate >= 0.95)
    for name, sc in per_sc.items():
        d, a_ = np.array(sc["det"]), np.array(sc["ang"])
        med = f", median angle error {np.median(a_):.2f} deg" if len(a_) else ""
        print(f"  {'features: ' + name + ': detection rate':<58} {100 * d.mean():.1f} % of {len(d)}{med}")
    ke = np.array(kp_err)
    print(f"  {'features: rectified DLC keypoints vs truth, median (px)':<58} {np.median(ke):.2f} (p90 {np.percentile(ke, 90):.2f})"
          "   informational (DLC noise 1-3 px)")
    print("speed (this machine, same run; wall times of `dvrkds run <stage> -j N`, process start-up included):")
    fps, ref_fps = total_frames / pipe_s, ref_frames / ref_s
    print(f"  campaign above: {total_frames} stereo frames in {pipe_s:.1f} s = {fps:.1f} frames/s; "
          + ", ".join(f"{s} {times[s]:.1f} s" for s in STAGES))
    print(f"  single-pass reference (1 process, {first['trajectory']}): {ref_fps:.1f} frames/s "
          f"({1000 * ref_s / (2 * ref_frames):.1f} ms per image); ratio {fps / ref_fps:.2f}")
    if long is not None:
        lt, n_long, lref_s, lref_frames = long
        ls = sum(lt.values())
        lfps, lref = n_long / ls, lref_frames / lref_s
        print(f"  one {args.speed_duration:g} s trajectory: {n_long} stereo frames in {ls:.1f} s = {lfps:.1f} frames/s; "
              + ", ".join(f"{s} {lt[s]:.1f} s" for s in STAGES))
        print(f"  single-pass reference on it: {lref:.1f} frames/s ({1000 * lref_s / (2 * lref_frames):.1f} ms per image); "
              f"ratio {lfps / lref:.2f}   (target >= 0.5, for ingest..shards)")
        print(f"  ingest..features on the {args.speed_duration:g} s trajectory: {ls:.1f} s "
              f"(target for ingest..shards: a 60 s trajectory in <= 30 s on 2 cores)")
    shutil.rmtree(at_true_lag, ignore_errors=True)
    if args.keep is None:
        shutil.rmtree(ws, ignore_errors=True)


if __name__ == "__main__":
    main()
