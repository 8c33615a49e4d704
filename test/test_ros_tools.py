"""register_node driven with the real ROS 2 tools, as a user would: `ros2 pkg executables` and
`ros2 launch` on a colcon install (the same in the .venv layout: test_ros_venv_layout.py), `ros2
param set` / `load` sequences, `ros2 topic info -v` QoS, and a tf2_ros listener in this process
looking up odom -> base_link from the node's TF while a static base_link -> velodyne is published
here.

The tools are not on PyPI: `make ros-tools` (run by `make test`) builds them into .venv from
../shared/vendor/ros2_jazzy; without them every test here is skipped.
"""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

pytest.importorskip("rclpy")
from ros_cli import MISSING

if MISSING:
    pytest.skip(MISSING, allow_module_level=True)

from dipr_ros.core.diagnostics import ERROR
from dipr_ros.core.geometry import inverse_transform, relative_translation_error
from dipr_ros.ros.harness import RegistrationClient, pose_matrix, unique_namespace
from dipr_ros.ros.messages import stamp_key

from colcon_build import EXECUTABLES, colcon_build, installed_env
from numerics import elementwise_rtol, quaternion_rotation_atol, reduction_atol
from ros_cli import CLI_SPIN, assert_node_stopped_cleanly, launch, ros2
from ros_fixtures import ANSWER_TIMEOUT, DISCOVERY_TIMEOUT, NO_MAP_NO_REFINE, running_node

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def drive():
    from dipr_ros.sim import lidar_drive

    return lidar_drive(seed=0, num_scans=4, speed_mps=10.0, rate_hz=2.0)


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    return colcon_build(tmp_path_factory.mktemp("colcon"))


def _next_diag(c, msg):
    """Publish `msg` and return the values of its (new) diagnostic."""
    key = stamp_key(msg.header.stamp)
    c.publish(msg)
    assert c.wait_until(lambda: key in c.diag_by_stamp, ANSWER_TIMEOUT), key
    return c.diag_by_stamp[key][-1][2]


def test_ros2_pkg_executables_lists_every_console_script(install):
    proc = ros2("pkg", "executables", "dipr_ros", env=installed_env(install))
    assert proc.returncode == 0, proc.stderr
    listed = sorted(line.split()[1] for line in proc.stdout.splitlines())
    assert listed == sorted(EXECUTABLES), proc.stdout


def test_ros2_launch_with_arguments_and_ctrl_c(install, ros_context, drive, tmp_path):
    ns = unique_namespace("launch")
    args = ["dipr_ros", "register_node.launch.py", f"namespace:={ns}", "points_topic:=cloud_in"]
    args += ["preset:=kitti", "base_frame:=base_link"]
    with launch(args, tmp_path / "launch.out", env=installed_env(install)) as term:
        client = RegistrationClient(ns, context=ros_context)
        try:
            from rclpy.qos import qos_profile_sensor_data
            from sensor_msgs.msg import PointCloud2

            client.pubs["points"] = client.node.create_publisher(
                PointCloud2, "cloud_in", qos_profile_sensor_data
            )
            assert client.wait_connected(("points",), DISCOVERY_TIMEOUT), term.output()
            assert client.get_parameters(["base_frame", "mode"]) == {
                "base_frame": "base_link",
                "mode": "consecutive",
            }
            got = client.send_until_processed([("points", client.drive_cloud(drive, 0))], ANSWER_TIMEOUT)
            assert got is not None
            # base_frame reached the node: no extrinsic for it yet, said as an ERROR
            assert got[1].level[0] == ERROR and "no transform base_link -> 'velodyne'" in got[1].message
        finally:
            client.close()
        rc = term.ctrl_c()
    assert_node_stopped_cleanly(rc, term.output())


def test_ros2_param_set_and_load_apply_on_the_next_scan(ros_context, drive, tmp_path):
    with running_node(ros_context, NO_MAP_NO_REFINE) as (node, c):
        fqn = c.node_fqn
        assert c.send_until_processed([("points", c.drive_cloud(drive, 0))], ANSWER_TIMEOUT)
        for name, value in (("refine", "icp"), ("keyframe_distance", "2.0"), ("min_inliers_warn", "10")):
            proc = ros2("param", "set", "--no-daemon", "--spin-time", CLI_SPIN, fqn, name, value)
            assert proc.returncode == 0 and "Set parameter successful" in proc.stdout, (
                proc.stdout + proc.stderr
            )
        bad = ros2("param", "set", "--no-daemon", "--spin-time", CLI_SPIN, fqn, "refine", "gicp")
        assert "refine: 'gicp' is not one of ['none', 'icp']" in bad.stdout + bad.stderr
        values = _next_diag(c, c.drive_cloud(drive, 1))
        assert "time.refine_s" in values, values  # refine icp survived the later sets
        params = tmp_path / "params.yaml"
        params.write_text(
            f"{fqn}:\n  ros__parameters:\n    refine: none\n"
            f"    classifier_enabled: false\n    max_local_iterations: 1\n"
        )
        proc = ros2("param", "load", "--no-daemon", "--spin-time", CLI_SPIN, fqn, str(params))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        values = _next_diag(c, c.drive_cloud(drive, 2))
        assert "time.refine_s" not in values and values["stages_run"] == "2", values
        got = ros2("param", "get", "--no-daemon", "--spin-time", CLI_SPIN, fqn, "refine")
        assert "String value is: none" in got.stdout, got.stdout + got.stderr
        info = ros2("topic", "info", "--no-daemon", "--spin-time", CLI_SPIN, "-v", f"{c.namespace}/points")
        assert "Reliability: BEST_EFFORT" in info.stdout, info.stdout  # the default: sensor data
    assert node.last_rc == 0


def test_ros2_topic_info_shows_the_qos_overrides(ros_context):
    ns = unique_namespace("qos")
    # (the depth does not travel with discovery: topic info shows it as UNKNOWN)
    params = {
        f"qos_overrides.{ns}/points.subscription.reliability": "reliable",
        f"qos_overrides.{ns}/pose.publisher.reliability": "best_effort",
    }
    from dipr_ros.ros.harness import NodeProcess

    node = NodeProcess(ns, params).start()
    try:
        assert node.wait_for_output("ready:", DISCOVERY_TIMEOUT), node.output()
        sub = ros2("topic", "info", "--no-daemon", "--spin-time", CLI_SPIN, "-v", f"{ns}/points")
        assert "Reliability: RELIABLE" in sub.stdout, sub.stdout + sub.stderr
        pub = ros2("topic", "info", "--no-daemon", "--spin-time", CLI_SPIN, "-v", f"{ns}/pose")
        assert "Reliability: BEST_EFFORT" in pub.stdout, pub.stdout + pub.stderr
    finally:
        assert node.stop() == 0, node.output()


def test_tf2_listener_sees_odom_to_base_link(ros_context, drive):
    """base_frame base_link: the extrinsic comes from a static base_link -> velodyne on TF, and a
    tf2_ros Buffer here (another process than the node) looks up odom -> base_link."""
    from rclpy.duration import Duration
    from rclpy.time import Time
    from tf2_ros import Buffer, StaticTransformBroadcaster, TransformListener

    from dipr_ros.ros.frames import extrinsic_matrix
    from dipr_ros.ros.messages import transform_to_matrix

    E = extrinsic_matrix([1.2, 0.0, 1.8, 0.0, 0.05, 0.3])
    odom = f"odom_{uuid.uuid4().hex[:8]}"  # /tf is global: nothing of another test's node
    params = {"base_frame": "base_link", "tf_timeout": 10.0, "keyframe_policy": "always", "odom_frame": odom}
    with running_node(ros_context, params) as (node, c):
        static = StaticTransformBroadcaster(c.node)
        static.sendTransform(c.m.transform_stamped(E, "base_link", "velodyne", c.now()))
        buffer = Buffer()
        _listener = TransformListener(buffer, c.node)  # keeps the subscriptions
        keys = []
        for k in range(3):
            msg = c.drive_cloud(drive, k)
            got = (
                c.send_until_processed([("points", msg)], ANSWER_TIMEOUT)
                if k == 0
                else c.wait_diag(c.publish(msg), ANSWER_TIMEOUT)
            )
            assert got is not None and got[1].level[0] != ERROR, got and got[1].message
            keys.append(stamp_key(msg.header.stamp))
        assert c.wait_until(lambda: keys[-1] in c.pose_by_stamp, 10.0)
        pose = c.pose_by_stamp[keys[-1]][1]
        deadline = time.monotonic() + 30.0
        while not buffer.can_transform(odom, "base_link", Time.from_msg(pose.header.stamp)):
            assert time.monotonic() < deadline, "odom -> base_link never reached the listener"
            time.sleep(0.1)
        seen = transform_to_matrix(
            buffer.lookup_transform(
                odom, "base_link", Time.from_msg(pose.header.stamp), Duration(seconds=1)
            ).transform
        )
    # tf2 keeps the published TransformStamped but may compose it with identities / interpolate at
    # ratio 0 (<= 3 quaternion products of 4 unit terms, a slerp's 2 sin): q off by q_tf, R(q) by 4 q_tf
    q_tf = 2 * elementwise_rtol(np.float64, 4) + reduction_atol(np.float64, 4, 1.0, depth=3)
    t_max = float(np.abs(seen[:3, 3]).max())
    rotation = quaternion_rotation_atol(np.float64, q_tf) + quaternion_rotation_atol(np.float64)
    atol = rotation + reduction_atol(np.float64, 4, 2 * t_max, depth=3)  # and <= 3 rotations of t
    np.testing.assert_allclose(seen, pose_matrix(pose), rtol=0, atol=atol)
    expected = E @ inverse_transform(drive["poses"][0]) @ drive["poses"][2] @ inverse_transform(E)
    assert relative_translation_error(seen, expected) < 0.5
    assert "extrinsic base_link -> velodyne from TF" in node.output()
    assert node.last_rc == 0


def test_tf_through_tf2_msgs_alone(ros_context, drive):
    """Without tf2_ros the node publishes its TF as a tf2_msgs TFMessage on /tf itself."""
    from rclpy.qos import QoSProfile
    from tf2_msgs.msg import TFMessage

    from dipr_ros.ros.harness import NodeProcess
    from dipr_ros.ros.messages import transform_to_matrix

    ns = unique_namespace("tfmsgs")
    odom = f"odom_{ns[1:]}"  # /tf is global: nothing of another test's node
    node = NodeProcess(
        ns, {"odom_frame": odom}, prelude="import sys\nsys.modules['tf2_ros'] = None  # not importable\n"
    )
    node.start()
    c = RegistrationClient(ns, context=ros_context)
    seen = []
    c.node.create_subscription(
        TFMessage,
        "/tf",
        lambda m: seen.extend(t for t in m.transforms if t.header.frame_id == odom),
        QoSProfile(depth=100),
    )
    try:
        assert c.wait_connected(("points",), DISCOVERY_TIMEOUT, node=node), node.output()
        assert c.send_until_processed([("points", c.drive_cloud(drive, 0))], ANSWER_TIMEOUT)
        key = c.publish(c.drive_cloud(drive, 1))
        assert c.wait_until(lambda: key in c.pose_by_stamp, ANSWER_TIMEOUT), node.output()
        assert c.wait_until(lambda: any(stamp_key(t.header.stamp) == key for t in seen), 10.0)
        tf = next(t for t in seen if stamp_key(t.header.stamp) == key)
        assert tf.child_frame_id == "velodyne"
        # the node's TFMessage and PoseStamped carry the same T's same rotation_to_quaternion
        np.testing.assert_array_equal(transform_to_matrix(tf.transform), pose_matrix(c.pose_by_stamp[key][1]))
    finally:
        c.close()
        assert node.stop() == 0, node.output()
    assert "neither tf2_ros nor tf2_msgs" not in node.output()
