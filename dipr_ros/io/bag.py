"""rosbag2 reading and writing with the `rosbags` library (no ROS install needed): one import for
what the modules below provide.

* `bag_reader.BagReader`: any rosbag2 (a folder with metadata.yaml of any ROS 2 distro's
  version, or a bare .db3 / .mcap file), sqlite3 or mcap; damaged storage is salvaged
  (`bag_salvage`) and every problem kept in `problems`.
* `bag_writer.BagWriter`: rosbag2 output (sqlite3 or mcap), readable after close whatever
  happened.
* `bag_messages`: message builders (rosbags dataclasses of the Jazzy typestore) and pose
  extraction from pose-carrying messages.
* `ros_types`: the Jazzy typestore, the type names the tools use, stamps, `BagError`.
* `drive_bag.write_drive_bag`: a simulated drive as a bag, for tests and benchmarks.
"""

from .bag_messages import (
    clock,
    diagnostic_array,
    make_header,
    make_pose,
    make_time,
    odometry,
    pointcloud,
    pose_of,
    pose_stamped,
    tf_message,
)
from .bag_reader import BagMessage, BagReader, TopicInfo
from .bag_writer import STORAGES, BagWriter
from .drive_bag import DriveBag, write_drive_bag
from .ros_types import (
    CLOCK,
    CLOUD_TYPE,
    DIAGNOSTIC_ARRAY,
    ODOMETRY,
    POSE_COV_STAMPED,
    POSE_STAMPED,
    POSE_TYPES,
    TF_MESSAGE,
    TRANSFORM_STAMPED,
    BagError,
    ns_to_sec,
    stamp_to_ns,
    typestore,
)

__all__ = [
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "CLOCK",
    "CLOUD_TYPE",
    "DIAGNOSTIC_ARRAY",
    "DriveBag",
    "ODOMETRY",
    "POSE_COV_STAMPED",
    "POSE_STAMPED",
    "POSE_TYPES",
    "STORAGES",
    "TF_MESSAGE",
    "TRANSFORM_STAMPED",
    "TopicInfo",
    "clock",
    "diagnostic_array",
    "make_header",
    "make_pose",
    "make_time",
    "ns_to_sec",
    "odometry",
    "pointcloud",
    "pose_of",
    "pose_stamped",
    "stamp_to_ns",
    "tf_message",
    "typestore",
    "write_drive_bag",
]
