"""Recording speed of `dvrkds simulate` (issue: simulate): one 60 s stereo trajectory (1800 frame
pairs at 640x480 plus all joint and tracker messages) against the real-time budget of 60 s.

Run: .venv/bin/python bench/simulate.py [--duration 60] [--scenario pegboard] [--jobs 2]
Prints the wall time per scenario asked for, with 1 and with --jobs frame workers side by side.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from dvrkds.sim.recorder import RecordingSpec, record_trajectory
from dvrkds.sim.rig import make_rig
from dvrkds.sim.scenarios import SCENARIOS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--scenario", action="append", choices=SCENARIOS)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--single", action="store_true", help="also time 1 worker")
    args = parser.parse_args()
    rig = make_rig("seen", 0)
    print(f"{'scenario':<14} {'workers':>7} {'frames':>7} {'messages':>9} {'wall s':>8} {'budget s':>9} {'x real time':>12}")
    for scenario in args.scenario or ["pegboard"]:
        for jobs in ([1] if args.single else []) + [args.jobs]:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                s = record_trajectory(RecordingSpec("bench", scenario, "seen", "seen", args.duration, 1), rig, Path(tmp), jobs=jobs)
                wall = time.perf_counter() - t0
            print(f"{scenario:<14} {jobs:>7} {s.frames:>7} {s.messages:>9} {wall:8.1f} {args.duration:9.1f} {args.duration / wall:12.2f}")


if __name__ == "__main__":
    main()
