"""dvrkds.bags on small dVRK-like bags written here with rosbags (sqlite3, mcap, compressed, split):
values read back equal what was written; bad input gives one InputError line naming what is wrong."""

from __future__ import annotations

import math
import shutil
import sqlite3
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore

from dvrkds.bags import (
    CompressedImageRecord,
    ImageRecord,
    RecordError,
    TopicMap,
    bag_summary,
    bool_table,
    camera_info_table,
    decode_image,
    image_record,
    iter_messages,
    iter_records,
    joint_state_record,
    joint_state_table,
    open_bag,
    pose_record,
    pose_table,
    read_table,
    stack_column,
)
from dvrkds.errors import InputError

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
JS = "sensor_msgs/msg/JointState"
POSE = "geometry_msgs/msg/PoseStamped"
TF = "geometry_msgs/msg/TransformStamped"
BOOL = "std_msgs/msg/Bool"
IMG = "sensor_msgs/msg/Image"
CIMG = "sensor_msgs/msg/CompressedImage"
CINFO = "sensor_msgs/msg/CameraInfo"

T0 = 1_700_000_000_000_000_000  # header stamps; receive time = stamp + LATENCY
LATENCY = 1_500_000
N_JS = 12  # 100 Hz joint states
N_IMG = 4  # 30 Hz images
W, H, STEP = 8, 6, 8 * 3 + 8  # padded rows: step > width * 3
PSM_NAMES = ["yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw"]
ECM_NAMES = ["yaw", "pitch", "insertion", "roll"]
K = np.array([[878.74, 0, 320.5], [0, 878.74, 240.5], [0, 0, 1.0]])
P_RIGHT = np.array([[878.74, 0, 320.5, -4.8445], [0, 878.74, 240.5, 0], [0, 0, 1, 0]])


def header(stamp: int, frame: str = ""):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame
    )


def joint_state(stamp: int, names, position):
    n = len(position)
    return T[JS](
        header=header(stamp),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.full(n, 0.5),
        effort=np.full(n, -0.25),
    )


def psm_q(i: int) -> np.ndarray:
    return np.array([0.1, -0.2, 0.12, 0.3, 0.4, -0.5]) + 0.01 * i


def vec3(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def quat(i: int):
    a = 0.1 * i
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(a / 2), w=math.cos(a / 2))


def pose_stamped(stamp: int, i: int):
    p = T["geometry_msgs/msg/Point"](x=0.01 * i, y=-0.02, z=0.15)
    return T[POSE](header=header(stamp, "ECM"), pose=T["geometry_msgs/msg/Pose"](position=p, orientation=quat(i)))


def transform_stamped(stamp: int, i: int):
    tf = T["geometry_msgs/msg/Transform"](translation=vec3(0.001 * i, 0.002, -0.3), rotation=quat(i))
    return T[TF](header=header(stamp, "micron"), child_frame_id="jaw_1", transform=tf)


def bgr_frame(i: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return np.stack([(xx * 30 + i) % 256, (yy * 40) % 256, np.full_like(xx, 200 - i)], axis=2).astype(np.uint8)


def padded_image(stamp: int, i: int):
    data = np.full((H, STEP), 7, dtype=np.uint8)  # padding bytes are 7, never pixels
    data[:, : W * 3] = bgr_frame(i).reshape(H, W * 3)
    return T[IMG](header=header(stamp, "left"), height=H, width=W, encoding="bgr8", is_bigendian=0, step=STEP,
                  data=data.reshape(-1))


def smooth_frame(i: int) -> np.ndarray:
    yy, xx = np.mgrid[0:32, 0:48]
    return np.stack([xx * 4 + i, yy * 6, np.full_like(xx, 128)], axis=2).astype(np.uint8)


def compressed_image(stamp: int, i: int):
    ok, buf = cv2.imencode(".jpg", smooth_frame(i), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return T[CIMG](header=header(stamp, "right"), format="jpeg", data=buf.reshape(-1))


def camera_info(stamp: int, P: np.ndarray):
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T[CINFO](header=header(stamp, "left"), height=480, width=640, distortion_model="plumb_bob",
                    d=np.array([-0.1, 0.01, 0.0, 0.0, 0.0]), k=K.reshape(-1), r=np.eye(3).reshape(-1),
                    p=P.reshape(-1), binning_x=0, binning_y=0, roi=roi)


def dvrk_messages(n_js: int = N_JS, n_img: int = N_IMG, t0: int = T0, first: int = 0, bad: dict | None = None):
    """(topic, msgtype, receive_ns, msg) of a short dVRK-like recording, in receive order."""
    bad = bad or {}
    out = []
    for i in range(first, first + n_js):
        s = t0 + i * 10_000_000
        q = psm_q(i)
        if bad.get("nan") == i:
            q = q.copy()
            q[2] = np.nan
        if bad.get("short") == i:
            out.append(("/PSM1/measured_js", JS, s + LATENCY, joint_state(s, PSM_NAMES[:5], q[:5])))
        else:
            out.append(("/PSM1/measured_js", JS, s + LATENCY, joint_state(s, PSM_NAMES, q)))
        out.append(("/PSM1/jaw/measured_js", JS, s + LATENCY + 1, joint_state(s, ["jaw"], [0.2 + 0.01 * i])))
        out.append(("/ECM/measured_js", JS, s + LATENCY + 2, joint_state(s, ECM_NAMES, [0.0, 0.1, 0.05, -0.1])))
        if i % 2 == 0:
            out.append(("/PSM1/measured_cp", POSE, s + LATENCY + 3, pose_stamped(s, i)))
            out.append(("/micron/jaw_1/measured_cp", TF, s + LATENCY + 4, transform_stamped(s, i)))
            out.append(("/micron/jaw_1/measured_cp_valid", BOOL, s + LATENCY + 5, T[BOOL](data=(i % 4 == 0))))
    for i in range(first, first + n_img):
        s = t0 + i * 33_333_333 + 17  # no receive time shared with another topic
        out.append(("/jhu_daVinci/left/image_raw", IMG, s + LATENCY + 6, padded_image(s, i)))
        out.append(("/jhu_daVinci/right/image_raw/compressed", CIMG, s + LATENCY + 7, compressed_image(s, i)))
    out.append(("/jhu_daVinci/left/camera_info", CINFO, t0 + LATENCY + 8, camera_info(t0, np.hstack([K, np.zeros((3, 1))]))))
    out.append(("/jhu_daVinci/right/camera_info", CINFO, t0 + LATENCY + 9, camera_info(t0, P_RIGHT)))
    out.sort(key=lambda m: m[2])
    return out


def write_bag(path: Path, messages, storage=StoragePlugin.SQLITE3, mode: CompressionMode | None = None) -> Path:
    writer = Writer(path, version=9, storage_plugin=storage)
    if mode is not None:
        writer.set_compression(mode, CompressionFormat.ZSTD)
    with writer:
        conns = {}
        for topic, msgtype, _, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
        for topic, msgtype, t, msg in messages:
            writer.write(conns[topic], t, TS.serialize_cdr(msg, msgtype))
    return path


def storage_files(bag: Path) -> list[Path]:
    return sorted(p for p in bag.iterdir() if p.name != "metadata.yaml")


VARIANTS = {
    "sqlite3": (StoragePlugin.SQLITE3, None),
    "mcap": (StoragePlugin.MCAP, None),
    "sqlite3-zstd-message": (StoragePlugin.SQLITE3, CompressionMode.MESSAGE),
    "mcap-zstd-file": (StoragePlugin.MCAP, CompressionMode.FILE),
    "mcap-zstd-chunks": (StoragePlugin.MCAP, CompressionMode.STORAGE),
}


@pytest.fixture(scope="module", params=sorted(VARIANTS))
def dvrk_bag(request, tmp_path_factory) -> Path:
    storage, mode = VARIANTS[request.param]
    return write_bag(tmp_path_factory.mktemp(request.param) / "bag", dvrk_messages(), storage, mode)


def check_values(bag_path: Path) -> None:
    """Every table and record of the dVRK bag equals what dvrk_messages() wrote."""
    with open_bag(bag_path) as bag:
        psm = joint_state_table(bag, "/PSM1/measured_js", n_joints=6)
        assert len(psm) == N_JS
        stamps = T0 + np.arange(N_JS) * 10_000_000
        assert psm["stamp_ns"].tolist() == stamps.tolist()
        assert psm["receive_ns"].tolist() == (stamps + LATENCY).tolist()
        assert psm["stamp_ns"].dtype == np.int64
        assert psm["names"][0] == tuple(PSM_NAMES)
        np.testing.assert_array_equal(stack_column(psm, "position"), np.stack([psm_q(i) for i in range(N_JS)]))
        np.testing.assert_array_equal(stack_column(psm, "velocity"), np.full((N_JS, 6), 0.5))
        np.testing.assert_array_equal(stack_column(psm, "effort"), np.full((N_JS, 6), -0.25))

        jaw = joint_state_table(bag, "/PSM1/jaw/measured_js", n_joints=1)
        np.testing.assert_allclose(stack_column(jaw, "position")[:, 0], 0.2 + 0.01 * np.arange(N_JS))
        ecm = joint_state_table(bag, "/ECM/measured_js", n_joints=4)
        assert ecm["names"][3] == tuple(ECM_NAMES)

        cp = pose_table(bag, "/PSM1/measured_cp")
        assert len(cp) == N_JS // 2 and set(cp["frame_id"]) == {"ECM"}
        i = 4
        row = cp.iloc[i // 2]
        np.testing.assert_array_equal(row["position"], [0.01 * i, -0.02, 0.15])
        np.testing.assert_allclose(row["quaternion"], [0, 0, math.sin(0.1 * i / 2), math.cos(0.1 * i / 2)])

        tracker = pose_table(bag, "/micron/jaw_1/measured_cp")  # TransformStamped, dVRK < 2.2
        assert tracker["child_frame_id"][0] == "jaw_1" and tracker["frame_id"][0] == "micron"
        np.testing.assert_array_equal(tracker["position"][1], [0.002, 0.002, -0.3])
        assert tracker["stamp_ns"][1] == T0 + 2 * 10_000_000

        valid = bool_table(bag, "/micron/jaw_1/measured_cp_valid")
        assert valid["data"].tolist() == [i % 4 == 0 for i in range(0, N_JS, 2)]
        assert (valid["stamp_ns"] == valid["receive_ns"]).all()  # Bool has no header

        images = list(iter_records(bag, "/jhu_daVinci/left/image_raw", image_record))
        assert [k for k, _, _ in images] == list(range(N_IMG))
        for k, receive_ns, rec in images:
            assert isinstance(rec, ImageRecord)
            assert (rec.width, rec.height, rec.encoding) == (W, H, "bgr8")
            assert rec.image.shape == (H, W, 3) and rec.image.dtype == np.uint8
            np.testing.assert_array_equal(rec.image, bgr_frame(k))  # padding (7s) not in the pixels
            assert rec.stamp_ns == T0 + k * 33_333_333 + 17 and receive_ns == rec.stamp_ns + LATENCY + 6
            assert decode_image(rec) is rec.image

        jpegs = list(iter_records(bag, "/jhu_daVinci/right/image_raw/compressed", image_record))
        assert len(jpegs) == N_IMG
        for k, _, rec in jpegs:
            assert isinstance(rec, CompressedImageRecord) and rec.format == "jpeg"
            assert rec.data == compressed_image(0, k).data.tobytes()
            pixels = decode_image(rec)
            assert pixels.shape == (32, 48, 3)
            assert np.abs(pixels.astype(int) - smooth_frame(k).astype(int)).mean() < 3.0

        info = camera_info_table(bag, "/jhu_daVinci/right/camera_info")
        assert len(info) == 1
        rec = info.iloc[0]
        assert (rec["width"], rec["height"], rec["distortion_model"]) == (640, 480, "plumb_bob")
        np.testing.assert_array_equal(rec["K"], K)
        np.testing.assert_array_equal(rec["P"], P_RIGHT)
        np.testing.assert_array_equal(rec["R"], np.eye(3))
        np.testing.assert_array_equal(rec["D"], [-0.1, 0.01, 0, 0, 0])

        # all topics together: receive-time order, every message once
        seen = [(topic, t) for topic, t, _ in iter_messages(bag, None)]
        expected = [(topic, t) for topic, _, t, _ in dvrk_messages()]
        assert seen == expected


def test_values_round_trip(dvrk_bag):
    check_values(dvrk_bag)


def test_summary_of_written_bag(dvrk_bag):
    s = bag_summary(dvrk_bag)
    msgs = dvrk_messages()
    assert s.message_count == len(msgs)
    assert s.start_ns == msgs[0][2] and s.end_ns == msgs[-1][2]
    assert s.duration_ns == msgs[-1][2] - msgs[0][2]
    assert {t.name for t in s.topics} == {m[0] for m in msgs}
    psm = s.topic("/PSM1/measured_js")
    assert (psm.msgtype, psm.count) == (JS, N_JS)
    assert psm.first_ns == T0 + LATENCY and psm.last_ns == T0 + (N_JS - 1) * 10_000_000 + LATENCY
    assert psm.rate_hz == pytest.approx(100.0)
    assert s.topic("/jhu_daVinci/left/image_raw").rate_hz == pytest.approx(30.0, rel=1e-6)
    assert s.topic("/jhu_daVinci/left/camera_info").rate_hz is None  # one message
    assert s.skipped == {}


def test_single_storage_file_is_a_bag(dvrk_bag):
    files = storage_files(dvrk_bag)
    assert len(files) == 1
    s = bag_summary(files[0])
    assert s.message_count == len(dvrk_messages())
    assert s.files == (files[0],)


def test_compression_reported(tmp_path):
    message = write_bag(tmp_path / "m", dvrk_messages(4, 1), StoragePlugin.SQLITE3, CompressionMode.MESSAGE)
    file_mode = write_bag(tmp_path / "f", dvrk_messages(4, 1), StoragePlugin.SQLITE3, CompressionMode.FILE)
    assert storage_files(file_mode)[0].name.endswith(".db3.zstd")
    assert bag_summary(message).compression == "zstd message"
    assert bag_summary(file_mode).compression == "zstd file"
    # a message-compressed storage file opened on its own still decodes (payloads are detected)
    with open_bag(storage_files(message)[0]) as bag:
        assert len(joint_state_table(bag, "/PSM1/measured_js", 6)) == 4
    # a file-compressed storage file opened on its own
    with open_bag(storage_files(file_mode)[0]) as bag:
        assert len(joint_state_table(bag, "/PSM1/measured_js", 6)) == 4


def _split_bag(tmp_path: Path, storage: StoragePlugin, interleaved: bool) -> Path:
    """Two storage files in one directory with a hand-made metadata.yaml (rosbags cannot split)."""
    msgs = dvrk_messages()
    if interleaved:  # odd messages in the first file, even in the second: files overlap in time
        parts = [msgs[1::2], msgs[0::2]]
    else:
        half = len(msgs) // 2
        parts = [msgs[:half], msgs[half:]]
    bag = tmp_path / "split"
    bag.mkdir()
    files, topics = [], {}
    for k, part in enumerate(parts):
        single = write_bag(tmp_path / f"part{k}", part, storage)
        src = storage_files(single)[0]
        dst = bag / f"split_{k}{src.suffix}"
        shutil.move(src, dst)
        files.append(dst.name)
        for topic, msgtype, _, _ in part:
            topics.setdefault(topic, [msgtype, 0])[1] += 1
    meta = {"rosbag2_bagfile_information": {
        "version": 5, "storage_identifier": "sqlite3" if storage == StoragePlugin.SQLITE3 else "mcap",
        "relative_file_paths": files, "duration": {"nanoseconds": msgs[-1][2] - msgs[0][2]},
        "starting_time": {"nanoseconds_since_epoch": msgs[0][2]}, "message_count": len(msgs),
        "compression_format": "", "compression_mode": "",
        "topics_with_message_count": [
            {"topic_metadata": {"name": t, "type": ty, "serialization_format": "cdr", "offered_qos_profiles": ""},
             "message_count": n} for t, (ty, n) in topics.items()],
    }}
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    return bag


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP], ids=["sqlite3", "mcap"])
def test_split_bag(tmp_path, storage):
    bag = _split_bag(tmp_path, storage, interleaved=False)
    s = bag_summary(bag)
    assert len(s.files) == 2 and s.message_count == len(dvrk_messages())
    assert s.topic("/PSM1/measured_js").count == N_JS
    check_values(bag)


def test_split_bag_overlapping_files_merge_in_time_order(tmp_path):
    bag = _split_bag(tmp_path, StoragePlugin.SQLITE3, interleaved=True)
    check_values(bag)  # includes the receive-order check over all topics
    # the same storage files without metadata.yaml: a directory of storage files is a bag too
    (bag / "metadata.yaml").unlink()
    check_values(bag)


def test_qos_text_mismatch_trap(tmp_path):
    """metadata.yaml QoS text differs from the storage file's: rosbags' directory reader yields
    nothing, dvrkds reads every message."""
    bag = write_bag(tmp_path / "bag", dvrk_messages(6, 2), StoragePlugin.SQLITE3)
    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    qos = ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 0\n    nsec: 0\n"
           "  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n"
           "    nsec: 0\n  avoid_ros_namespace_conventions: false")
    meta["rosbag2_bagfile_information"]["version"] = 5
    for entry in meta["rosbag2_bagfile_information"]["topics_with_message_count"]:
        entry["topic_metadata"]["offered_qos_profiles"] = qos
    meta_path.write_text(yaml.safe_dump(meta))
    with Reader(bag) as plain:
        assert plain.message_count == len(dvrk_messages(6, 2))
        assert sum(1 for _ in plain.messages()) == 0  # the trap
    s = bag_summary(bag)
    assert s.topic("/PSM1/measured_js").count == 6
    assert any("QoS" in note for note in s.notes)
    with open_bag(bag) as b:
        assert len(joint_state_table(b, "/PSM1/measured_js", 6)) == 6


# ---------------------------------------------------------------------------- error cases
def _one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("small") / "bag", dvrk_messages(6, 2), StoragePlugin.MCAP)


def test_missing_topic(small_bag):
    with open_bag(small_bag) as bag, pytest.raises(InputError) as err:
        joint_state_table(bag, "/PSM2/measured_js")
    text = _one_line(err)
    assert "/PSM2/measured_js" in text and str(small_bag) in text and "/PSM1/measured_js" in text


def test_wrong_type(small_bag):
    with open_bag(small_bag) as bag, pytest.raises(InputError) as err:
        pose_table(bag, "/PSM1/measured_js")
    text = _one_line(err)
    assert "/PSM1/measured_js" in text and JS in text and POSE in text and TF in text


def test_wrong_number_of_positions_configured(small_bag):
    with open_bag(small_bag) as bag, pytest.raises(InputError) as err:
        joint_state_table(bag, "/ECM/measured_js", n_joints=6)
    text = _one_line(err)
    assert "/ECM/measured_js" in text and "message 0" in text and "4 positions, expected 6" in text


@pytest.mark.parametrize("bad,needle", [({"nan": 3}, "NaN"), ({"short": 4}, "5 positions")])
def test_bad_joint_state_message(tmp_path, bad, needle):
    bag = write_bag(tmp_path / "bag", dvrk_messages(6, 1, bad=bad), StoragePlugin.SQLITE3)
    index = next(iter(bad.values()))
    with open_bag(bag) as b, pytest.raises(InputError) as err:
        joint_state_table(b, "/PSM1/measured_js", n_joints=6)
    text = _one_line(err)
    assert "/PSM1/measured_js" in text and f"message {index}" in text and needle in text
    if "nan" in bad:
        assert "insertion" in text  # the joint's name


def test_truncated_db3(tmp_path):
    bag = write_bag(tmp_path / "bag", dvrk_messages(), StoragePlugin.SQLITE3)
    db3 = storage_files(bag)[0]
    data = db3.read_bytes()
    db3.write_bytes(data[: len(data) // 2])
    for target in (bag, db3):
        with pytest.raises(InputError) as err:
            with open_bag(target) as b:
                for _ in b.iter_messages():
                    pass
        text = _one_line(err)
        assert str(db3) in text and "truncated or corrupt" in text


def test_truncated_mcap(tmp_path):
    bag = write_bag(tmp_path / "bag", dvrk_messages(), StoragePlugin.MCAP)
    mcap = storage_files(bag)[0]
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(InputError) as err:
        bag_summary(bag)
    text = _one_line(err)
    assert str(mcap) in text and "truncated or corrupt" in text


def test_missing_storage_file(tmp_path):
    bag = write_bag(tmp_path / "bag", dvrk_messages(2, 1), StoragePlugin.SQLITE3)
    storage_files(bag)[0].unlink()
    with pytest.raises(InputError) as err:
        bag_summary(bag)
    assert "missing" in _one_line(err) and "bag.db3" in str(err.value)


def test_not_a_bag(tmp_path):
    with pytest.raises(InputError) as err:
        open_bag(tmp_path / "nope")
    assert "does not exist" in _one_line(err)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError) as err:
        open_bag(tmp_path / "notes.txt")
    assert "not a ROS 2 bag" in _one_line(err)
    with pytest.raises(InputError) as err:
        open_bag(tmp_path)
    assert "not a ROS 2 bag" in _one_line(err)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    with pytest.raises(InputError) as err:
        open_bag(tmp_path / "broken")
    assert "metadata.yaml" in _one_line(err)


@pytest.mark.parametrize("encoding", ["ros2msg", "unknown"])
def test_unknown_type_is_skipped_not_fatal(tmp_path, encoding):
    """A topic whose type has neither an embedded definition nor a Humble one is listed and skipped;
    so is a service-event topic. rosbag2 (Jazzy) stores a missing definition as encoding "unknown",
    which rosbags 0.11's sqlite3 reader does not open: dvrkds still reads the bag."""
    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        js = writer.add_connection("/PSM1/measured_js", JS, typestore=TS)
        weird = writer.add_connection("/custom", "acme_msgs/msg/Gizmo", msgdef="", rihs01="RIHS01_" + "0" * 64)
        srv = writer.add_connection("/add/_service_event", "example_interfaces/srv/AddTwoInts_Event",
                                    msgdef="", rihs01="RIHS01_" + "1" * 64)
        writer.write(js, T0, TS.serialize_cdr(joint_state(T0, PSM_NAMES, psm_q(0)), JS))
        writer.write(weird, T0 + 1, b"\x00\x01\x00\x00\x05\x00\x00\x00")
        writer.write(srv, T0 + 2, b"\x00\x01\x00\x00\x05\x00\x00\x00")
    if encoding != "ros2msg":
        db = sqlite3.connect(storage_files(bag)[0])
        db.execute("UPDATE message_definitions SET encoding = ? WHERE encoded_message_definition = ''", (encoding,))
        db.commit()
        db.close()
    with open_bag(bag) as b:
        assert set(b.skipped) == {"/custom", "/add/_service_event"}
        assert "acme_msgs/msg/Gizmo" in b.skipped["/custom"]
        assert "service-event" in b.skipped["/add/_service_event"]
        assert [t for t, _, _ in b.iter_messages()] == ["/PSM1/measured_js"]
        with pytest.raises(InputError) as err:
            list(b.iter_messages(["/custom"]))
        assert "/custom" in _one_line(err)
        assert len(joint_state_table(b, "/PSM1/measured_js", 6)) == 1
    s = bag_summary(bag)
    assert s.topic("/custom").count == 1 and s.topic("/custom").skip_reason
    assert s.topic("/PSM1/measured_js").first_ns == T0


# ---------------------------------------------------------------------------- converters alone
def test_image_encodings_and_step():
    frame = bgr_frame(3)
    rgb = np.zeros((H, STEP), np.uint8)
    rgb[:, : W * 3] = frame[:, :, ::-1].reshape(H, W * 3)
    msg = T[IMG](header=header(T0), height=H, width=W, encoding="rgb8", is_bigendian=0, step=STEP, data=rgb.reshape(-1))
    np.testing.assert_array_equal(image_record(msg).image, frame)
    mono = (np.arange(H * 10) % 251).astype(np.uint8).reshape(H, 10)  # step 10 > width 8
    msg = T[IMG](header=header(T0), height=H, width=W, encoding="mono8", is_bigendian=0, step=10, data=mono.reshape(-1))
    rec = image_record(msg)
    assert rec.image.shape == (H, W, 3)
    np.testing.assert_array_equal(rec.image[:, :, 1], mono[:, :W])
    # last row without its padding is accepted
    short = T[IMG](header=header(T0), height=H, width=W, encoding="bgr8", is_bigendian=0, step=STEP,
                   data=padded_image(T0, 1).data[: (H - 1) * STEP + W * 3])
    np.testing.assert_array_equal(image_record(short).image, bgr_frame(1))
    with pytest.raises(RecordError, match="not supported"):
        image_record(T[IMG](header=header(T0), height=1, width=1, encoding="bayer_rggb8", is_bigendian=0, step=1,
                            data=np.zeros(1, np.uint8)))
    with pytest.raises(RecordError, match="need"):
        image_record(T[IMG](header=header(T0), height=H, width=W, encoding="bgr8", is_bigendian=0, step=STEP,
                            data=np.zeros(10, np.uint8)))
    bad_jpeg = CompressedImageRecord(T0, "", "jpeg", b"not a jpeg")
    with pytest.raises(RecordError, match="cannot be decoded"):
        decode_image(bad_jpeg)


def test_record_converters_direct():
    rec = joint_state_record(joint_state(T0 + 5, PSM_NAMES, psm_q(1)), n_joints=6)
    assert rec.stamp_ns == T0 + 5 and rec.names == tuple(PSM_NAMES)
    np.testing.assert_array_equal(rec.position, psm_q(1))
    empty = T[JS](header=header(T0), name=["jaw"], position=np.array([0.3]), velocity=np.array([]), effort=np.array([]))
    assert joint_state_record(empty).velocity.shape == (0,)
    p = pose_record(pose_stamped(T0, 2))
    assert p.position.shape == (3,) and p.quaternion.shape == (4,) and p.child_frame_id == ""
    t = pose_record(transform_stamped(T0, 2))
    np.testing.assert_array_equal(t.quaternion, p.quaternion)
    with pytest.raises(RecordError):
        pose_record(T[BOOL](data=True))


def test_read_table_generic_converter(small_bag):
    with open_bag(small_bag) as bag:
        frame = read_table(bag, "/PSM1/jaw/measured_js", lambda m: joint_state_record(m, 1), msgtypes=[JS])
        assert list(frame.columns[:2]) == ["stamp_ns", "receive_ns"] and len(frame) == 6
        assert frame.attrs["topic"] == "/PSM1/jaw/measured_js"


# ---------------------------------------------------------------------------- topic map
def test_topic_map_defaults_and_dict():
    tm = TopicMap()
    assert tm.psm == "/PSM1/measured_js" and tm.psm_setpoint == "/PSM1/setpoint_js"
    assert tm.jaw == "/PSM1/jaw/measured_js" and tm.ecm == "/ECM/measured_js"
    assert tm.left_image == "/jhu_daVinci/left/image_raw" and tm.right_camera_info == "/jhu_daVinci/right/camera_info"
    assert tm.tracker_topics("jaw_2") == ("/micron/jaw_2/measured_cp", "/micron/jaw_2/measured_cp_valid")
    assert set(tm.tracker) == {"ecm_tip", "jaw_1", "jaw_2"}
    custom = TopicMap.from_dict({"psm": "/PSM2/measured_js", "left_image": "/stereo_source/left/image_raw/compressed",
                                 "tracker": {"jaw_1": "/micron/J1/measured_cp"}})
    assert custom.psm == "/PSM2/measured_js" and custom.ecm == "/ECM/measured_js"
    assert custom.tracker == {"jaw_1": "/micron/J1/measured_cp"}
    assert custom.tracker_valid == {"jaw_1": "/micron/jaw_1/measured_cp_valid"}
    assert TopicMap.from_dict(TopicMap().to_dict()) == TopicMap()
    assert TopicMap.from_dict(None) == TopicMap()
    with pytest.raises(InputError) as err:
        TopicMap.from_dict({"psm": "/PSM1/measured_js", "left_imgae": "/x"})
    assert "left_imgae" in _one_line(err) and "ingest.topics" in str(err.value) and "left_image" in str(err.value)
    with pytest.raises(InputError, match=r"ingest.topics.psm"):
        TopicMap.from_dict({"psm": 3})


def test_topic_map_image_variants(small_bag):
    tm = TopicMap()
    with open_bag(small_bag) as bag:
        assert tm.image_topic("left", bag.topics) == "/jhu_daVinci/left/image_raw"
        assert tm.image_topic("right", bag.topics) == "/jhu_daVinci/right/image_raw/compressed"
    both = {"/jhu_daVinci/left/image_raw", "/jhu_daVinci/left/image_raw/compressed"}
    assert tm.image_topic("left", both) == "/jhu_daVinci/left/image_raw"
    compressed_first = TopicMap.from_dict({"left_image": "/jhu_daVinci/left/image_raw/compressed"})
    assert compressed_first.image_topic("left", both) == "/jhu_daVinci/left/image_raw/compressed"
    assert compressed_first.image_topic("left", {"/jhu_daVinci/left/image_raw"}) == "/jhu_daVinci/left/image_raw"
    assert tm.image_topic("left", set()) is None


# ---------------------------------------------------------------------------- cli
def run_cli(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    from dvrkds.cli import main

    monkeypatch.setattr(sys, "argv", ["dvrkds", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    out = capsys.readouterr()
    code = exc.value.code
    return (0 if code is None else int(code)), out.out, out.err


def test_inspect_written_bag(monkeypatch, capsys, small_bag):
    code, out, err = run_cli(monkeypatch, capsys, "inspect", str(small_bag))
    assert code == 0, err
    assert "storage:     mcap" in out
    line = next(x for x in out.splitlines() if x.startswith("/PSM1/measured_js "))
    assert JS in line and " 6 " in line and "100.00" in line


def test_inspect_errors(monkeypatch, capsys, tmp_path):
    code, out, err = run_cli(monkeypatch, capsys, "inspect", str(tmp_path / "missing"))
    assert code == 2 and err.count("\n") == 1 and err.startswith("error: ") and "missing" in err
    (tmp_path / "a.txt").write_text("hello")
    code, out, err = run_cli(monkeypatch, capsys, "inspect", str(tmp_path / "a.txt"))
    assert code == 2 and err.count("\n") == 1 and "not a ROS 2 bag" in err
