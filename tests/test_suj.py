"""registration: suj: the base-to-base transform from the dVRK setup joints (dvrkds.stages.suj_table)."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dvrkds.errors import InputError
from dvrkds.files import load_yaml
from dvrkds.geometry import so3_exp
from dvrkds.kinematics.suj import base_to_base, robust_mean_transform
from dvrkds.params import Section
from dvrkds.registration import Registration
from dvrkds.sim.recorder import RecordingSpec, record_trajectory, suj_base_to_base
from dvrkds.sim.rig import make_rig
from dvrkds.stages import ingest, labels, sync
from dvrkds.stages.suj_table import resolve_registration

PARAMS = load_yaml(Path(__file__).resolve().parents[1] / "params.yaml")


def _rigid(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(rng.normal(0, scale, (1, 3)))[0]
    T[:3, 3] = rng.normal(0, 0.3 * scale, 3)
    return T


def test_robust_mean_of_the_per_sample_base_to_base_recovers_the_transform():
    rng = np.random.default_rng(3)
    T_ecm_psm = _rigid(rng)
    T_cart_ecm = np.stack([_rigid(rng) for _ in range(25)])  # the cart moves: the relative pose does not
    T_cart_psm = T_cart_ecm @ T_ecm_psm
    T_cart_psm[[4, 11]] = T_cart_psm[[4, 11]] @ _rigid(rng, 0.2)  # two samples while an arm was clutched
    T = robust_mean_transform(base_to_base(T_cart_ecm, T_cart_psm))
    assert np.abs(T - T_ecm_psm).max() < 1e-6


def test_registration_suj_without_suj_topics_is_one_line(tmp_path):
    rig = make_rig("seen", 0)
    path = tmp_path / "registration.yaml"
    rig.registration().write_suj(path)
    with pytest.raises(InputError) as err:
        resolve_registration(path, tmp_path)  # an ingest folder without suj.parquet
    message = str(err.value)
    assert "\n" not in message and "registration: suj" in message and "/SUJ/" in message


def _settings(module):
    return module.Settings.from_params(Section(copy.deepcopy(PARAMS), ""))


def test_simulated_suj_bag_ingests_and_its_labels_use_the_suj_registration(tmp_path):
    rig = make_rig("seen", 0)
    spec = RecordingSpec("t", "plain", "seen", "seen", 1.0, 7, tracker=False, suj=True)
    record_trajectory(spec, rig, tmp_path / "raw")
    ing, syn = tmp_path / "ingest", tmp_path / "sync"
    qc = ingest.ingest_trajectory(tmp_path / "raw" / "t" / "bag", ing, _settings(ingest))
    table = pq.read_table(ing / "suj.parquet")
    assert set(zip(table.column("arm").to_pylist(), table.column("source").to_pylist())) == {
        ("ecm", "cp"), ("ecm", "local_cp"), ("psm", "cp"), ("psm", "local_cp")}
    assert qc["streams"]["suj_psm_local_cp"]["count"] == 10 and not any("setup joints" in n for n in qc["notes"])
    sync.sync_trajectory(ing, None, syn, dataclasses.replace(_settings(sync), lag_ms=0.0))

    fixed, suj = tmp_path / "fixed.yaml", tmp_path / "suj.yaml"
    rig.registration().write(fixed)
    rig.registration().write_suj(suj)
    expected = suj_base_to_base(rig, spec.seed)
    assert np.abs(resolve_registration(suj, ing).T_ecm_psm - expected).max() < 1e-4  # pot noise: 0.02 mm / 0.005 deg
    s = _settings(labels)
    with_fixed, _ = labels.make_labels(ing / "tracker.parquet", syn / "frames.parquet", None, fixed, s)
    with_suj, _ = labels.make_labels(ing / "tracker.parquet", syn / "frames.parquet", None, suj, s)
    T_fixed = np.array(with_fixed.column("T_cam_eef_obs").to_pylist()).reshape(-1, 4, 4)
    T_suj = np.array(with_suj.column("T_cam_eef_obs").to_pylist()).reshape(-1, 4, 4)
    # the same joints through the two base-to-base transforms: T_suj = T_cam_ecm @ S @ inv(F) @ inv(T_cam_ecm) @ T_fixed
    ecm = np.array(pq.read_table(syn / "frames.parquet").column("ecm_q").to_pylist())
    from dvrkds.labels.observation import T_cam_psm_rcm
    import torch

    T_cam_ecm = T_cam_psm_rcm(torch.as_tensor(ecm), rig.registration()).numpy() @ np.linalg.inv(rig.T_ecm_psm_nominal)
    predicted = T_cam_ecm @ expected @ np.linalg.inv(rig.T_ecm_psm_nominal) @ np.linalg.inv(T_cam_ecm) @ T_fixed
    assert np.abs(T_suj - predicted)[:, :3, 3].max() < 2e-4  # within the pot noise
    assert np.linalg.norm(T_suj[:, :3, 3] - T_fixed[:, :3, 3], axis=1).min() > 1e-3  # the errors differ by mm
    theta_fixed = np.array(with_fixed.column("theta_obs").to_pylist())
    theta_suj = np.array(with_suj.column("theta_obs").to_pylist())
    assert np.abs(theta_suj - theta_fixed).max() > 1e-3
