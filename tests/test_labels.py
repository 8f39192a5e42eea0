"""Labels: Kalman/RTS smoothing, jaw averaging, ground truth against the simulator's truth, the
observation, and the stage's handling of bad input (one line, the other trajectories complete)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from test_labels_common import ROOT, copy_workspace, engine_workspace, run_dvrkds, stage_settings

from dvrkds.errors import CalibrationError, InputError
from dvrkds.files import load_yaml
from dvrkds.geometry import matrix_to_quat, sign_continuous, so3_exp, so3_log
from dvrkds.labels.ground_truth import average_jaws, ground_truth, streams_from_table
from dvrkds.labels.observation import observed_pose
from dvrkds.labels.smoothing import raw_track, smooth_track
from dvrkds.params import Section
from dvrkds.registration import Registration, TrackerCalibration
from dvrkds.stages.labels import Settings, make_labels

LABELS = stage_settings("labels")  # params.yaml's
SMOOTHER = LABELS.smoother()


def _truth(t):
    pos = np.stack([0.05 * np.sin(1.5 * t), 0.03 * np.cos(2 * t), 0.02 * np.sin(0.7 * t)], 1)
    rv = np.stack([1.0 * np.sin(1.2 * t), 0.8 * np.cos(1.7 * t), 0.9 * t], 1)  # more than pi of roll over 6 s
    return pos, so3_exp(rv)


def _synthetic(seed=0, n=300):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.02 + rng.normal(0, 3e-4, n)
    pos, R = _truth(t)
    pn = pos + rng.normal(0, 0.000115, pos.shape)
    Rn = so3_exp(rng.normal(0, np.radians(0.115), (n, 3))) @ R
    q = matrix_to_quat(Rn)
    q[rng.uniform(size=n) < 0.5] *= -1  # the tracker may send q or -q
    return (t * 1e9).astype(np.int64), pn, q


def _err(T, t):
    pos, R = _truth(t)
    e = np.linalg.norm(T[:, :3, 3] - pos, axis=1)
    a = np.linalg.norm(so3_log(np.swapaxes(T[:, :3, :3], 1, 2) @ R), axis=1)
    return np.sqrt((e**2).mean()), np.sqrt((a**2).mean())


def test_smoother_beats_raw_tracker_and_ignores_quaternion_sign():
    ns, p, q = _synthetic()
    query = (np.arange(0.01, 5.9, 1 / 30) * 1e9).astype(np.int64)
    sm = smooth_track(ns, p, q, query, SMOOTHER)
    raw = raw_track(ns, p, q, query)
    es, er = _err(sm.T, query * 1e-9), _err(raw, query * 1e-9)
    assert es[0] * 1.5 < er[0] and es[1] * 1.5 < er[1]
    # the same rotations with all quaternions positive give the same result
    sm2 = smooth_track(ns, p, sign_continuous(q) * np.sign(sign_continuous(q)[:, 3:4] + 1e-12), query, SMOOTHER)
    assert np.abs(sm2.T - sm.T).max() < 1e-9
    assert np.all(sm.gap_s < 0.05)


def test_smoother_bridges_dropouts_and_reports_gaps():
    ns, p, q = _synthetic(1)
    keep = np.ones(len(ns), bool)
    keep[100:110] = False  # 0.2 s
    keep[200:230] = False  # 0.6 s
    query = (np.arange(0.01, 5.9, 1 / 30) * 1e9).astype(np.int64)
    sm = smooth_track(ns[keep], p[keep], q[keep], query, SMOOTHER)
    t = query * 1e-9
    in_short = (t > ns[99] * 1e-9) & (t < ns[110] * 1e-9)
    in_long = (t > ns[199] * 1e-9) & (t < ns[230] * 1e-9)
    assert np.allclose(sm.gap_s[in_short], (ns[110] - ns[99]) * 1e-9)
    assert np.all(sm.gap_s[in_long] > 0.6)
    e_short = _err(sm.T[in_short], t[in_short])
    assert e_short[0] < 0.5e-3 and e_short[1] < np.radians(0.5)
    slerp = smooth_track(ns[keep], p[keep], q[keep], query, replace(SMOOTHER, interpolation="slerp"))
    assert _err(slerp.T, t)[0] < 1e-3
    with pytest.raises(InputError, match="interpolation"):
        smooth_track(ns, p, q, query, replace(SMOOTHER, interpolation="cubic"))


def test_average_jaws_gives_wrist_frame_and_signed_jaw_angle():
    rng = np.random.default_rng(2)
    n = 20
    base = np.tile(np.eye(4), (n, 1, 1))
    base[:, :3, :3] = so3_exp(rng.normal(0, 1, (n, 3)))
    base[:, :3, 3] = rng.normal(0, 0.05, (n, 3))
    jaw = rng.uniform(-0.2, 1.2, n)
    rz = lambda a: so3_exp(np.stack([np.zeros(n), np.zeros(n), a], 1))  # noqa: E731
    T1, T2 = base.copy(), base.copy()
    T1[:, :3, :3] = base[:, :3, :3] @ rz(jaw / 2)
    T2[:, :3, :3] = base[:, :3, :3] @ rz(-jaw / 2)
    mid, j = average_jaws(T1, T2)
    assert np.abs(mid - base).max() < 1e-9
    assert np.abs(j - jaw).max() < 1e-9


def _tables(ws, name):
    return (ws / "data/interim/ingest" / name / "tracker.parquet", ws / "data/interim/sync" / name / "frames.parquet",
            ws / "calib" / ("novel" if name.startswith("novel") else "seen"))


def test_labels_match_truth_and_observation():
    ws = engine_workspace()
    for name in ("plain_000", "novel_000"):
        tracker, frames, calib = _tables(ws, name)
        table, qc = make_labels(tracker, frames, calib / "tracker.yaml", calib / "registration.yaml", LABELS)
        stored = pq.read_table(ws / "data/interim/labels" / name / "labels.parquet")
        assert stored.column_names == table.column_names and stored.num_rows == table.num_rows
        assert pa.types.is_fixed_size_list(stored.schema.field("T_cam_eef_gt").type)
        truth = pq.read_table(ws / "data/raw" / name / "truth.parquet")
        row = {int(s): i for i, s in enumerate(truth.column("stamp_ns").to_numpy())}
        idx = np.array([row[int(s)] for s in table.column("stamp_ns").to_numpy()])
        T_true = np.asarray(truth.column("T_cam_eef_true").to_pylist()).reshape(-1, 4, 4)[idx]
        jaw_true = truth.column("jaw_true").to_numpy()[idx]
        v = table.column("gt_valid").to_numpy(zero_copy_only=False)
        assert v.sum() > 10 and qc["gt_valid"] == v.sum()
        T = np.asarray(table.column("T_cam_eef_gt").to_pylist()).reshape(-1, 4, 4)
        dp = np.linalg.norm(T[v, :3, 3] - T_true[v, :3, 3], axis=1)
        rot = np.linalg.norm(so3_log(np.swapaxes(T[v, :3, :3], 1, 2) @ T_true[v, :3, :3]), axis=1)
        dj = table.column("jaw_gt").to_numpy()[v] - jaw_true[v]
        assert np.sqrt((dp**2).mean()) < 0.5e-3
        assert np.degrees(np.sqrt((rot**2).mean())) < 0.5
        assert np.degrees(np.sqrt((dj**2).mean())) < 1.0
        # the observation is observed_pose of sync's joints
        fr = pq.read_table(frames)
        T_obs, theta = observed_pose(np.asarray(fr.column("psm_q").to_pylist()), fr.column("jaw").to_numpy(),
                                     np.asarray(fr.column("ecm_q").to_pylist()), Registration.read(calib / "registration.yaml"))
        assert np.allclose(np.asarray(table.column("T_cam_eef_obs").to_pylist()).reshape(-1, 4, 4), T_obs)
        assert np.allclose(np.asarray(table.column("theta_obs").to_pylist()), theta)


def test_gt_invalid_in_a_long_dropout():
    ws = engine_workspace()
    tracker, frames, calib = _tables(ws, "plain_000")
    t = pq.read_table(tracker)
    stamps = pq.read_table(frames).column("stamp_ns").to_numpy()
    lo, hi = stamps[10], stamps[10] + int(0.5e9)
    tool = t.column("tool").to_numpy(zero_copy_only=False)
    st = t.column("stamp_ns").to_numpy()
    keep = ~((tool == "jaw_1") & (st > lo) & (st < hi))
    cal = TrackerCalibration.read(calib / "tracker.yaml")
    gt = ground_truth(streams_from_table(t.filter(pa.array(keep)), cal), cal, stamps, SMOOTHER, max_dropout_s=0.25)
    inside = (stamps > lo) & (stamps < hi)
    assert inside.sum() >= 10 and not gt.valid[inside].any()
    base = ground_truth(streams_from_table(t, cal), cal, stamps, SMOOTHER, max_dropout_s=0.25)
    assert gt.valid[~inside].sum() >= base.valid[~inside].sum() - 2


def test_marker_never_visible_is_one_line_naming_tool(tmp_path):
    ws = engine_workspace()
    tracker, frames, calib = _tables(ws, "plain_000")
    t = pq.read_table(tracker)
    tool = t.column("tool").to_numpy(zero_copy_only=False)
    src = t.column("source").to_numpy(zero_copy_only=False) if "source" in t.column_names else None
    keep = ~((tool == "jaw_2") & (t.column("valid").to_numpy(zero_copy_only=False)))
    if src is not None:
        keep |= (tool == "jaw_2") & (src == "valid")  # keep the (false) valid flags, drop every pose
    bad = tmp_path / "tracker.parquet"
    pq.write_table(t.filter(pa.array(keep)), bad)
    with pytest.raises(InputError) as exc:
        make_labels(bad, frames, calib / "tracker.yaml", calib / "registration.yaml", LABELS)
    msg = str(exc.value)
    assert "\n" not in msg and str(bad) in msg and "jaw_2" in msg and "never visible" in msg


# The four damaged recordings, each a copy of novel_000 with its own calibration set, beside the good
# plain_000 in one workspace: one `dvrkds run labels` of them all, each failing alone with its own line.
BAD_INPUTS = {  # what: (trajectory, calibration set, what its one line must name)
    "missing_tracker": ("novel_000", "novel_missing_tracker", ["calib/novel_missing_tracker/tracker.yaml"]),
    "malformed_registration": ("novel_001", "novel_malformed_registration", ["registration.yaml", "T_ecm_psm"]),
    "renamed_tool": ("novel_002", "novel_renamed_tool", ["tracker.parquet", "jaw_9", "never visible"]),
    "unknown_set": ("novel_003", "nosuch", ["nosuch"]),
}


@pytest.fixture(scope="module")
def bad_inputs_run(tmp_path_factory):
    """engine_workspace's copy with BAD_INPUTS' recordings, run once: (workspace, run, `status labels` output)."""
    ws = copy_workspace(engine_workspace(), tmp_path_factory.mktemp("bad_inputs") / "ws")
    m = ws / "data/raw/manifest.yaml"
    manifest = yaml.safe_load(m.read_text())
    records = manifest["trajectories"]
    novel = next(r for r in records if r["trajectory"] == "novel_000")
    for what, (name, calib, _) in BAD_INPUTS.items():
        if name == "novel_000":
            rec = novel
        else:  # the same recording under another name
            shutil.copytree(ws / "data/raw/novel_000", ws / "data/raw" / name)
            rec = yaml.safe_load(yaml.safe_dump(novel).replace("novel_000", name))
            records.append(rec)
        rec["calibration"] = calib
        if what == "unknown_set":
            continue  # no such set
        shutil.copytree(ws / "calib/novel", ws / "calib" / calib)
        if what == "missing_tracker":
            (ws / "calib" / calib / "tracker.yaml").unlink()
        elif what == "malformed_registration":
            (ws / "calib" / calib / "registration.yaml").write_text(
                "tool: LARGE_NEEDLE_DRIVER_400006\nT_ecm_psm: {rows: 4, cols: 4, data: [1, 2]}\n")
        else:
            p = ws / "calib" / calib / "tracker.yaml"
            p.write_text(p.read_text().replace("jaw_2: jaw_2", "jaw_2: jaw_9"))
    m.write_text(yaml.safe_dump(manifest, sort_keys=False))
    r = run_dvrkds(ws, "run", "labels", "-j", "2")
    return ws, r, run_dvrkds(ws, "status", "labels").stdout


@pytest.mark.parametrize("what", list(BAD_INPUTS))
def test_stage_bad_input_fails_that_trajectory_alone(bad_inputs_run, what):
    ws, r, status = bad_inputs_run
    name, _, expect = BAD_INPUTS[what]
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    assert "Traceback" not in out
    # one line names the trajectory, the file / field / tool and what is wrong
    assert any(name in ln and all(e in ln for e in expect) for ln in out.splitlines()), out
    # the good trajectory is done and its labels are in place
    assert (ws / "data/interim/labels/plain_000/labels.parquet").is_file()
    assert "plain_000" not in status


def test_calibration_errors_are_one_line(tmp_path):
    p = tmp_path / "tracker.yaml"
    p.write_text("tools: {ecm: ecm_tip, jaw_1: jaw_1, jaw_2: jaw_2}\nT_marker_cam: [1, 2\n")
    with pytest.raises(CalibrationError) as exc:
        TrackerCalibration.read(p)
    assert str(p) in str(exc.value) and "\n" not in str(exc.value)
    params = load_yaml(ROOT / "params.yaml")
    params["labels"]["max_dropout_s"] = "soon"
    with pytest.raises(InputError, match="labels.max_dropout_s"):
        Settings.from_params(Section(params, ""))
    ws = engine_workspace()
    qc = json.loads((ws / "data/interim/labels/plain_000/qc.json").read_text())
    assert qc["frames"] > 0 and set(qc["tracker_poses"]) == {"ecm", "jaw_1", "jaw_2"}
