"""Small file helpers for the split and shards stages: the manifest, split.yaml, atomic writes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import yaml

from dvrkds.errors import InputError


def read_manifest(path: Path) -> list[dict]:
    """data/raw/manifest.yaml -> its trajectory records (a list, or {trajectories: [...]})."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found; write the manifest (dvrkds simulate writes one)")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if isinstance(data, dict):
        data = data.get("trajectories")
    if not isinstance(data, list):
        raise InputError(f"{path}: expected a list of trajectory records under 'trajectories'")
    return [r if isinstance(r, dict) else {"trajectory": r} for r in data]


def read_split(path: Path) -> dict[str, str]:
    """data/work/split.yaml -> {trajectory: split}."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found; run the split stage")
    data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    traj = data.get("trajectories") if isinstance(data, dict) else None
    if not isinstance(traj, dict):
        raise InputError(f"{path}: missing mapping 'trajectories' (trajectory -> split)")
    return {str(k): str(v) for k, v in traj.items()}


def _atomic(path: Path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_yaml_atomic(path: Path, data: dict) -> None:
    _atomic(path, yaml.safe_dump(data, sort_keys=False, default_flow_style=False))


def write_json_atomic(path: Path, data: dict) -> None:
    _atomic(path, json.dumps(data, indent=2, sort_keys=False) + "\n")
