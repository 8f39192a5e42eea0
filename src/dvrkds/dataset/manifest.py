"""data/raw/manifest.yaml: its schema, its one reader and its writer.

One record per trajectory (docs/data.md, "The manifest"). `read_manifest` checks every record's
fields against `FIELDS` (an unknown field, a wrong type or value is one InputError naming the
trajectory and the field); `bag_path` and `calibration_dir` check the paths a record names, where a
stage reads them, so a bad record fails its own trajectory only. `write_manifest` writes atomically.
(Light on purpose: no pandas, torch or scipy, so a stage importing it starts fast.)
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterable, Optional

import yaml

from dvrkds.dataset.splits import NOVEL_CONFIGURATIONS
from dvrkds.errors import InputError
from dvrkds.files import atomic_write_text, load_yaml

#: the manifest, relative to the workspace root; record paths are relative to its folder
MANIFEST = "data/raw/manifest.yaml"
RAW_DIR = "data/raw"
ARMS = ("PSM1", "PSM2", "PSM3")
TOOLS = ("large_needle_driver_400006", "large_needle_driver_420006")
CONFIGURATIONS = ("seen", *NOVEL_CONFIGURATIONS)
SIDES = ("left", "right")
HEADER = ("# dvrkds recording campaign: one record per trajectory (paths relative to this file).\n"
          "# 'truth' is the simulator's hidden ground truth, for measuring the pipeline; never read by it.\n")


@dataclass(frozen=True)
class Field:
    """One manifest field: its type (`kind`: str | number | int | bool | keypoints), the allowed
    values (`choices`), the default when absent (None: no default), who reads it, what it means."""

    name: str
    kind: str
    default: Any
    read_by: str
    meaning: str
    choices: tuple[str, ...] = ()


FIELDS: tuple[Field, ...] = (
    Field("trajectory", "str", None, "the engine (the item name), every stage",
          "the trajectory's name (unique); each per-item stage writes data/interim/<stage>/<trajectory>/"),
    Field("scenario", "str", None, "split, shards", "the split is stratified by scenario (needed unless novel)"),
    Field("configuration", "str", "seen", "split, shards",
          "seen, or novel / unseen for the generalisation test set", CONFIGURATIONS),
    Field("novel", "bool", False, "split", "true puts the trajectory into the novel split whatever its configuration"),
    Field("calibration", "str", None, "rectify, features, labels, shards", "the calibration set calib/<set>/ (needed)"),
    Field("bag", "str", None, "ingest", "the bag (directory, .db3, .mcap or ROS 1 .bag) inside data/raw (needed)"),
    Field("keypoints", "keypoints", None, "features",
          "{left: F, right: F}: DeepLabCut files in data/raw/<trajectory>/; without them keypoints are NaN"),
    Field("individual", "str", None, "features (later)", "the DeepLabCut individual of the tool in multi-animal files"),
    Field("arm", "str", "PSM1", "ingest", "the PSM holding the tool: its joint topics are read", ARMS),
    Field("tool", "str", "large_needle_driver_400006", "for the record", "the instrument", TOOLS),
    Field("truth", "str", None, "dvrkds demo and bench/ only", "truth.parquet of a simulated trajectory"),
    Field("duration_s", "number", None, "no stage", "the recording's length (s), for the record"),
    Field("seed", "int", None, "no stage", "the simulator's seed of this trajectory"),
)
FIELD_OF = {f.name: f for f in FIELDS}


def _type_error(f: Field, value: Any) -> Optional[str]:
    """Why `value` is not a valid `f`, or None."""
    if f.kind == "keypoints":
        if not isinstance(value, dict):
            return f"expected a mapping {{left: FILE, right: FILE}}, got {type(value).__name__}"
        bad = sorted(str(k) for k in value if k not in SIDES)
        if bad:
            return f"unknown side(s) {', '.join(bad)} (left, right)"
        for side, v in value.items():
            if not isinstance(v, str) or not v.strip():
                return f"{side}: expected a file path relative to data/raw, got {v!r}"
        return None
    ok = {"str": lambda v: isinstance(v, str) and bool(v.strip()),
          "bool": lambda v: isinstance(v, bool),
          "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
          "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)}[f.kind](value)
    if not ok:
        what = {"str": "a non-empty string", "bool": "true or false", "int": "an integer", "number": "a number"}[f.kind]
        return f"expected {what}, got {value!r}"
    if f.choices and value not in f.choices:
        return f"{value!r} is not one of {', '.join(f.choices)}"
    return None


def check_record(record: Any, index: int = 0, source: str = MANIFEST) -> dict:
    """One manifest record (a mapping, or a bare trajectory name) checked against FIELDS; returns it
    as a dict. `index`: its 0-based position (named when the record has no trajectory)."""
    if isinstance(record, str):
        record = {"trajectory": record}
    if not isinstance(record, dict):
        raise InputError(f"{source}: entry {index + 1} is not a mapping (a trajectory record)")
    name = record.get("trajectory")
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"{source}: entry {index + 1}: field 'trajectory' must name the trajectory, got {name!r}")
    for key, value in record.items():
        f = FIELD_OF.get(key) if isinstance(key, str) else None
        if f is None:
            raise InputError(f"{source}: trajectory {name}: unknown field '{key}'; remove it or fix its name "
                             f"(fields: {', '.join(FIELD_OF)})")
        why = _type_error(f, value)
        if why is not None:
            raise InputError(f"{source}: trajectory {name}: field '{key}': {why}")
    return dict(record)


def value(record: dict, name: str) -> Any:
    """A record's field, or the schema's default for it."""
    return record.get(name, FIELD_OF[name].default)


def parse_records(data: Any, source: str = MANIFEST) -> list[dict]:
    """A parsed manifest document ({trajectories: [...]} or a list) -> its checked records."""
    if isinstance(data, dict):
        unknown = sorted(str(k) for k in data if k != "trajectories")
        if unknown:
            raise InputError(f"{source}: unknown top-level key(s) {', '.join(unknown)}; the records go under 'trajectories'")
        data = data.get("trajectories")
    if data is None:
        data = []
    if not isinstance(data, list):
        raise InputError(f"{source}: expected a list of trajectory records under 'trajectories'")
    records = [check_record(r, i, source) for i, r in enumerate(data)]
    seen: set[str] = set()
    for r in records:
        if r["trajectory"] in seen:
            raise InputError(f"{source}: trajectory {r['trajectory']} is listed twice; give each recording its own name")
        seen.add(r["trajectory"])
    return records


def read_manifest(path: Path | str, source: Optional[str] = None) -> list[dict]:
    """data/raw/manifest.yaml -> its trajectory records, each checked against FIELDS. `source` names
    the file in errors (default: the path)."""
    data = load_yaml(path, "register the recordings with `dvrkds add` (dvrkds simulate writes one too)")
    return parse_records(data, source or str(path))


def arm_topics(topics: Any, arm: str) -> Any:
    """A dvrkds.bags.TopicMap with its PSM names (psm, psm_setpoint, jaw, psm_cp, the PSM's SUJ topics) naming `arm` where they
    name a PSM: /PSM1/measured_js -> /PSM2/measured_js (CRTK), /dvrk/PSM1/state_joint_current ->
    /dvrk/PSM2/state_joint_current (dVRK 1.x), and so for any naming that holds /PSM<n>/."""
    if arm not in ARMS:
        raise InputError(f"arm {arm!r} is not one of {', '.join(ARMS)}")
    return replace(topics, **{role: re.sub(r"/PSM[1-3]/", f"/{arm}/", getattr(topics, role))
                              for role in ("psm", "psm_setpoint", "jaw", "psm_cp", "suj_psm_local_cp", "suj_psm_cp", "suj_psm_js")})


def write_manifest(path: Path | str, records: Iterable[dict], header: str = HEADER) -> None:
    """Write the records (checked first) as {trajectories: [...]}, atomically."""
    checked = parse_records(list(records), str(path))
    atomic_write_text(path, header + yaml.safe_dump({"trajectories": checked}, sort_keys=False))


def _inside(base: Path, path: Path) -> bool:
    """``path`` inside ``base`` as written (``..`` resolved, symlinks not: a symlink from data/raw into a
    lab's data store is the lab's to make; what is refused is a path that climbs out)."""
    rel = os.path.relpath(os.path.normpath(path), os.path.normpath(base))
    return rel != "." and not rel.startswith("..") and not os.path.isabs(rel)


def bag_path(record: dict, raw: Path, source: str = MANIFEST) -> Path:
    """The bag of a manifest record (`bag`, relative to data/raw, `raw`); one line naming the
    trajectory when the field is missing, the bag does not exist, or it lies outside data/raw (a bag
    elsewhere would be neither confined nor tracked: copy it in)."""
    traj = record.get("trajectory", "?")
    bag = record.get("bag")
    if not isinstance(bag, str) or not bag.strip():
        raise InputError(f"{source}: trajectory {traj}: field bag must name the bag (a path relative to data/raw)")
    path = Path(raw) / bag
    if Path(bag).is_absolute() or not _inside(Path(raw), path):
        raise InputError(f"{source}: trajectory {traj}: field bag: {bag} lies outside data/raw; copy the "
                         f"recording into data/raw (dvrkds add --copy) and name it relative to it")
    if not path.exists():
        raise InputError(f"{source}: trajectory {traj}: field bag: {path} does not exist")
    return path


def calibration_dir(calib: Path, record: dict, source: str = MANIFEST) -> Path:
    """calib/<set>/ of a manifest record (`calib`: the workspace's calib/ folder), or one line naming
    the unknown set."""
    name = record.get("calibration")
    traj = record.get("trajectory", "?")
    if not isinstance(name, str) or not name:
        raise InputError(f"{source}: trajectory {traj}: missing field 'calibration' (the calibration set under calib/)")
    calib = Path(calib)
    d = calib / name
    if Path(name).name != name or not d.is_dir():
        known = sorted(p.name for p in calib.iterdir() if p.is_dir()) if calib.is_dir() else []
        raise InputError(f"{source}: trajectory {traj}: field calibration: unknown calibration set '{name}' "
                         f"(calib/{name}/ does not exist; known: {', '.join(known) or 'none'})")
    return d
