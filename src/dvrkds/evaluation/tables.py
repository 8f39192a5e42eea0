"""The paper's tables (translation, rotation, speed) as Markdown, CSV and JSON."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

TRANSLATION_COLUMNS = (("X", "x"), ("Y", "y"), ("Z", "z"), ("Euclidean", "euclidean"), ("Norm*", "norm"))
ROTATION_COLUMNS = (("Roll", "roll"), ("Pitch", "pitch"), ("Yaw", "yaw"), ("Geodesic", "geodesic"))
NORM_NOTE = ("*Norm is the paper's norm column: the RMSE between the norms of the predicted and true "
             "position vectors (a range error); Euclidean is the RMSE of the error vector's length.")


def _pm(stat: tuple[float, float] | None) -> str:
    return "-" if stat is None else f"{stat[0]:.2f} ± {stat[1]:.2f}"


def translation_rows(summaries: dict[str, dict[str, tuple[float, float]]]) -> list[list[str]]:
    """Rows [method, metric, X, Y, Z, Euclidean, Norm] from {method: summarize(...) output}."""
    rows = []
    for method, s in summaries.items():
        rows.append([method, "RMSE (mm) ↓"] + [_pm(s.get(f"rmse_{k}")) for _, k in TRANSLATION_COLUMNS])
        rows.append([method, "NRMSE (%) ↓"] + [_pm(s.get(f"nrmse_{k}")) for _, k in TRANSLATION_COLUMNS])
        rows.append([method, "Error reduction (%) ↑"] + [_pm(s.get(f"reduction_rmse_{k}")) for _, k in TRANSLATION_COLUMNS])
    return rows


def rotation_rows(summaries: dict[str, dict[str, tuple[float, float]]]) -> list[list[str]]:
    """Rows [method, Roll, Pitch, Yaw, Geodesic] (RMSE, degrees)."""
    return [[m] + [_pm(s.get(f"rot_rmse_{k}")) for _, k in ROTATION_COLUMNS] for m, s in summaries.items()]


def markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_table(folder: Path, name: str, header: list[str], rows: list[list[str]], data: dict, note: str = "") -> None:
    """folder/name.md, .csv and .json."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.md").write_text(markdown(header, rows) + (f"\n{note}\n" if note else ""), encoding="utf-8")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    (folder / f"{name}.csv").write_text(buf.getvalue(), encoding="utf-8")
    (folder / f"{name}.json").write_text(json.dumps(data, indent=2, sort_keys=True), encoding="utf-8")
