"""Reading ROS 2 bags (sqlite3, mcap, split, zstd-compressed) and ROS 1 bags (.bag) into typed records and tables.

    from dvrkds.bags import open_bag, bag_summary, joint_state_table, iter_records, image_record
    with open_bag("data/raw/traj_001/bag") as bag:
        psm = joint_state_table(bag, "/PSM1/measured_js", n_joints=6)
        for index, receive_ns, rec in iter_records(bag, "/jhu_daVinci/left/image_raw", image_record):
            ...
"""

from dvrkds.bags.reader import BagReader, TopicInfo, iter_messages, open_bag
from dvrkds.bags.records import (
    BoolRecord,
    CameraInfoRecord,
    CompressedImageRecord,
    ImageRecord,
    JointStateRecord,
    PoseRecord,
    RecordError,
    bool_record,
    camera_info_record,
    decode_image,
    encoded_image_size,
    image_record,
    joint_state_record,
    pose_record,
    stamp_ns,
)
from dvrkds.bags.summary import BagSummary, TopicSummary, bag_summary, format_summary, summarize
from dvrkds.bags.tables import (
    bool_table,
    camera_info_table,
    iter_records,
    joint_state_table,
    pose_table,
    read_table,
    stack_column,
)
from dvrkds.bags.topics import TopicMap, image_candidates

__all__ = [
    "BagReader",
    "BagSummary",
    "BoolRecord",
    "CameraInfoRecord",
    "CompressedImageRecord",
    "ImageRecord",
    "JointStateRecord",
    "PoseRecord",
    "RecordError",
    "TopicInfo",
    "TopicMap",
    "TopicSummary",
    "bag_summary",
    "bool_record",
    "bool_table",
    "camera_info_record",
    "camera_info_table",
    "decode_image",
    "encoded_image_size",
    "format_summary",
    "image_candidates",
    "image_record",
    "iter_messages",
    "iter_records",
    "joint_state_record",
    "joint_state_table",
    "open_bag",
    "pose_record",
    "pose_table",
    "read_table",
    "stack_column",
    "stamp_ns",
    "summarize",
]
