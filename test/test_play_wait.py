"""dipr_play --wait-for-subscribers waits for the clouds only: the README's example (a node on
the cloud topic, nobody on the ground-truth topic) starts at once and exits 0."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading

import pytest

from dipr_ros.io import bag as bagio
from dipr_ros.sim import lidar_drive

from data_paths import REPO

rclpy = pytest.importorskip("rclpy")

pytestmark = pytest.mark.ros

CLOUD = "/velodyne_points"


@pytest.fixture(scope="module")
def bag_with_gt(tmp_path_factory):
    """3 small simulated scans with a PoseStamped ground-truth topic."""
    drive = lidar_drive(seed=6, num_scans=3, speed_mps=6.0, rate_hz=2.0, azimuth_steps=200)
    return bagio.write_drive_bag(tmp_path_factory.mktemp("wait") / "bag", drive, "mcap")


@contextlib.contextmanager
def cloud_listener(topic: str):
    """A subscriber on `topic` spinning in a thread; yields the list of messages it got."""
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2

    from dipr_ros.ros.harness import setup_ros_environ

    setup_ros_environ()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("test_play_wait", context=ctx)
    got = []
    node.create_subscription(PointCloud2, topic, got.append, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    try:
        yield got
    finally:
        ex.shutdown(timeout_sec=5.0)
        spin.join(10.0)
        rclpy.shutdown(context=ctx)


def test_wait_for_subscribers_ignores_the_ground_truth_topic(bag_with_gt):
    with cloud_listener(CLOUD) as got:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "dipr_ros.tools.play",
                str(bag_with_gt.path),
                "--wait-for-subscribers",
                "60",
            ],
            capture_output=True,
            text=True,
            env=dict(os.environ, PYTHONPATH=str(REPO)),
            timeout=180,
        )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out  # was 1 after 60 s: "no subscriber ... on [gt topic]"
    assert "no subscriber" not in out
    assert len(got) == 3
