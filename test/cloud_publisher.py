"""An ordinary PointCloud2 publisher in a process of its own (no Fast DDS profile of ours): what a
LiDAR driver with default DDS settings does. Used by the QoS tests and for the README's arrival
figures:

    python test/cloud_publisher.py TOPIC [--count 10] [--points 120000] [--rate 2]
        [--reliability reliable|best_effort] [--wait 60]

Waits up to --wait s for a subscriber, publishes --count clouds (x, y, z, intensity float32,
stamped now, frame velodyne) at --rate Hz, then (reliable) waits for them to be acknowledged.
Prints `published N` and exits 0, or 1 when nobody subscribed.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("topic")
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--points", type=int, default=120_000)
    p.add_argument("--rate", type=float, default=2.0)
    p.add_argument("--reliability", choices=("reliable", "best_effort"), default="reliable")
    p.add_argument("--wait", type=float, default=60.0)
    a = p.parse_args(argv)
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from dipr_ros.ros import messages as m
    from dipr_ros.sim import lidar_drive

    rclpy.init()
    node = rclpy.create_node("cloud_publisher")
    policy = ReliabilityPolicy.RELIABLE if a.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    from sensor_msgs.msg import PointCloud2

    pub = node.create_publisher(PointCloud2, a.topic, QoSProfile(depth=10, reliability=policy))
    scan = lidar_drive(seed=0, num_scans=1)["scans"][0]
    pts = scan[np.random.default_rng(0).choice(len(scan), a.points, replace=len(scan) < a.points)]
    inten = np.zeros(len(pts), np.float32)
    end = time.monotonic() + a.wait
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.05)
    if pub.get_subscription_count() == 0:
        print(f"no subscriber on {a.topic} within {a.wait} s", file=sys.stderr)
        return 1
    time.sleep(0.5)  # let the subscriber's side match too
    for _ in range(a.count):
        pub.publish(m.point_cloud2(pts, "velodyne", node.get_clock().now().to_msg(), intensity=inten))
        time.sleep(1.0 / a.rate)
    if a.reliability == "reliable":
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
    time.sleep(1.0)
    print(f"published {a.count} clouds of {len(pts)} points ({a.reliability})")
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
