"""dipr_ros.io.readers sources on inputs written here: a ROS 1 bag (rosbags' rosbag1 writer) read
back message for message, ground truth merged from a file, and how open_source picks the reader."""

from __future__ import annotations

import numpy as np
import pytest

from dipr_ros.core.geometry import quaternion_to_rotation
from dipr_ros.io.bag_messages import pose_of
from dipr_ros.io.bag_reader import BagReader
from dipr_ros.io.pointcloud2 import decode
from dipr_ros.io.readers import (
    GT_TOPIC,
    ReaderError,
    Ros1Bag,
    Scan,
    ScanFolder,
    WithGroundTruth,
    cloud_message,
    default_topic,
    open_source,
)
from dipr_ros.io.readers.sources import pose_message
from dipr_ros.io.ros_types import CLOUD_TYPE, POSE_STAMPED, BagError

from numerics import quaternion_rotation_atol, quaternion_round_trip_atol
from scan_inputs import write_folder, write_ros1_bag, write_tum

POSE_ROUND_TRIP = quaternion_round_trip_atol(np.float64, quaternion_rotation_atol(np.float64))


def _clouds(n=3, points=50):
    rng = np.random.default_rng(4)
    return [
        (rng.normal(0, 5, (points, 3)).astype(np.float32), rng.uniform(0, 1, points).astype(np.float32))
        for _ in range(n)
    ]


def _pose(k):
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation([0.0, 0.0, np.sin(0.1 * k), np.cos(0.1 * k)])
    T[:3, 3] = (k, 0.5 * k, 0.0)
    return T


def test_ros1_bag_round_trip(tmp_path):
    clouds = _clouds()
    stamps = [1_700_000_000_000_000_000 + k * 100_000_000 for k in range(3)]
    items = []
    for k, ((pts, inten), ns) in enumerate(zip(clouds, stamps)):
        items.append(("/cloud", ns, CLOUD_TYPE, cloud_message(Scan(ns, pts, inten, "velodyne"))))
        items.append(("/gt", ns + 1, POSE_STAMPED, pose_message(ns, _pose(k))))
    write_ros1_bag(tmp_path / "a.bag", items)
    with open_source(tmp_path / "a.bag") as reader:
        assert isinstance(reader, Ros1Bag) and reader.storage == "rosbag1"
        assert {t: i.count for t, i in reader.topics.items()} == {"/cloud": 3, "/gt": 3}
        reader.require_topic("/cloud", [CLOUD_TYPE], "cloud (--topic)")
        with pytest.raises(BagError, match="a bag needs --topic: its sensor_msgs/msg/PointCloud2 topics are"):
            default_topic(reader)
        msgs = list(reader.messages(["/cloud", "/gt"]))
        assert [m.topic for m in msgs] == ["/cloud", "/gt"] * 3
        for k, m in enumerate(msgs[::2]):
            msg = reader.deserialize(m)
            assert msg.header.frame_id == "velodyne" and msg.header.stamp.nanosec == k * 100_000_000
            d = decode(msg)
            np.testing.assert_array_equal(d.points, clouds[k][0])
            np.testing.assert_array_equal(d.intensity, clouds[k][1])
        stamp, T, _ = pose_of(reader.deserialize(msgs[3]), POSE_STAMPED)
        assert stamp == stamps[1]
        np.testing.assert_allclose(T, _pose(1), atol=POSE_ROUND_TRIP)
    (tmp_path / "bad.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 40)
    with pytest.raises(BagError, match="bad.bag: cannot be opened as a ROS 1 bag"):
        open_source(tmp_path / "bad.bag").open()


def test_ground_truth_file_merged_by_time(tmp_path):
    folder = write_folder(tmp_path / "scans", _clouds(), ".npy")
    gt = write_tum(tmp_path / "gt.txt", [(k * 200_000_000 + 2, _pose(k)) for k in range(2)])
    with open_source(folder, rate=10, gt=gt) as reader:
        assert isinstance(reader, WithGroundTruth) and default_topic(reader) == "/points"
        assert reader.topics[GT_TOPIC].count == 2
        order = [(m.topic, m.timestamp) for m in reader.messages(["/points", GT_TOPIC])]
        assert order == [
            ("/points", 1),
            (GT_TOPIC, 2),
            ("/points", 100_000_000),
            ("/points", 200_000_000),
            (GT_TOPIC, 200_000_002),
        ]
        assert [m.topic for m in reader.messages([GT_TOPIC])] == [GT_TOPIC] * 2
        m = next(iter(reader.messages([GT_TOPIC])))
        stamp, T, _ = pose_of(reader.deserialize(m), POSE_STAMPED)
        np.testing.assert_allclose(T, _pose(0), atol=POSE_ROUND_TRIP)
    kitti = tmp_path / "00.txt"
    kitti.write_text(
        "".join(" ".join(repr(float(v)) for v in _pose(k)[:3].reshape(-1)) + "\n" for k in range(3))
    )
    with open_source(folder, rate=10, gt=kitti) as reader:  # pose i at scan i
        assert [g[0] for g in reader.gt] == [1, 100_000_000, 200_000_000]


def test_open_source_picks_the_reader(tmp_path):
    with pytest.raises(BagError, match="bag not found: .*expected a rosbag2 folder"):
        open_source(tmp_path / "nothing")
    folder = write_folder(tmp_path / "scans", _clouds(2), ".bin")
    assert isinstance(open_source(folder, rate=1), ScanFolder)
    with pytest.raises(ReaderError, match="--calib applies to the KITTI poses of --gt"):
        open_source(folder, rate=1, calib=tmp_path / "calib.txt")
    (tmp_path / "b.db3").write_bytes(b"")
    assert isinstance(open_source(tmp_path / "b.db3"), BagReader)
    with pytest.raises(ReaderError, match="--rate / --times give the stamps of a folder of scans"):
        open_source(tmp_path / "b.db3", rate=10)
