"""dipr_play --wait-for-subscribers waits for the clouds only: the README's example (a node on
the cloud topic, nobody on the ground-truth topic) starts at once and exits 0."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from data_paths import REPO
from dipr_ros.io import bag as bagio
from dipr_ros.sim import lidar_drive

rclpy = pytest.importorskip("rclpy")

CLOUD = "/velodyne_points"


@pytest.fixture(scope="module")
def bag_with_gt(tmp_path_factory):
    """3 small simulated scans with a PoseStamped ground-truth topic."""
    drive = lidar_drive(seed=6, num_scans=3, speed_mps=6.0, rate_hz=2.0, azimuth_steps=200)
    return bagio.write_drive_bag(tmp_path_factory.mktemp("wait") / "bag", drive, "mcap")


def test_wait_for_subscribers_ignores_the_ground_truth_topic(bag_with_gt):
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2
    from dipr_ros.ros.harness import setup_ros_environ
    setup_ros_environ()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("test_play_wait", context=ctx)
    got = []
    node.create_subscription(PointCloud2, CLOUD, got.append, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "dipr_ros.tools.play", str(bag_with_gt.path),
                             "--wait-for-subscribers", "60"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        while proc.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, stdout + stderr  # was 1: "no subscriber ... on [gt topic]"
    assert "no subscriber" not in stdout + stderr
    assert len(got) == 3
