"""Recalibration end to end: editing calib/seen/left.yaml and running `dvrkds run` again re-runs
the lag estimate, rectify and everything downstream for the trajectories of that calibration set only,
leaves ingest alone, and gives a byte-identical split assignment. (The camera is an input of the lag
estimate, so sync and labels follow it where the estimate moved.)"""

from pathlib import Path

import yaml

from test_labels_common import campaign_workspace, run_dvrkds, simulate


def _out_ids(ws: Path, stage: str) -> dict[str, tuple[int, int]]:
    """{trajectory: (inode, mtime_ns)} of each per-item out folder of a stage."""
    base = ws / "data" / "interim" / stage
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in sorted(base.iterdir()) if p.is_dir() and not p.name.startswith(".")}


def test_editing_the_seen_left_calibration_reruns_only_its_trajectories_downstream(tmp_path):
    raw, calib = simulate(tmp_path / "campaign", trajectories=1, duration=1.5, novel=1, scenarios=("plain",), seed=9, jobs=1)
    ws = campaign_workspace(tmp_path / "ws", raw, calib)
    run_dvrkds(ws, "run", "shards", "-j", "2", check=True)
    assert (ws / "data" / "shards" / "meta" / "info.json").is_file()
    before = {s: _out_ids(ws, s) for s in ("ingest", "lag", "sync", "rectify", "segment", "features", "labels")}
    split_before = (ws / "data" / "interim" / "split.yaml").read_bytes()
    seen = {r["trajectory"] for r in yaml.safe_load((ws / "data/raw/manifest.yaml").read_text())["trajectories"] if r["calibration"] == "seen"}
    assert seen == {"plain_000"}

    # a recalibration: a slightly different radial distortion in the left camera
    left = ws / "calib" / "seen" / "left.yaml"
    data = yaml.safe_load(left.read_text())
    data["distortion_coefficients"]["data"][0] += 0.002
    left.write_text(yaml.safe_dump(data, sort_keys=False))

    status = run_dvrkds(ws, "status", check=True).stdout
    assert "calib/seen/left.yaml" in status, status
    r = run_dvrkds(ws, "run", "shards", "-j", "2", check=True)
    after = {s: _out_ids(ws, s) for s in before}
    assert after["ingest"] == before["ingest"], f"ingest re-ran:\n{r.stdout}\n{r.stderr}"
    for stage in ("sync", "labels"):  # the seen trajectories' only where the lag estimate moved
        for name in set(before[stage]) - seen:
            assert after[stage][name] == before[stage][name], f"{stage}/{name} (novel) re-ran"
    for stage in ("lag", "rectify", "segment", "features"):
        for name in before[stage]:
            if name in seen:
                assert after[stage][name] != before[stage][name], f"{stage}/{name} did not re-run"
            else:
                assert after[stage][name] == before[stage][name], f"{stage}/{name} (novel) re-ran"
    assert (ws / "data" / "interim" / "split.yaml").read_bytes() == split_before
    lines = [line for line in run_dvrkds(ws, "status", check=True).stdout.splitlines()
             if line.strip() and line.split()[0] not in ("train", "evaluate")]  # the model stages were not asked for
    assert lines and all("up to date" in line for line in lines), lines
