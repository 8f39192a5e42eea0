"""`dvrkds correct` from the recording against the evaluate stage's predictions, on a trained model.

    python bench/correct_vs_evaluate.py [--workspace .] [--model finetuned] [--split test] [--limit 3]

In a workspace where `dvrkds run evaluate` ran (the demo's, say), each trajectory of the split is
corrected from its bag (`dvrkds correct NAME --model data/models/MODEL`, into a temporary folder) and
its poses are compared, frame by frame, with data/reports/predictions/SPLIT/MODEL.parquet
(`dvrkds.evaluation.agreement`). The offline path went through the rectify stage's JPEG, the online
one reads the recording's images. Bound (issue 29): median <= 0.1 mm, max <= 0.5 mm.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from dvrkds.evaluation.agreement import agreement


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", type=Path, default=Path("."))
    ap.add_argument("--model", default="finetuned")
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=0, help="at most this many trajectories (0: all)")
    args = ap.parse_args()
    ws = args.workspace.resolve()
    split = yaml.safe_load((ws / "data/interim/split.yaml").read_text())["trajectories"]
    names = sorted(t for t, s in split.items() if s == args.split)[: args.limit or None]
    predictions = ws / "data/reports/predictions" / args.split / f"{args.model}.parquet"
    dvrkds = str(Path(sys.executable).with_name("dvrkds"))
    medians, maxima = [], []
    with tempfile.TemporaryDirectory(prefix="dvrkds-correct-") as tmp:
        for name in names:
            out = Path(tmp) / name
            subprocess.run([dvrkds, "correct", name, "--model", f"data/models/{args.model}", "--out", str(out), "-w", str(ws)],
                           check=True, cwd=ws, stdout=subprocess.DEVNULL)
            a = agreement(out, predictions, name)
            medians.append(a.median_mm)
            maxima.append(a.max_mm)
            print(f"{name:20s} {a.line()}", flush=True)
    print(f"{len(names)} trajectories: median of the medians {np.median(medians):.3f} mm, largest median "
          f"{max(medians):.3f} mm, max {max(maxima):.3f} mm")


if __name__ == "__main__":
    main()
