"""Recording speed of `dvrkds simulate` (issue: simulate): one 60 s stereo trajectory (1800 frame
pairs at 640x480 plus all joint and tracker messages) against the real-time budget of 60 s.

Run: .venv/bin/python bench/simulate.py [--duration 60] [--scenario pegboard] [--jobs 2] [--single] [--reuse] [--png-filter]
Prints the wall time per scenario asked for, with 1 (--single) and with --jobs frame workers side by
side; --reuse: also 1 worker with the imager's reuse of the unchanged scene behind the instrument
turned off (StereoImager.reuse_background; it is on in the other rows), and the ratio;
--png-filter: also 1 worker with the truth masks encoded with the PNG encoder's default row filters
(recorder.TRUTH_MASK_PNG: the other rows use none), and the ratio.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2

from dvrkds.sim import recorder
from dvrkds.sim.imaging import StereoImager
from dvrkds.sim.recorder import RecordingSpec, record_trajectory
from dvrkds.sim.rig import make_rig
from dvrkds.sim.scenarios import SCENARIOS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--scenario", action="append", choices=SCENARIOS)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--single", action="store_true", help="also time 1 worker")
    parser.add_argument("--reuse", action="store_true", help="1 worker with and without the background reuse")
    parser.add_argument("--png-filter", action="store_true", help="1 worker with the truth masks' PNG row filters on and off")
    args = parser.parse_args()
    rig = make_rig("seen", 0)
    print(f"{'scenario':<14} {'workers':>7} {'frames':>7} {'messages':>9} {'wall s':>8} {'budget s':>9} {'x real time':>12}")
    for scenario in args.scenario or ["pegboard"]:
        walls = {}
        fast_png = recorder.TRUTH_MASK_PNG
        runs = ([(1, False, False)] if args.reuse else []) + ([(1, True, True)] if args.png_filter else []) \
            + ([(1, True, False)] if args.single or args.reuse or args.png_filter else []) + [(args.jobs, True, False)]
        for jobs, reuse, filtered in runs:
            StereoImager.reuse_background = reuse
            recorder.TRUTH_MASK_PNG = [cv2.IMWRITE_PNG_COMPRESSION, 1] if filtered else fast_png
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                s = record_trajectory(RecordingSpec("bench", scenario, "seen", "seen", args.duration, 1), rig, Path(tmp), jobs=jobs)
                wall = walls[jobs, reuse, filtered] = time.perf_counter() - t0
            label = f"{jobs}" + ("" if reuse else " no reuse") + (" filtered" if filtered else "")
            print(f"{scenario:<14} {label:>7} {s.frames:>7} {s.messages:>9} {wall:8.1f} {args.duration:9.1f} {args.duration / wall:12.2f}")
        StereoImager.reuse_background, recorder.TRUTH_MASK_PNG = True, fast_png
        if args.reuse:
            print(f"{scenario:<14} 1 worker, reuse / no reuse: {walls[1, True, False] / walls[1, False, False]:.3f}")
        if args.png_filter:
            print(f"{scenario:<14} 1 worker, no PNG row filter / filtered: {walls[1, True, False] / walls[1, True, True]:.3f}")


if __name__ == "__main__":
    main()
