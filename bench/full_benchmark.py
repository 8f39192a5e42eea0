"""The full benchmark of the correction model, timed: the README's two commands (a campaign of
5 scenarios x 10 trajectories x 30 s + 4 novel, then `dvrkds run evaluate` with the benchmark's
settings), run in a workspace that has no campaign yet, against the target of <= 60 minutes.

    python bench/full_benchmark.py                 # in the repository root (data/raw must not exist)
    python bench/full_benchmark.py --print         # only print the two commands

Writes data/reports/benchmark_time.json (seconds of simulate and of each stage as the engine
reports them, the machine) and prints them, with two readings of the 60 minutes: `dvrkds run
evaluate` on the campaign (the issue's wording: its demo-size sentence times `dvrkds run evaluate`
on the demo campaign the same way; simulating the campaign stands in for recording it on the
robot), and simulate plus that run. The stage output goes to the terminal as it comes, and to
data/logs/ as always.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

SIMULATE = ["simulate", "data/raw", "-n", "10", "--duration", "30", "--novel", "4", "-j", "2"]
SETTINGS = [
    "train.pretrain.samples=8192", "train.pretrain.epochs=8", "train.pretrain.patience=3",
    "train.finetune={epochs: 4, patience: 2, steps: 150}",
    "train.fewshot={trajectories: 1, epochs: 3, patience: 2, steps: 100}",
    "evaluate.speed.frames=1800", "evaluate.speed.gd_frames=1800", "evaluate.gradient_descent.other_warm_start=false",
]
RUN = ["run", "evaluate", "-j", "2"] + [a for s in SETTINGS for a in ("-S", s)]
TARGET_S = 3600.0
_DONE = re.compile(r"^done (\S+) in ([0-9.]+) s")


def stage_seconds(lines: list[str]) -> dict[str, float]:
    """{stage: seconds} from the engine's "done <stage> in <s> s" lines, in the order they came."""
    out: dict[str, float] = {}
    for line in lines:
        m = _DONE.match(line.strip())
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


def commands() -> list[str]:
    """The two commands, as the README gives them."""
    return [".venv/bin/dvrkds " + shlex.join(SIMULATE), ".venv/bin/dvrkds " + shlex.join(RUN)]


def _run(args: list[str], root: Path) -> tuple[float, list[str]]:
    exe = Path(sys.executable).parent / "dvrkds"
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(exe), *args], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines = []
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(line)
        lines.append(line)
    if proc.wait() != 0:
        raise SystemExit(f"error: dvrkds {args[0]} {args[1]} failed (exit {proc.returncode}); see its output above and data/logs/")
    return time.perf_counter() - t0, lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workspace", type=Path, default=Path("."))
    ap.add_argument("--print", action="store_true", help="print the two commands and stop")
    args = ap.parse_args()
    if args.print:
        print("\n".join(commands()))
        return
    root = args.workspace.resolve()
    if (root / "data/raw").exists():
        raise SystemExit(f"error: {root / 'data/raw'} exists; the benchmark simulates its own campaign: move data/ away "
                         f"or run it in a fresh clone")
    simulate_s, _ = _run(SIMULATE, root)
    run_s, lines = _run(RUN, root)
    result = summary(simulate_s, run_s, stage_seconds(lines))
    result.update(date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  cpus=os.cpu_count(), machine=platform.processor() or platform.machine())
    (root / "data/reports/benchmark_time.json").write_text(json.dumps(result, indent=1))
    print("\n" + verdict(result))


def summary(simulate_s: float, run_s: float, stages: dict[str, float]) -> dict:
    """The timings against the target, both readings: `run_met` for `dvrkds run evaluate` alone,
    `met` for simulate plus it (`total_s`)."""
    total = simulate_s + run_s
    return {"commands": commands(), "simulate_s": round(simulate_s, 1), "stages_s": stages, "run_s": round(run_s, 1),
            "total_s": round(total, 1), "target_s": TARGET_S, "run_met": run_s <= TARGET_S, "met": total <= TARGET_S}


def verdict(result: dict) -> str:
    """Three lines, in minutes: the parts, then each reading against the target."""
    minutes = lambda s: f"{s / 60:.1f} min"  # noqa: E731
    said = lambda ok: "met" if ok else "NOT met"  # noqa: E731
    stages = ", ".join(f"{k} {v / 60:.1f}" for k, v in result["stages_s"].items())
    return (f"simulate {minutes(result['simulate_s'])}; {stages}\n"
            f"dvrkds run evaluate: {minutes(result['run_s'])} (target <= {result['target_s'] / 60:.0f}): {said(result['run_met'])}\n"
            f"simulate + dvrkds run evaluate: {minutes(result['total_s'])}: {said(result['met'])}")


if __name__ == "__main__":
    main()
