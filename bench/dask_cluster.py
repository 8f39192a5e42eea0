"""Per-item stage work on a Dask cluster (issue 30) against the local process pool, side by side in one run.

1. Scheduling overhead: N no-op items through `StageContext.map_items`, on the local pool (`-j 2`) and as
   tasks on a `local:2` LocalCluster (started before the clock starts); ms per item for each, and the
   seconds a run spends starting and closing that cluster.
2. The same small campaign (`dvrkds simulate`, copied into a fresh workspace for each run) through
   `dvrkds run TARGET -j 2` and `dvrkds run TARGET -j 2 --scheduler local:2` (the cluster's start
   included), in `--rounds` rounds of alternating order (pool, cluster; cluster, pool; ...) so that a
   drift in the machine's load falls on both: wall time of each and the ratio of the sums (target:
   within 10 %), and whether the first pair's outputs are the same bytes, or the same Parquet table
   contents where only the file bytes differ.
3. On paper: 500 hours of recordings on 10 nodes of 16 cores, from the measured cost per recorded second,
   the overhead per task and the bytes written per recorded second, with the assumptions printed.

Run: .venv/bin/python bench/dask_cluster.py [--trajectories 2] [--duration 20] [--scenarios plain tissue] [--items 200]
[--rounds 1] (a smoke run: --trajectories 1 --duration 2 --scenarios plain --items 20 --target sync; a single
item per stage runs inline under -j, so a campaign of one trajectory overstates the cluster's cost)
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "from dvrkds.cli import main; main()"]
PER_ITEM_STAGES = 7  # ingest, lag, sync, rectify, segment, features, labels


def _noop(item):
    return item.name


def overhead(n: int) -> tuple[float, float, float]:
    """(ms per item on the local pool with 2 processes, ms per item as tasks on a local:2 cluster, seconds
    to start and close that cluster)."""
    from dvrkds.engine.context import ItemContext, StageContext
    from dvrkds.engine.workers import open_scheduler

    with tempfile.TemporaryDirectory(prefix="dvrkds-bench-dask-") as tmp:
        items = [ItemContext(f"i{k}", root=tmp) for k in range(n)]
        t0 = time.perf_counter()
        StageContext(root=Path(tmp), stage="noop", jobs=2, items=items).map_items(_noop)
        pool_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        with open_scheduler("local:2") as address:
            start_s = time.perf_counter() - t0
            ctx = StageContext(root=Path(tmp), stage="noop", items=items, scheduler=address, run_dir=tmp)
            ctx.map_items(_noop)  # warm: the workers' first task imports what run_logged needs
            ctx.run_dir = str(Path(tmp) / "timed")
            t0 = time.perf_counter()
            ctx.map_items(_noop)
            cluster_s = time.perf_counter() - t0
            t0 = time.perf_counter()
        start_s += time.perf_counter() - t0
    return pool_s * 1000 / n, cluster_s * 1000 / n, start_s


def compare(ws_a: Path, ws_b: Path) -> tuple[int, int, list[str]]:
    """(files under data/ with the same bytes, Parquet files with the same table contents only, files that
    differ); each workspace's own path, which some files record, is masked."""
    import pyarrow.parquet as pq

    a, b = ws_a / "data", ws_b / "data"
    same = table_same = 0
    differ = []
    for fa in sorted(p for p in a.rglob("*") if p.is_file() and "logs" not in p.parts):
        rel = fa.relative_to(a)
        fb = b / rel
        if fb.is_file() and fa.read_bytes().replace(str(ws_a).encode(), b"WS") == fb.read_bytes().replace(str(ws_b).encode(), b"WS"):
            same += 1
        elif fb.is_file() and fa.suffix == ".parquet" and pq.read_table(fa).equals(pq.read_table(fb)):
            table_same += 1
        else:
            differ.append(str(rel))
    differ += [str(p.relative_to(b)) for p in b.rglob("*") if p.is_file() and "logs" not in p.parts
               and not (a / p.relative_to(b)).exists()]
    return same, table_same, differ


def timed_run(ws: Path, target: str, extra: list[str]) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(CLI + ["run", target, "-j", "2", *extra], cwd=ws, capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout[-3000:], r.stderr[-3000:])
        raise SystemExit(r.returncode)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trajectories", type=int, default=2, help="per scenario")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--scenarios", nargs="+", default=["plain", "tissue"])
    parser.add_argument("--items", type=int, default=200, help="no-op items for the overhead")
    parser.add_argument("--target", default="shards")
    parser.add_argument("--rounds", type=int, default=1, help="pairs of timed runs, in alternating order")
    parser.add_argument("--keep", action="store_true", help="keep the workspaces")
    args = parser.parse_args()

    with contextlib.redirect_stdout(io.StringIO()):  # the items' progress lines
        pool_ms, cluster_ms, start_s = overhead(args.items)
    print(f"{'figure':<58} {'value':>10}")
    print(f"{'no-op item, local pool -j 2 (ms per item)':<58} {pool_ms:10.2f}")
    print(f"{'no-op item, Dask local:2 (ms per item)':<58} {cluster_ms:10.2f}")
    print(f"{'start and close of a local:2 cluster, once per run (s)':<58} {start_s:10.2f}")

    base = Path(tempfile.mkdtemp(prefix="dvrkds-bench-dask-"))
    try:
        fresh = base / "fresh"
        fresh.mkdir()
        for f in ("stages.yaml", "params.yaml"):
            shutil.copy(ROOT / f, fresh / f)
        shutil.copytree(ROOT / "pipeline", fresh / "pipeline")
        scenarios = [arg for name in args.scenarios for arg in ("--scenarios", name)]  # the option repeats
        subprocess.run(CLI + ["simulate", "data/raw", "-n", str(args.trajectories), "--novel", "0", *scenarios,
                              "--duration", str(args.duration), "-j", "2", "--calib-out", "calib"],
                       cwd=fresh, check=True, capture_output=True)
        count = args.trajectories * len(args.scenarios)
        recorded_s = count * args.duration
        times: dict[str, list[float]] = {"pool": [], "cluster": []}
        for k in range(args.rounds):
            for kind in ("pool", "cluster")[:: 1 if k % 2 == 0 else -1]:
                ws = base / f"{kind}{k}"
                shutil.copytree(fresh, ws, symlinks=True)
                times[kind].append(timed_run(ws, args.target, ["--scheduler", "local:2"] if kind == "cluster" else []))
        ws_pool, ws_cluster = base / "pool0", base / "cluster0"
        same, table_same, differ = compare(ws_pool, ws_cluster)
        sizes = [(p.stat().st_size, "raw" in p.parts) for p in (ws_pool / "data").rglob("*") if p.is_file()]
        written, raw = sum(n for n, r in sizes if not r), sum(n for n, r in sizes if r)
        pool_s, cluster_s = sum(times["pool"]) / args.rounds, sum(times["cluster"]) / args.rounds
        print(f"campaign: {count} trajectories x {args.duration:g} s, dvrkds run {args.target}, {args.rounds} round(s)")
        print(f"{'wall time, -j 2 (s, mean)':<58} {pool_s:10.1f}  " + " ".join(f"{t:.1f}" for t in times["pool"]))
        print(f"{'wall time, -j 2 --scheduler local:2 (s, mean)':<58} {cluster_s:10.1f}  "
              + " ".join(f"{t:.1f}" for t in times["cluster"]))
        print(f"{'ratio cluster / pool (target <= 1.10)':<58} {cluster_s / pool_s:10.2f}  "
              + " ".join(f"{c / p:.2f}" for p, c in zip(times["pool"], times["cluster"])))
        print(f"outputs: {same} files the same bytes, {table_same} Parquet files the same table contents only, "
              f"{len(differ)} different" + (f": {', '.join(differ[:10])}" if differ else ""))

        # -- on paper ----------------------------------------------------------------------------
        core_s = pool_s * 2 / recorded_s  # core-seconds per recorded second (both cores busy)
        bytes_per_s, raw_per_s = written / recorded_s, raw / recorded_s
        hours, nodes, cores, node_bw, nfs_bw = 500, 10, 16, 1.0e9, 2.0e9
        total_s = hours * 3600
        tasks = total_s / 60 * PER_ITEM_STAGES  # 60 s trajectories
        compute = core_s * total_s / (nodes * cores)
        io_s = (bytes_per_s * 2 + raw_per_s) * total_s / min(nodes * node_bw, nfs_bw)
        sched = tasks * cluster_ms / 1000 / (nodes * cores)
        print("projection: 500 h of recordings on 10 nodes x 16 cores, assuming: 60 s trajectories; the per-item "
              f"stages are {core_s:.2f} core-s per recorded s (2 x the -j 2 wall time here, start-ups and the aggregate "
              "stages included, per recorded s) and scale linearly over cores; "
              f"{raw_per_s / 1e6:.1f} MB of bags read and {bytes_per_s / 1e6:.1f} MB written per recorded s, each "
              f"written byte read once more, over NFS of {nfs_bw / 1e9:g} GB/s aggregate ({node_bw / 1e9:g} GB/s per "
              "node); the measured no-op task overhead spread over all cores; split and shards, which run on the "
              "engine's machine, not projected")
        print(f"{'  compute (h)':<58} {compute / 3600:10.1f}")
        print(f"{'  I/O at the NFS bound (h)':<58} {io_s / 3600:10.1f}")
        print(f"{'  task overhead (h)':<58} {sched / 3600:10.2f}")
        print(f"{'  projected wall time, max(compute, I/O) + overhead (h)':<58} {(max(compute, io_s) + sched) / 3600:10.1f}")
    finally:
        if args.keep:
            print(f"workspaces kept: {base}")
        else:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
