"""`dvrkds simulate OUT`: a synthetic recording campaign as real ROS 2 bags, with hidden truth."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from dvrkds.cli import app


@app.command()
def simulate(
    out: Path = typer.Argument(..., help="Folder for the bags, DLC files, truth and manifest.yaml (e.g. data/raw)."),
    trajectories: int = typer.Option(2, "--trajectories", "-n", help="Trajectories per scenario (seen configuration)."),
    duration: float = typer.Option(8.0, "--duration", help="Seconds per trajectory."),
    scenarios: Optional[list[str]] = typer.Option(
        None, "--scenarios", help="Scenarios (repeat; default all five); 'hard' records the hard ones: hard_tissue, "
                                  "white_drape, two_tools, close_up (docs/simulator.md)."),
    novel: int = typer.Option(2, "--novel", help="Extra trajectories in the novel configuration."),
    storage: str = typer.Option("sqlite3", "--storage", help="sqlite3 or mcap."),
    compressed: bool = typer.Option(True, "--compressed/--raw", help="JPEG CompressedImage (default) or raw bgr8 Image."),
    seed: int = typer.Option(0, "--seed", help="Random seed; a seed gives the same campaign."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Worker processes."),
    scheduler: Optional[str] = typer.Option(
        None, "--scheduler", help="Record the trajectories as tasks on a Dask cluster: local:N or a scheduler "
                                  "address (needs the dask extra of dvrkds; OUT on a file system every worker sees)."),
    calib_out: Optional[Path] = typer.Option(None, "--calib-out", help="Where the calibration sets go (default: the workspace's calib/)."),
    tracker: bool = typer.Option(True, "--tracker/--no-tracker",
                                 help="Record the optical tracker (default), or a rig without one: no /micron/* topics, "
                                      "no tracker.yaml, no ground truth in the labels (the hidden truth.parquet is still written)."),
    video_lag_ms: str = typer.Option("0", "--video-lag-ms",
                                     help="Video lag behind the joints (ms; image stamp minus the joints' stamp of the same "
                                          "instant): a number, or LOW:HIGH to draw one per trajectory uniformly (hidden truth)."),
    suj: bool = typer.Option(False, "--suj/--no-suj",
                             help="Record the setup joints' /SUJ/ECM and /SUJ/PSM1 measured_cp topics and write "
                                  "'registration: suj' in the calibration sets (T_ecm_psm from each bag)."),
    size: str = typer.Option("640x480", "--size", help="Image size WxH, e.g. 1920x1080 (intrinsics scaled, the SD field of view kept)."),
) -> None:
    """Record a simulated campaign: one bag per trajectory, calibration sets, manifest.yaml."""
    from dvrkds.sim.campaign import CampaignConfig, error_report, plan, simulate_campaign
    from dvrkds.sim.scenarios import SCENARIOS
    from dvrkds.engine.progress import ProgressBoard

    cfg = CampaignConfig(trajectories, duration, tuple(scenarios) if scenarios else SCENARIOS, novel, storage,
                         compressed, seed, max(1, jobs), tracker, scheduler, _lag_range(video_lag_ms), suj=suj,
                         size=_size(size))
    specs = plan(cfg)
    calib_dir = calib_out if calib_out is not None else _workspace_root(out) / "calib"
    board = ProgressBoard()
    board.start("simulate", f"{len(specs)} trajectories x {duration:g} s")
    t0 = time.perf_counter()

    def on_progress(done, total, summary):
        board.update("simulate", done, total, summary.trajectory)

    summaries = simulate_campaign(out, calib_dir, cfg, on_progress)
    board.finish("simulate", f"simulate: {len(specs)} trajectories in {time.perf_counter() - t0:.1f} s")
    board.close()
    typer.echo(f"wrote {out}/manifest.yaml and calibration sets under {calib_dir}/")
    for line in error_report(specs, summaries):
        typer.echo(line)


def _lag_range(text: str) -> tuple[float, float]:
    """`--video-lag-ms` as (low, high): "X" -> (X, X), "A:B" -> (A, B)."""
    from dvrkds.errors import InputError

    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2):
        raise InputError(f"--video-lag-ms: need a number of ms or LOW:HIGH, got '{text}'")
    return (values[0], values[-1])


def _size(text: str) -> tuple[int, int]:
    """`--size` WxH as (W, H); the range is checked by plan()."""
    from dvrkds.errors import InputError

    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise InputError(f"--size: need WxH in pixels, e.g. 1920x1080, got '{text}'")
    return int(parts[0]), int(parts[1])


def _workspace_root(out: Path) -> Path:
    """The nearest folder above OUT holding stages.yaml, else the current folder."""
    here = out.resolve()
    for folder in (here, *here.parents):
        if (folder / "stages.yaml").is_file():
            return folder
    return Path.cwd()
