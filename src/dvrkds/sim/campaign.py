"""A synthetic recording campaign: several trajectories per scenario in the seen configuration,
a few in a novel one, their calibration sets and a manifest, deterministic for a seed."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from dvrkds.errors import InputError
from dvrkds.dataset.manifest import write_manifest
from dvrkds.sim.recorder import RecordingSpec, RecordingSummary, record_trajectory
from dvrkds.sim.rig import make_rig
from dvrkds.camera import DVRK_SD_SIZE
from dvrkds.sim.hard import ALL_SCENARIOS, HARD_SCENARIOS, expand_scenarios
from dvrkds.sim.scenarios import SCENARIOS


@dataclass
class CampaignConfig:
    trajectories: int = 2  # per scenario, seen configuration
    duration: float = 8.0  # seconds per trajectory
    scenarios: tuple[str, ...] = SCENARIOS
    novel: int = 2  # extra trajectories in the novel configuration
    storage: str = "sqlite3"
    compressed: bool = True
    seed: int = 0
    jobs: int = 1
    tracker: bool = True  # False: no tracker topics in the bags and no tracker.yaml in the calibration sets
    scheduler: str | None = None  # local:N or a Dask scheduler's address: one task per trajectory there
    video_lag_ms: tuple[float, float] = (0.0, 0.0)  # each trajectory's video lag drawn uniformly from [low, high] ms
    suj: bool = False  # True: SUJ topics in the bags and `registration: suj` in the calibration sets
    size: tuple[int, int] = DVRK_SD_SIZE  # the endoscope's images (W, H), intrinsics scaled (sim.rig.scale_intrinsics)


def plan(cfg: CampaignConfig) -> list[RecordingSpec]:
    """The campaign's trajectories, in order, each with its own seed."""
    scenarios = expand_scenarios(cfg.scenarios)  # 'hard': every hard scenario (sim.hard)
    for s in scenarios:
        if s not in ALL_SCENARIOS:
            raise InputError(f"unknown scenario '{s}'; choose from {', '.join(SCENARIOS)}, "
                             f"or hard ({', '.join(HARD_SCENARIOS)})")
    check_size(cfg.size)
    if cfg.storage not in ("sqlite3", "mcap"):
        raise InputError(f"--storage must be sqlite3 or mcap, not '{cfg.storage}'")
    if cfg.duration < 1.0:
        raise InputError("--duration must be at least 1 second")
    low, high = cfg.video_lag_ms
    if not (np.isfinite(low) and np.isfinite(high) and low <= high):
        raise InputError(f"--video-lag-ms: need a number or LOW:HIGH with LOW <= HIGH, got {low:g}:{high:g}")
    seeds = np.random.SeedSequence(cfg.seed).spawn(len(scenarios) * cfg.trajectories + cfg.novel)
    specs = []
    k = 0
    for scenario in scenarios:
        for i in range(cfg.trajectories):
            specs.append(RecordingSpec(f"{scenario}_{i:03d}", scenario, "seen", "seen", cfg.duration,
                                       int(seeds[k].generate_state(1)[0]), cfg.storage, cfg.compressed,
                                       tracker=cfg.tracker))
            k += 1
    for i in range(cfg.novel):
        scenario = scenarios[i % len(scenarios)]
        specs.append(RecordingSpec(f"novel_{i:03d}", scenario, "novel", "novel", cfg.duration,
                                   int(seeds[k].generate_state(1)[0]), cfg.storage, cfg.compressed, tracker=cfg.tracker))
        k += 1
    # the lags from their own stream, so a campaign without lag draws exactly what it always did
    lags = np.random.default_rng([cfg.seed, 0x1A6]).uniform(low, high, len(specs)) if high > low else np.full(len(specs), low)
    for spec, lag in zip(specs, lags):
        spec.video_lag_ms = float(lag)
        spec.suj = cfg.suj
    return specs


def check_size(size: tuple[int, int]) -> None:
    """An image size (W, H) the simulator can record: whole numbers from 64 to 8192 px."""
    W, H = size
    if not all(isinstance(x, (int, np.integer)) and 64 <= x <= 8192 for x in (W, H)):
        raise InputError(f"--size: need WxH with W and H whole numbers from 64 to 8192 px (e.g. 1920x1080), got {W}x{H}")


def _rigs(seed: int, size: tuple[int, int] = DVRK_SD_SIZE):
    return {"seen": make_rig("seen", seed, size), "novel": make_rig("novel", seed + 1, size)}


def _record_one(args) -> RecordingSummary:
    spec, seed, out, jobs, size = args
    return record_trajectory(spec, _rigs(seed, size)[spec.configuration], out, jobs=jobs)


def _on_cluster(scheduler: str, args: list[tuple]) -> Iterator[RecordingSummary]:
    """``_record_one`` for each of ``args`` as tasks on a Dask cluster, summaries as they finish; Ctrl-C
    cancels the tasks not yet done."""
    from distributed import Client, as_completed

    from dvrkds.engine.workers import CONNECT_TIMEOUT, open_scheduler

    with open_scheduler(scheduler) as address, Client(address, timeout=CONNECT_TIMEOUT) as client:
        futures = client.map(_record_one, args, pure=False)
        try:
            for fut in as_completed(futures):
                yield fut.result()
        except KeyboardInterrupt:
            client.cancel(futures, force=True)
            raise


def manifest_record(spec: RecordingSpec, summary: RecordingSummary) -> dict:
    return {
        "trajectory": spec.trajectory,
        "scenario": spec.scenario,
        "configuration": spec.configuration,
        "calibration": spec.calib_set,
        "bag": summary.files["bag"],
        "keypoints": {"left": summary.files["keypoints_left"], "right": summary.files["keypoints_right"]},
        "truth": summary.files["truth"],
        "duration_s": spec.duration,
        "seed": spec.seed,
    }


def simulate_campaign(out: Path, calib_out: Path, cfg: CampaignConfig, on_progress=None) -> list[RecordingSummary]:
    """Record the campaign into `out` (bags, DLC files, truth, manifest.yaml) and its calibration
    sets into `calib_out`/seen and `calib_out`/novel (without tracker.yaml when `cfg.tracker` is
    false; the hidden truth is written either way). Trajectories run in `cfg.jobs` processes
    (frames of one trajectory in parallel when there is a single trajectory), or as tasks on the Dask
    cluster `cfg.scheduler` (`out` on a file system every worker sees)."""
    specs = plan(cfg)
    out.mkdir(parents=True, exist_ok=True)
    rigs = _rigs(cfg.seed, cfg.size)
    for name in sorted({s.calib_set for s in specs}):
        rigs[name].write_calibration(calib_out / name)
        if cfg.suj:  # the base-to-base transform from each bag's setup joints
            rigs[name].registration().write_suj(calib_out / name / "registration.yaml")
        if not cfg.tracker:  # (also a tracker.yaml left there by an earlier campaign)
            (calib_out / name / "tracker.yaml").unlink(missing_ok=True)
    summaries: dict[str, RecordingSummary] = {}
    if cfg.scheduler:
        for summary in _on_cluster(cfg.scheduler, [(s, cfg.seed, out, 1, cfg.size) for s in specs]):
            summaries[summary.trajectory] = summary
            if on_progress:
                on_progress(len(summaries), len(specs), summary)
    elif cfg.jobs > 1 and len(specs) > 1:
        import multiprocessing as mp

        # spawn: forking a process whose torch / OpenCV thread pools have started can deadlock
        with ProcessPoolExecutor(max_workers=cfg.jobs, mp_context=mp.get_context("spawn")) as pool:
            for summary in pool.map(_record_one, [(s, cfg.seed, out, 1, cfg.size) for s in specs]):
                summaries[summary.trajectory] = summary
                if on_progress:
                    on_progress(len(summaries), len(specs), summary)
    else:
        for spec in specs:
            summary = record_trajectory(spec, rigs[spec.configuration], out, jobs=cfg.jobs)
            summaries[spec.trajectory] = summary
            if on_progress:
                on_progress(len(summaries), len(specs), summary)
    write_manifest(out / "manifest.yaml", [manifest_record(s, summaries[s.trajectory]) for s in specs])  # checked
    return [summaries[s.trajectory] for s in specs]


def error_report(specs: list[RecordingSpec], summaries: list[RecordingSummary]) -> list[str]:
    """Lines giving the uncorrected hand-eye error per configuration (RMS over all frames)."""
    lines = []
    for config in ("seen", "novel"):
        rows = [(sp, su) for sp, su in zip(specs, summaries) if sp.configuration == config]
        if not rows:
            continue
        frames = np.array([su.frames for _, su in rows], dtype=float)
        xyz = np.array([su.hand_eye_rms_mm for _, su in rows])
        rms = np.sqrt((xyz**2 * frames[:, None]).sum(0) / frames.sum())
        rot = np.sqrt(((np.array([su.rotation_rms_deg for _, su in rows]) ** 2) * frames).sum() / frames.sum())
        lines.append(f"{config}: {len(rows)} trajectories, uncorrected hand-eye error RMS x {rms[0]:.2f} mm, "
                     f"y {rms[1]:.2f} mm, z {rms[2]:.2f} mm, rotation {rot:.2f} deg (paper: about 2 / 12 / 11 mm)")
    return lines
