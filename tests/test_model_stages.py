"""The train and evaluate stages end to end through `dvrkds run evaluate` on a tiny simulated
campaign (2 scenarios x 2 trajectories + 2 novel, 1 s each) with tiny settings (`-S`): the model
files load, the predictions are what the shards say (the uncorrected method is the shards'
T_cam_eef_obs), the metrics recomputed from the prediction files and the shards' ground truth
agree with metrics.json, and every table and plot is written."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from test_labels_common import ROOT, campaign_workspace, run_dvrkds, simulate

SETTINGS = [
    "train.model={image_width: 48, image_height: 36, patch: 12, dim: 32, depth: 1, heads: 2, mlp_hidden: 32, fusion_hidden: 32, dropout: 0.0}",
    "train.pretrain.epochs=1", "train.pretrain.samples=64", "train.pretrain.val_samples=32", "train.pretrain.scenes=2",
    "train.pretrain.freeze_k_epochs=0", "train.pretrain.patience=1",
    "train.finetune.epochs=2",
    "train.fewshot.trajectories=1", "train.fewshot.epochs=1", "train.fewshot.patience=1",
    "train.methods=[scratch_mono, finetuned, novel_fewshot]",
    "train.batch_size=16",
    "train.compile=false",  # tests/test_render.py checks the compiled silhouettes equal the eager ones
    "evaluate.speed={warmup: 2, frames: 6, gd_frames: 3}",
    "evaluate.gradient_descent.max_iterations=5",
]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    out = tmp_path_factory.mktemp("model_stages")
    raw, calib = simulate(out / "campaign", trajectories=2, duration=1.0, novel=2, scenarios=("plain", "tissue"), seed=5, jobs=2)
    ws = campaign_workspace(out / "ws", raw, calib)
    args = ["run", "evaluate", "-j", "2"]
    for s in SETTINGS:
        args += ["-S", s]
    r = run_dvrkds(ws, *args)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:] + (ws / "data/logs/train.log").read_text()[-3000:]
    return ws


def test_models_are_written_and_load(workspace):
    from dvrkds.correction.checkpoint import load_model, read_config

    for method in ("scratch_mono", "finetuned", "novel_fewshot"):
        model = load_model(workspace / "data/models" / method)
        cfg = read_config(workspace / "data/models" / method)
        assert model.cfg.image_width == 48 and model.cfg.depth == 1
        assert model.cfg.stereo == (method != "scratch_mono")
        phases = cfg["curves"]
        assert "finetune" in phases or "fewshot" in phases
        assert np.isfinite(cfg["best_validation_loss"])
    assert "pretrain" in read_config(workspace / "data/models/finetuned")["curves"]
    few = read_config(workspace / "data/models/novel_fewshot")
    assert len(few["adapted_on"]) == 1 and few["evaluate_on"] and set(few["adapted_on"]).isdisjoint(few["evaluate_on"])


def _shards(ws, split):
    from dvrkds.dataset import ShardReader

    r = ShardReader(ws / "data/shards", split=split)
    cols = ["trajectory", "frame_index", "T_cam_eef_obs", "T_cam_eef_gt", "gt_valid"]
    parts = list(r.iter_batches(10_000, cols))
    return {k: np.concatenate([p[k] for p in parts]) for k in cols}


def test_predictions_match_the_shards_and_the_metrics(workspace):
    reports = workspace / "data/reports"
    truth = _shards(workspace, "test")
    files = sorted(p.stem for p in (reports / "predictions/test").glob("*.parquet"))
    assert files == ["finetuned", "finetuned_filtered", "gradient_descent", "gradient_descent_correction",
                     "gradient_descent_filtered", "scratch_mono", "uncorrected"]
    metrics = json.loads((reports / "metrics.json").read_text())["test"]
    for method in files:
        t = pq.read_table(reports / "predictions/test" / f"{method}.parquet")
        assert t.column_names == ["trajectory", "stamp_ns", "frame_index", "T_cam_eef_hat", "jaw_hat", "iterations"]
        assert t.num_rows == len(truth["trajectory"])
        T = np.array(t.column("T_cam_eef_hat").to_pylist()).reshape(-1, 4, 4)
        traj = np.array(t.column("trajectory").to_pylist())
        assert (traj == truth["trajectory"].astype(str)).all() and (t.column("frame_index").to_numpy() == truth["frame_index"]).all()
        iters = t.column("iterations").to_numpy()
        if method == "uncorrected":
            np.testing.assert_allclose(T, truth["T_cam_eef_obs"], atol=1e-12)
            assert (iters == 0).all()
        elif method.startswith("gradient_descent"):
            assert (iters >= 0).all() and (iters <= 5).all()  # (a tiny model's validation loss: often met at the start)
        else:
            assert (iters == 1).all()
        # the Euclidean RMSE per trajectory, recomputed from the files alone
        for rec in metrics[method]:
            keep = (traj == rec["trajectory"]) & truth["gt_valid"].astype(bool)
            d = (T[keep, :3, 3] - truth["T_cam_eef_gt"][keep, :3, 3]) * 1000.0
            assert rec["rmse_euclidean"] == pytest.approx(float(np.sqrt((d ** 2).sum(1).mean())), rel=1e-9)


def test_the_filtered_rows_carry_a_smoother_correction_of_the_same_frames(workspace):
    """finetuned_filtered is finetuned's correction (T_hat - T_obs, position) smoothed along each
    trajectory: its frame-to-frame change is smaller, and it stays near finetuned's mean correction."""
    pred = workspace / "data/reports/predictions/test"
    truth = _shards(workspace, "test")

    def correction(method):
        t = pq.read_table(pred / f"{method}.parquet")
        T = np.array(t.column("T_cam_eef_hat").to_pylist()).reshape(-1, 4, 4)
        return (T[:, :3, 3] - truth["T_cam_eef_obs"][:, :3, 3]) * 1000.0

    raw, smooth = correction("finetuned"), correction("finetuned_filtered")
    for name in np.unique(truth["trajectory"]):
        rows = np.flatnonzero(truth["trajectory"] == name)
        rows = rows[np.argsort(truth["frame_index"][rows])]
        step_raw = np.abs(np.diff(raw[rows], axis=0)).mean()
        step_smooth = np.abs(np.diff(smooth[rows], axis=0)).mean()
        assert step_smooth < 0.8 * step_raw
        assert np.abs(smooth[rows].mean(0) - raw[rows].mean(0)).max() < 3 * raw[rows].std(0).max() + 1e-6


def test_tables_plots_and_targets(workspace):
    reports = workspace / "data/reports"
    for name in ("table1_translation", "table2_rotation", "table_novel", "table3_speed"):
        for ext in ("md", "csv", "json"):
            assert (reports / f"{name}.{ext}").stat().st_size > 0
    md = (reports / "table1_translation.md").read_text()
    assert "| finetuned | RMSE (mm)" in md and "| gradient_descent | Error reduction" in md
    assert "| gradient_descent_correction | RMSE (mm)" in md  # the other warm start, beside the paper's
    speed = json.loads((reports / "table3_speed.json").read_text())["rows"]
    assert {(r["mode"], r["method"]) for r in speed} == {("Mono", "network"), ("Stereo", "network"),
                                                         ("Mono", "gradient descent"), ("Stereo", "gradient descent"),
                                                         ("Stereo", "gradient descent (correction warm start)"),
                                                         ("Stereo", "network + filter")}
    assert all(r["fps_mean"] > 0 for r in speed)
    targets = json.loads((reports / "targets.json").read_text())
    assert len(targets) == 16 and all(t["measured"] is not None for t in targets)
    assert sum(t["met"] is None for t in targets) == 3  # the other warm start's ratios, both filtered: not targets
    for png in ("loss_curves", "test_trajectory", "error_densities", "outlines"):
        assert (reports / "plots" / f"{png}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.stem for p in (reports / "predictions/novel").glob("*.parquet")) == [
        "finetuned", "finetuned_filtered", "gradient_descent", "gradient_descent_correction", "gradient_descent_filtered",
        "novel_fewshot", "novel_fewshot_filtered", "uncorrected"]


def test_train_stage_under_torchrun_with_two_processes(workspace, tmp_path):
    """pipeline/train.py launched by torchrun (2 CPU processes, gloo, DistributedDataParallel),
    through a pretraining epoch with k frozen and a fine-tuning epoch; process 0 writes the model."""
    import subprocess
    import sys

    from dvrkds.correction.checkpoint import load_model, read_config

    ws = tmp_path / "ddp"
    (ws / "data").mkdir(parents=True)
    shutil.copytree(workspace / "data/shards", ws / "data/shards")
    shutil.copytree(ROOT / "pipeline", ws / "pipeline")
    shutil.copy(ROOT / "stages.yaml", ws / "stages.yaml")
    from test_train_common import merged

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["train"] = merged(params["train"], dict(
        model={"image_width": 48, "image_height": 36, "patch": 12, "dim": 32, "depth": 1, "heads": 2, "mlp_hidden": 32,
               "fusion_hidden": 32, "dropout": 0.0},
        methods=["finetuned"], batch_size=8, threads=1, compile=False,
        pretrain={"epochs": 2, "samples": 32, "val_samples": 16, "scenes": 2, "freeze_k_epochs": 1, "patience": 2},
        finetune={"epochs": 1, "patience": 1, "steps": 2}))
    (ws / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    from test_ddp import _free_port

    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
                "--master_port", str(_free_port())]
    r = subprocess.run(torchrun + ["pipeline/train.py"], cwd=ws, capture_output=True, text=True, timeout=300)
    # the root cause is in the failing rank's traceback, which is followed by the launcher's report
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[:6000]
    model = load_model(ws / "data/models/finetuned")
    assert model.cfg.dim == 32
    curves = read_config(ws / "data/models/finetuned")["curves"]
    assert len(curves["pretrain"]["train"]) == 2 and len(curves["finetune"]["train"]) == 1


def test_the_other_warm_start_names_its_rows_and_a_bad_one_is_refused(workspace, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws, symlinks=True)
    base = [a for s in SETTINGS if not s.startswith("evaluate.gradient_descent") for a in ("-S", s)]
    r = run_dvrkds(ws, "run", "evaluate", "-j", "2", *base,
                   "-S", "evaluate.gradient_descent.max_iterations=5", "-S", "evaluate.gradient_descent.warm_start=correction")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    speed = json.loads((ws / "data/reports/table3_speed.json").read_text())["rows"]
    names = [(s["mode"], s["method"]) for s in speed]
    assert len(set(names)) == len(names)  # one row per mode and method
    assert ("Stereo", "gradient descent") in names and ("Stereo", "gradient descent (estimate warm start)") in names
    assert "warm-started from the previous estimate" in json.dumps(json.loads((ws / "data/reports/targets.json").read_text()))
    assert (ws / "data/reports/predictions/test/gradient_descent_estimate.parquet").is_file()
    assert "| gradient_descent_estimate | RMSE (mm)" in (ws / "data/reports/table1_translation.md").read_text()
    r = run_dvrkds(ws, "run", "evaluate", "-j", "2", *base,
                   "-S", "evaluate.gradient_descent.max_iterations=5", "-S", "evaluate.gradient_descent.warm_start=previous")
    assert r.returncode != 0
    assert "evaluate.gradient_descent.warm_start: 'previous' is not one of correction, estimate" in r.stdout + r.stderr


def test_the_other_warm_start_can_be_left_out(workspace, tmp_path):
    """other_warm_start: false (the full benchmark's setting) runs the baseline from its own warm
    start only: no gradient_descent_correction prediction, accuracy row, speed row or ratio."""
    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws, symlinks=True)
    shutil.rmtree(ws / "data/reports")
    base = [a for s in SETTINGS if not s.startswith("evaluate.gradient_descent") for a in ("-S", s)]
    r = run_dvrkds(ws, "run", "evaluate", "-j", "2", *base,
                   "-S", "evaluate.gradient_descent.max_iterations=5", "-S", "evaluate.gradient_descent.other_warm_start=false")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    reports = ws / "data/reports"
    for split in ("test", "novel"):
        names = sorted(p.stem for p in (reports / "predictions" / split).glob("*.parquet"))
        assert "gradient_descent" in names and not any(n.startswith("gradient_descent_c") for n in names)
    assert "gradient_descent_correction" not in (reports / "table1_translation.md").read_text()
    speed = json.loads((reports / "table3_speed.json").read_text())["rows"]
    assert [r["method"] for r in speed if r["mode"] == "Stereo" and r["method"].startswith("gradient")] == ["gradient descent"]
    targets = json.loads((reports / "targets.json").read_text())
    assert len(targets) == 14 and sum(t["met"] is None for t in targets) == 1
    assert not any("warm-started" in t["figure"] for t in targets)
    r = run_dvrkds(ws, "run", "evaluate", "-j", "2", *base,
                   "-S", "evaluate.gradient_descent.max_iterations=5", "-S", "evaluate.gradient_descent.other_warm_start=maybe")
    assert r.returncode != 0
    assert "evaluate.gradient_descent.other_warm_start: 'maybe' is not true or false" in r.stdout + r.stderr


def test_the_stage_pool_refines_each_frame_from_its_own_trajectory(workspace):
    """The evaluate stage spreads gradient descent's trajectories over its -j 2 worker processes;
    each frame of the parquet is what the optimisation gives here, frame after frame along its own
    trajectory from the previous frame's estimate."""
    import torch

    from dvrkds.correction.checkpoint import read_config
    from dvrkds.correction.data import load_frames
    from dvrkds.evaluation.report import from_theta, refine_batch
    from dvrkds.params import Section
    from dvrkds.stages.train import Settings

    log = (workspace / "data/logs/evaluate.log").read_text()
    assert "test: gradient_descent (stereo" in log and "trajectories over 2 worker processes" in log
    s = Settings.from_params(Section(yaml.safe_load((workspace / "params.yaml").read_text()), "")).training
    frames = load_frames(workspace / "data/shards", "test", 48, 36)
    stop = read_config(workspace / "data/models/finetuned")["best_validation_loss"]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a worker: the same sums, so the same stop-loss decisions
    try:
        theta, iters = np.empty((len(frames), 10)), np.zeros(len(frames), np.int64)
        for t in frames.trajectories():
            rows = np.flatnonzero(frames.trajectory == t)
            start = None
            for row in rows[np.argsort(frames.frame_index[rows])]:
                b = frames.batch(np.array([row]), 48, 36)
                r = refine_batch(b, b.theta_obs.double() if start is None else start, True, s.loss, stop, 5, 0.3, s.sigma)
                start = r.theta.detach().double()
                theta[row], iters[row] = start[0].numpy(), int(r.iterations[0])
    finally:
        torch.set_num_threads(threads)
    assert len(frames.trajectories()) >= 2 and iters.max() > 0  # more than one worker's share, and some descent
    t = pq.read_table(workspace / "data/reports/predictions/test/gradient_descent.parquet")
    assert (np.array(t.column("trajectory").to_pylist()) == frames.trajectory).all()
    assert (t.column("iterations").to_numpy() == iters).all()
    np.testing.assert_allclose(np.array(t.column("T_cam_eef_hat").to_pylist()).reshape(-1, 4, 4), from_theta(theta, iters).T,
                               atol=1e-5)


def test_frames_decoded_in_threads_equal_those_decoded_in_one(workspace):
    from dvrkds.correction.data import load_frames

    shards = workspace / "data/shards"
    splits = ["train", "test", "novel"]
    one = load_frames(shards, splits, 48, 36, threads=1)
    pooled = load_frames(shards, splits, 48, 36, threads=3)
    assert len(one.trajectories()) >= 2 and one.masks.max() == 255  # several batches, some instrument
    assert np.array_equal(one.masks, pooled.masks)
    assert np.array_equal(one.frame_index, pooled.frame_index) and (one.trajectory == pooled.trajectory).all()


def test_an_undecodable_mask_names_its_trajectory_and_frame(workspace, tmp_path):
    import pyarrow as pa

    from dvrkds.correction.data import load_frames
    from dvrkds.errors import InputError

    shards = tmp_path / "shards"
    shutil.copytree(workspace / "data/shards", shards)
    path = next(shards.glob("test-*.parquet"))
    t = pq.read_table(path)
    masks = t.column("mask_right").to_pylist()
    masks[5] = b"\x89PNG truncated"
    t = t.set_column(t.schema.get_field_index("mask_right"), t.schema.field("mask_right"),
                     pa.array(masks, t.schema.field("mask_right").type))
    pq.write_table(t, path)
    trajectory, frame = t.column("trajectory")[5].as_py(), t.column("frame_index")[5].as_py()
    with pytest.raises(InputError, match=f"trajectory {trajectory} frame {frame}: mask_right is not a decodable PNG; re-run"):
        load_frames(shards, "test", 48, 36)
