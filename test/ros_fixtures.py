"""Fixtures for the tests that talk to a register_node over loopback DDS.

Each test starts its own node (a subprocess running .venv/bin/register_node) in a unique
namespace, so tests never see each other's topics even within one ROS_DOMAIN_ID (the Makefile
picks one random domain per `make test`; without it `setup_ros_environ` picks one). The client
side runs in this process on a private rclpy Context (it does not touch the default context that
other tests may use) and is spun in a thread; rclpy is shut down before that thread is joined.
"""

from __future__ import annotations

import contextlib
import signal

import pytest

rclpy = pytest.importorskip("rclpy")

from dipr_ros.ros.harness import NodeProcess, RegistrationClient, setup_ros_environ, unique_namespace  # noqa: E402 - after the skip

# At import (test collection), before any test creates a DDS participant in this process: Fast DDS
# reads its XML profile once, when the first participant is created, and without the large-data
# profile the 1.4 MB best-effort clouds published from here rarely reach the node.
setup_ros_environ()

DISCOVERY_TIMEOUT = 60.0  # node start (imports torch) + discovery; generous on a busy machine
ANSWER_TIMEOUT = 60.0  # one registration on a busy 2-core machine
PAIR_TOPICS = ("source_points", "target_points")  # the pair-mode subscriptions


# pipeline.refine (icp by default) refines pair results; a consecutive step runs it only without
# the local map: these tests start without either and set refine to icp
NO_MAP_NO_REFINE = {
    "keyframe_policy": "always",
    "refine": "none",
    "overrides": ["odometry.local_map.enabled=false"],
}


@contextlib.contextmanager
def running_node(
    ctx,
    params: dict | None = None,
    topics=("points",),
    remaps: dict | None = None,
    params_file: str | None = None,
    prefix: str = "t",
    clouds: bool = False,
):
    """(NodeProcess, RegistrationClient) connected over DDS; the node gets SIGINT at the end
    (`clouds`: the client also collects registered_scan and local_map)."""
    ns = unique_namespace(prefix)
    node = NodeProcess(ns, params, remaps=remaps, params_file=params_file).start()
    client = None
    try:
        client = RegistrationClient(ns, context=ctx, clouds=clouds)
        if not client.wait_connected(topics, DISCOVERY_TIMEOUT, node=node):
            pytest.fail(f"register_node did not connect within {DISCOVERY_TIMEOUT} s:\n{node.output()}")
        yield node, client
    finally:
        if client is not None:
            client.close()
        rc = node.stop(signal.SIGINT)
        node.last_rc = rc
