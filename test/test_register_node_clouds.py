"""register_node's clouds over real loopback DDS (issue 24): the registered scan in its sensor frame
and the local map in the odom frame with the input stamps, the map throttled by stamps and
latched for a late subscriber, both off by `publish_clouds`; `~/save_map` writes a readable map
and answers a path that cannot be written with the reason; RViz2's config names only topics the
running node publishes."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from dipr_ros.io.pointcloud2 import decode
from dipr_ros.ros.messages import sec_to_stamp, stamp_key

from ros_fixtures import ANSWER_TIMEOUT, running_node
from test_rviz_config import rviz_topics

pytestmark = pytest.mark.ros

STAMPS = (100.0, 100.4, 100.8, 101.2)  # map_period 1.0: local maps at 100.0 and 101.2 only


def _late_map(c, ns: str, timeout: float = 20.0):
    """The local_map a subscriber that joins now gets (transient local), or None."""
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from sensor_msgs.msg import PointCloud2

    got = []
    qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    sub = c.node.create_subscription(PointCloud2, f"{ns}/local_map", got.append, qos)
    try:
        end = time.monotonic() + timeout
        while not got and time.monotonic() < end:
            time.sleep(0.05)
        return got[0] if got else None
    finally:
        c.node.destroy_subscription(sub)


def test_clouds_throttle_save_map_and_rviz_topics(ros_context, drive, tmp_path):
    params = {
        "keyframe_policy": "always",
        "scan_period": 0.0,
        "map_period": 1.0,
        "keep_map": True,
        "map_voxel": 0.5,
        "map_path": str(tmp_path / "run.ply"),
        "odom_frame": "odom_clouds",
    }
    with running_node(ros_context, params, prefix="clouds", clouds=True) as (node, c):
        ns = c.namespace
        keys = []
        for k, t in enumerate(STAMPS):
            msg = c.cloud(drive["scans"][k], "velodyne", stamp=sec_to_stamp(t))
            keys.append(stamp_key(msg.header.stamp))
            got = (
                c.send_until_processed([("points", msg)], ANSWER_TIMEOUT)
                if k == 0
                else c.wait_diag(c.publish(msg), ANSWER_TIMEOUT)
            )
            assert got is not None and got[1].level[0] < 2, f"scan {k}: {got}\n{node.output()}"
        assert c.wait_until(lambda: len(c.scans) >= len(STAMPS) and len(c.local_maps) >= 2, 20.0), (
            len(c.scans),
            len(c.local_maps),
        )
        scans = {stamp_key(m.header.stamp): m for _, m in c.scans}
        assert sorted(scans) == keys  # scan_period 0: every scan
        for k, key in enumerate(keys):  # as registered (no per-point times: nothing to deskew)
            assert scans[key].header.frame_id == "velodyne"
            np.testing.assert_array_equal(decode(scans[key]).points, drive["scans"][k])
        maps = [m for _, m in c.local_maps]
        assert [stamp_key(m.header.stamp) for m in maps] == [keys[0], keys[3]]
        assert all(m.header.frame_id == "odom_clouds" and m.width > 100 for m in maps)
        # RViz2's topics (root namespace) are all published by the running node
        for name, topic in rviz_topics().items():
            assert c.node.count_publishers(ns + topic) > 0, (name, topic)
        # QoS: reliable, the map transient local; each policy a (read-only) override parameter
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

        for topic, durability in (("registered_scan", "volatile"), ("local_map", "transient_local")):
            (info,) = c.node.get_publishers_info_by_topic(f"{ns}/{topic}")
            assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            assert info.qos_profile.durability == DurabilityPolicy[durability.upper()]
            names = [
                f"qos_overrides.{ns}/{topic}.publisher.{p}" for p in ("durability", "reliability", "depth")
            ]
            assert list(c.get_parameters(names).values()) == [durability, "reliable", 1]
        late = _late_map(c, ns)  # transient local: the last map for a subscriber joining now
        assert late is not None and stamp_key(late.header.stamp) == keys[3]

        res = c.call_save_map()
        assert res is not None and res.success, res
        m = re.fullmatch(r"(\d+) points of 4 scans \(voxel 0\.5 m\) written to (.+)", res.message)
        assert m and m.group(2) == str(tmp_path / "run.ply"), res.message
        from dipr_ros.io.readers.clouds import load_cloud

        points, _ = load_cloud(tmp_path / "run.ply")
        assert len(points) == int(m.group(1)) > 1000

        bad = tmp_path / "missing" / "run.ply"
        assert c.set_parameters({"map_path": str(bad)}) == [("map_path", True, "")]
        res = c.call_save_map()
        assert res is not None and not res.success, node.output()[-3000:]
        assert res.message.startswith(f"map not saved: {bad}: cannot write (No such file or directory)")
        [(_, ok, reason)] = c.set_parameters({"map_path": str(tmp_path / "run.txt")})
        assert not ok and "map_path" in reason and "expected .ply or .pcd" in reason

        # off by the parameter: the next scan publishes its pose but no cloud
        assert c.set_parameters({"publish_clouds": False}) == [("publish_clouds", True, "")]
        n_scans, n_maps = len(c.scans), len(c.local_maps)
        msg = c.cloud(drive["scans"][4], "velodyne", stamp=sec_to_stamp(101.6))
        assert c.wait_diag(c.publish(msg), ANSWER_TIMEOUT) is not None
        key = stamp_key(msg.header.stamp)
        assert c.wait_until(lambda: key in c.pose_by_stamp, 10.0)
        time.sleep(2.0)  # a cloud would have gone out before the diagnostic
        assert (len(c.scans), len(c.local_maps)) == (n_scans, n_maps)
        assert node.alive()
    assert node.last_rc == 0, node.output()
    assert "Traceback" not in node.output()
