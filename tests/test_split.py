"""Split: 7:1:2 per scenario with sensible rounding, novel apart, deterministic, stable."""

from __future__ import annotations

import random

import pytest
import yaml

from test_labels_common import copy_workspace, engine_workspace, run_dvrkds

from dvrkds.dataset.splits import assign_splits, scenario_counts
from dvrkds.errors import InputError

SCENARIOS = ("plain", "tissue", "pegboard", "grasping", "ring_transfer")
PAPER = (0.7, 0.1, 0.2)  # the paper's train / validation / test ratios


def _records(per_scenario: int, novel: int = 0, calib: str = "seen") -> list[dict]:
    recs = [{"trajectory": f"{s}_{i:03d}", "scenario": s, "configuration": "seen", "calibration": calib}
            for s in SCENARIOS for i in range(per_scenario)]
    recs += [{"trajectory": f"novel_{i:03d}", "scenario": SCENARIOS[i % 5], "configuration": "novel", "calibration": "novel"}
             for i in range(novel)]
    return recs


@pytest.mark.parametrize("n,expected", [(0, (0, 0, 0)), (1, (1, 0, 0)), (2, (1, 0, 1)), (3, (2, 0, 1)), (4, (3, 0, 1)),
                                        (5, (3, 1, 1)), (10, (7, 1, 2)), (20, (14, 2, 4))])
def test_counts_per_scenario(n, expected):
    assert scenario_counts(n, PAPER) == expected


def test_paper_campaign_is_7_1_2_per_scenario_and_novel_apart():
    a = assign_splits(_records(20, novel=5), seed=0, ratios=PAPER)
    for s in SCENARIOS:
        got = [a[f"{s}_{i:03d}"] for i in range(20)]
        assert (got.count("train"), got.count("validation"), got.count("test")) == (14, 2, 4)
    assert [a[f"novel_{i:03d}"] for i in range(5)] == ["novel"] * 5


def test_deterministic_for_a_seed_and_independent_of_order_and_calibration():
    recs = _records(4, novel=2)
    a = assign_splits(recs, seed=3, ratios=PAPER)
    shuffled = list(recs)
    random.Random(1).shuffle(shuffled)
    assert assign_splits(shuffled, seed=3, ratios=PAPER) == a
    recal = [dict(r, calibration="seen_2027") for r in recs]
    assert assign_splits(recal, seed=3, ratios=PAPER) == a
    assert any(assign_splits(recs, seed=s, ratios=PAPER) != a for s in range(4, 10))


def test_small_campaign_has_a_validation_trajectory():
    a = assign_splits(_records(2), seed=0, ratios=PAPER)  # 2 per scenario: 1 train + 1 test each, then one -> validation
    values = list(a.values())
    assert values.count("validation") == 1 and values.count("test") == 5 and values.count("train") == 4
    a = assign_splits(_records(1), seed=0, ratios=PAPER)  # 5 seen trajectories, one each
    assert list(a.values()).count("validation") == 1 and list(a.values()).count("train") == 4
    assert set(assign_splits(_records(1)[:2], seed=0, ratios=PAPER).values()) == {"train"}  # fewer than 3 seen: none


def test_adding_a_trajectory_moves_few():
    recs = _records(10)
    a = assign_splits(recs, seed=0, ratios=PAPER)
    b = assign_splits(recs + [{"trajectory": "plain_999", "scenario": "plain", "configuration": "seen"}], seed=0, ratios=PAPER)
    changed = [k for k in a if a[k] != b[k]]
    assert len(changed) <= 2 and all(k.startswith("plain") for k in changed)


def test_bad_records():
    with pytest.raises(InputError, match="scenario"):
        assign_splits([{"trajectory": "x", "configuration": "seen"}], 0, PAPER)
    with pytest.raises(InputError, match="twice"):
        assign_splits([{"trajectory": "x", "scenario": "a"}, {"trajectory": "x", "scenario": "a"}], 0, PAPER)
    with pytest.raises(InputError, match="ratios"):
        assign_splits(_records(1), 0, ratios=[0.7, 0.3])


def test_recalibration_leaves_split_alone(tmp_path):
    ws = copy_workspace(engine_workspace(), tmp_path / "ws")
    before = yaml.safe_load((ws / "data/interim/split.yaml").read_text())
    assert before["trajectories"] == {"novel_000": "novel", "plain_000": "train"}
    left = ws / "calib/seen/left.yaml"
    left.write_text(left.read_text().replace("camera_name:", "# recalibrated\ncamera_name:", 1))
    status = {ln.split()[0]: ln.split(None, 1)[1] for ln in run_dvrkds(ws, "status", "split", "labels").stdout.splitlines() if ln.strip()}
    assert status["split"] == "up to date"  # left.yaml is not split's (labels follow it through the lag estimate)
    assert status["labels"].startswith("up to date, re-checked after")
    r = run_dvrkds(ws, "run", "split", "--force")
    assert r.returncode == 0, r.stdout + r.stderr
    assert yaml.safe_load((ws / "data/interim/split.yaml").read_text()) == before
