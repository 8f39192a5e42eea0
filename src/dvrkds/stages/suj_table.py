"""ingest's `suj.parquet`: the setup-joint (SUJ) messages of one bag (columns in dvrkds.stages.ingest's
docstring), its QC, and reading it back for the registration (`dvrkds.registration.resolve_registration`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dvrkds.bags.records import joint_state_record, pose_record
from dvrkds.bags.topics import SUJ_ROLES
from dvrkds.errors import InputError
from dvrkds.stages.integrity import check_quaternion, check_values

if TYPE_CHECKING:  # registration imports the kinematics (torch), which ingest does not need
    from dvrkds.registration import Registration

SUJ_FILE = "suj.parquet"


def suj_row(role: str, msg: Any, receive_ns: int) -> tuple:
    """One message of the SUJ topic of `role` (a key of SUJ_ROLES) -> (arm, source, stamp_ns,
    receive_ns, pose (16,), joints). RecordError / InputError on NaN or a non-unit quaternion."""
    arm, source = SUJ_ROLES[role]
    if source == "js":
        rec = joint_state_record(msg)
        check_values(rec.position, "position")
        return arm, source, rec.stamp_ns, receive_ns, np.full(16, np.nan), np.asarray(rec.position, np.float64)
    rec = pose_record(msg)
    check_values(rec.position, "position")
    check_quaternion(rec.quaternion)
    T = np.eye(4)
    from dvrkds.geometry import quat_to_matrix  # (geometry imports torch: ingest without SUJ topics needs none)

    T[:3, :3] = quat_to_matrix(np.asarray(rec.quaternion, np.float64)[None])[0]
    T[:3, 3] = rec.position
    return arm, source, rec.stamp_ns, receive_ns, T.reshape(-1), np.zeros(0)


def write_suj(path: Path, rows: list[tuple]) -> None:
    """suj_row tuples -> suj.parquet, sorted by arm, source and receive time."""
    rows = sorted(rows, key=lambda r: (r[0], r[1], r[3]))
    pose = np.ascontiguousarray(np.array([r[4] for r in rows], np.float64).reshape(-1))
    pq.write_table(pa.table({
        "arm": pa.array([r[0] for r in rows], pa.string()),
        "source": pa.array([r[1] for r in rows], pa.string()),
        "stamp_ns": pa.array([r[2] for r in rows], pa.int64()),
        "receive_ns": pa.array([r[3] for r in rows], pa.int64()),
        "pose": pa.FixedSizeListArray.from_arrays(pa.array(pose, pa.float64()), 16),
        "position": pa.array([r[5].tolist() for r in rows], pa.list_(pa.float64())),
    }), path, compression="zstd")


def suj_qc(rows: list[tuple], topics: Mapping[str, str], max_mm: float, max_deg: float) -> tuple[dict[str, dict], list[str]]:
    """QC streams `suj_<arm>_<source>` (topic, count, motion_mm / motion_deg: the largest deviation
    from the stream's robust mean; joints: the largest excursion from the median, the prismatic first
    joint in mm, the others in deg) and one note per stream that moved more than max_mm / max_deg.
    A PSM's measured_cp (in the ECM tip frame) moves with the ECM and is not judged."""
    role_of = {v: k for k, v in SUJ_ROLES.items()}
    streams: dict[str, dict] = {}
    notes: list[str] = []
    for key in sorted({(r[0], r[1]) for r in rows}):
        mine = [r for r in rows if (r[0], r[1]) == key]
        q: dict[str, Any] = {"topic": topics[role_of[key]], "count": len(mine)}
        if key[1] == "js":
            widths = {len(r[5]) for r in mine}
            P = np.array([r[5] for r in mine]) if len(widths) == 1 and 0 not in widths else np.zeros((1, 1))
            dev = np.abs(P - np.median(P, axis=0)).max(0)
            q["motion_mm"], q["motion_deg"] = float(dev[0] * 1000.0), float(np.degrees(dev[1:].max(initial=0.0)))
        else:
            T = np.array([r[4] for r in mine]).reshape(-1, 4, 4)
            from dvrkds.kinematics.suj import deviation, robust_mean_transform

            q["motion_mm"], q["motion_deg"] = deviation(T, robust_mean_transform(T))
        streams[f"suj_{key[0]}_{key[1]}"] = q
        judged = not (key == ("psm", "cp"))
        if judged and (q["motion_mm"] > max_mm or q["motion_deg"] > max_deg):
            notes.append(f"setup joints: {q['topic']} moved during the recording (up to {q['motion_mm']:.2f} mm / "
                         f"{q['motion_deg']:.2f} deg from its mean, over ingest.suj_max_motion_mm {max_mm:g} / "
                         f"_deg {max_deg:g}); a registration from the SUJ averages over the moves")
    return streams, notes


def read_suj(ingest_dir: Path) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """ingest_dir/suj.parquet -> {(arm, source): ((N,) receive_ns, (N, 4, 4) poses, or (N, J) joints
    for source js)}; {} when the file is absent (the bag had no SUJ topic)."""
    path = Path(ingest_dir) / SUJ_FILE
    if not path.is_file():
        return {}
    try:
        table = pq.ParquetFile(path).read()
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line
        raise InputError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0]}); run ingest again") from None
    missing = [c for c in ("arm", "source", "receive_ns", "pose", "position") if c not in table.column_names]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; run ingest again")
    arm = np.array(table.column("arm").to_pylist(), dtype=object)
    source = np.array(table.column("source").to_pylist(), dtype=object)
    pose = table.column("pose").combine_chunks().flatten().to_numpy().reshape(-1, 4, 4)
    position = table.column("position").to_pylist()
    receive = table.column("receive_ns").to_numpy().astype(np.int64)
    out: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    for key in sorted(set(zip(arm, source))):
        sel = (arm == key[0]) & (source == key[1])
        if key[1] == "js":
            out[key] = receive[sel], np.array([position[i] for i in np.flatnonzero(sel)], np.float64)
        else:
            out[key] = receive[sel], pose[sel]
    return out


def suj_base_to_base(ingest_dir: Path) -> tuple[np.ndarray, dict[str, Any]] | None:
    """The base-to-base transform T_ecm_psm (4, 4) of one recording from its SUJ poses, with a QC
    dict (samples, motion_mm, motion_deg of the per-sample transforms), or None without the poses.

    Each PSM `local_cp` sample is paired with the ECM sample (`local_cp`, else `cp`: the same pose for
    the reference arm) nearest in receive time; the result is the robust mean of the pairs'
    inv(T_cart_ecm) @ T_cart_psm."""
    suj = read_suj(ingest_dir)
    ecm = suj.get(("ecm", "local_cp")) or suj.get(("ecm", "cp"))
    psm = suj.get(("psm", "local_cp"))
    if ecm is None or psm is None:
        return None
    (t_e, T_e), (t_p, T_p) = ecm, psm
    order = np.argsort(t_e, kind="stable")
    t_e, T_e = t_e[order], T_e[order]
    j = np.clip(np.searchsorted(t_e, t_p), 1, len(t_e) - 1) if len(t_e) > 1 else np.zeros(len(t_p), np.int64)
    if len(t_e) > 1:
        j = np.where(np.abs(t_e[j - 1] - t_p) <= np.abs(t_e[j] - t_p), j - 1, j)
    from dvrkds.kinematics.suj import base_to_base, deviation, robust_mean_transform

    samples = base_to_base(T_e[j], T_p)
    T = robust_mean_transform(samples)
    mm, deg = deviation(samples, T)
    return T, {"samples": int(len(samples)), "motion_mm": mm, "motion_deg": deg}


def resolve_registration(registration_yaml: Path, ingest_dir: Path) -> "Registration":
    """The registration of one recording: registration.yaml as written, or, with `registration: suj`,
    its T_ecmtip_cam and the base-to-base transform from the recording's setup joints
    (suj_base_to_base over ingest_dir/suj.parquet). One line when the bag had no SUJ poses."""
    from dvrkds.registration import Registration, read_registration_source

    if read_registration_source(registration_yaml) == "fixed":
        return Registration.read(registration_yaml)
    found = suj_base_to_base(Path(ingest_dir))
    if found is None:
        raise InputError(f"{registration_yaml}: says registration: suj, but the bag of {ingest_dir} has no setup-joint "
                         f"poses (it lacks /SUJ/<PSM>/local/measured_cp or /SUJ/ECM/measured_cp; ingest.topics suj_*): "
                         f"record them, or write T_ecm_psm in place of 'registration: suj'")
    return Registration.read_suj(registration_yaml, found[0])
