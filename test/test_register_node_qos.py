"""register_node's QoS overrides with full-size clouds from a reliable publisher."""

from __future__ import annotations

import subprocess

import pytest

pytest.importorskip("rclpy")

from dipr_ros.ros.harness import ros_env

from data_paths import REPO

pytestmark = pytest.mark.ros


# -- QoS overrides (issue 11) -----------------------------------------------------------------------
def test_reliable_full_size_clouds_arrive_with_the_qos_override(ros_context):
    """A reliable publisher of 120k-point clouds with Fast DDS defaults (no profile of ours on
    either side): with `qos_overrides./<ns>/points.subscription.reliability: reliable` at least 9
    of 10 arrive (best effort, measured: 0 of 10)."""
    import os
    import sys

    from dipr_ros.ros.harness import NodeProcess, RegistrationClient, unique_namespace

    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
    }
    ns = unique_namespace("rel")
    node = NodeProcess(
        ns, {f"qos_overrides.{ns}/points.subscription.reliability": "reliable"}, env=env
    ).start()
    client = RegistrationClient(ns, context=ros_context)
    try:
        assert client.wait_until(lambda: len(client.heartbeats) > 0, 120.0), node.output()
        pub = subprocess.run(
            [
                sys.executable,
                str(REPO / "test" / "cloud_publisher.py"),
                f"{ns}/points",
                "--count",
                "10",
                "--points",
                "120000",
            ],
            env=ros_env(env),
            capture_output=True,
            text=True,
            timeout=300,
            stdin=subprocess.DEVNULL,
        )
        assert pub.returncode == 0, pub.stdout + pub.stderr
        n = len(client.heartbeats)
        assert client.wait_until(lambda: len(client.heartbeats) > n + 1, 120.0)
        received = int(client.heartbeats[-1][2]["messages_received"])
    finally:
        client.close()
        rc = node.stop()
    print(f"\nreliable 120k-point clouds, Fast DDS defaults, QoS override: {received}/10 arrived")
    assert received >= 9, node.output()
    assert rc == 0, node.output()
