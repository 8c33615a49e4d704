"""dipr_play: a bag's messages published into ROS 2 with their recorded timing and /clock (DDS on
localhost, the ROS_DOMAIN_ID that `make test` picks)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from dipr_ros.core.errors import DiprError
from dipr_ros.io import bag as bagio
from dipr_ros.sim import lidar_drive
from dipr_ros.tools import play

from data_paths import REPO
from numerics import quaternion_rotation_atol, quaternion_round_trip_atol

rclpy = pytest.importorskip("rclpy")

pytestmark = pytest.mark.ros

CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"


@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory):
    """5 simulated scans (300 columns, ~18k points) at 2 Hz with PoseStamped GT, mcap."""
    drive = lidar_drive(seed=5, num_scans=5, speed_mps=6.0, rate_hz=2.0, azimuth_steps=300)
    return bagio.write_drive_bag(tmp_path_factory.mktemp("play") / "bag", drive, "mcap")


def _raw_messages(path):
    with bagio.BagReader(path) as r:
        return [(m.topic, m.timestamp, bytes(m.data)) for m in r.messages()]


def test_message_class_and_qos():
    assert play.message_class(bagio.CLOUD_TYPE).__name__ == "PointCloud2"
    assert play.message_class(bagio.CLOCK).__name__ == "Clock"
    with pytest.raises(
        DiprError,
        match="vendor_msgs/msg/Scan: vendor_msgs is not one of the ROS 2 "
        "Jazzy message packages dipr_play publishes",
    ):
        play.message_class("vendor_msgs/msg/Scan")
    with pytest.raises(DiprError, match="module sensor_msgs.msg has no Nope"):
        play.message_class("sensor_msgs/msg/Nope")
    with pytest.raises(
        DiprError, match="'PointCloud2' is not a ROS 2 type name: expected 'package/msg/Name'"
    ):
        play.message_class("PointCloud2")
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    t0 = QosTime(0, 0)
    latched = Qos(
        QosHistory.KEEP_LAST,
        1,
        QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL,
        t0,
        t0,
        QosLiveliness.AUTOMATIC,
        t0,
        False,
    )
    q = play.qos_of([latched])
    assert (q.depth, q.reliability, q.durability) == (
        1,
        ReliabilityPolicy.BEST_EFFORT,
        DurabilityPolicy.TRANSIENT_LOCAL,
    )
    q = play.qos_of([])
    assert (q.depth, q.reliability) == (10, ReliabilityPolicy.RELIABLE)


@pytest.mark.timing
def test_play_publishes_recorded_bytes_timing_and_clock(drive_bag):
    """At rate 2 the 0.5 s spacing becomes 0.25 s; every message arrives with its recorded CDR
    bytes; /clock runs through the bag's time span."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud2

    recorded = _raw_messages(drive_bag.path)
    start, end = drive_bag.stamps_ns[0], drive_bag.stamps_ns[-1]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("test_play_listener", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got = {CLOUD: [], GT: []}
    clocks = []
    for topic, typ in ((CLOUD, PointCloud2), (GT, PoseStamped)):
        node.create_subscription(
            typ, topic, lambda raw, t=topic: got[t].append((time.monotonic(), raw)), 10, raw=True
        )
    node.create_subscription(
        Clock, "/clock", lambda m: clocks.append(m.clock.sec * 1_000_000_000 + m.clock.nanosec), 10
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dipr_ros.tools.play",
            str(drive_bag.path),
            "--rate",
            "2",
            "--wait-for-subscribers",
            "30",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        deadline, ended = time.monotonic() + 60, None
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.02)
            if ended is None and proc.poll() is not None:
                ended = time.monotonic()
            if ended is not None and (len(got[GT]) >= 5 or time.monotonic() > ended + 2.0):
                break
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, stdout + stderr
    assert "published 10 messages" in stdout
    assert [raw for _, raw in got[CLOUD]] == [d for t, _, d in recorded if t == CLOUD]
    assert [raw for _, raw in got[GT]] == [d for t, _, d in recorded if t == GT]
    arrivals = np.array([t for t, _ in got[CLOUD]])
    # paced by the recorded stamps (1 s of bag at rate 2): not all at once, not stalled (generous
    # bounds: the machine may be busy)
    assert 0.5 < arrivals[-1] - arrivals[0] < 10.0, np.diff(arrivals)
    assert len(clocks) >= 10 and clocks == sorted(clocks)
    assert start <= clocks[0] and clocks[-1] == end


def test_play_skips_unknown_types_and_corrupt_messages(drive_bag, tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = bagio.typestore()
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = w.add_connection(CLOUD, bagio.CLOUD_TYPE, typestore=ts)
        v = w.add_connection("/vendor", "vendor_msgs/msg/Scan", msgdef="", rihs01="RIHS01_" + "0" * 64)
        pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
        for k in range(3):
            cloud = bagio.pointcloud(1000 + k, "s", pts)
            w.write(c, 1000 + k, ts.serialize_cdr(cloud, bagio.CLOUD_TYPE))
            w.write(v, 1000 + k, b"\x00\x01\x00\x00\x05\x00\x00\x00")
        w.write(c, 2000, b"\x00\x01\x00\x00\xff\xff\xff\x7f garbage")
    stats = play.Player(play.PlayOptions(bag=tmp_path / "b", rate=100.0, clock=False)).run()
    assert stats.published == {CLOUD: 3} and stats.skipped == {CLOUD: 1}
    assert any(
        "/vendor skipped: message type vendor_msgs/msg/Scan: vendor_msgs is not one of "
        "the ROS 2 Jazzy message packages" in p
        for p in stats.problems
    )
    assert any("is corrupt, not published" in p for p in stats.problems)
    text = play.format_stats(stats, play.PlayOptions(bag=tmp_path / "b"))
    assert "1 corrupt skipped" in text and "problem:" in text


HOSTILE_TYPES = {"/zen": "this/msg/X", "/pwn": "pwnmod/msg/X", "/join": "os/path/join"}


def _hostile_bag(path, marker):
    """A bag whose types name Python modules (this: prints the Zen of Python; pwnmod: a module in
    the bag folder that writes `marker`; os.path.join: a function), and one std_msgs/String."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = bagio.typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        for topic, typ in HOSTILE_TYPES.items():
            c = w.add_connection(topic, typ, msgdef="int32 x", rihs01="RIHS01_" + "0" * 64)
            w.write(c, 10, b"\x00\x01\x00\x00\x05\x00\x00\x00")
        c = w.add_connection("/ok", "std_msgs/msg/String", typestore=ts)
        w.write(c, 20, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    (path / "pwnmod.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")


def test_message_class_imports_no_module_a_bag_names(tmp_path, monkeypatch):
    marker = tmp_path / "marker"
    _hostile_bag(tmp_path / "b", marker)
    monkeypatch.syspath_prepend(str(tmp_path / "b"))
    before = set(sys.modules)
    for typ, why in (
        ("this/msg/X", "this is not one of the ROS 2 Jazzy message packages"),
        ("pwnmod/msg/X", "pwnmod is not one of the ROS 2 Jazzy message packages"),
        ("os/path/join", "'os/path/join' is not a ROS 2 type name"),
    ):
        with pytest.raises(DiprError, match=why):
            play.message_class(typ)
    assert not {"this", "pwnmod"} & (set(sys.modules) - before) and not marker.exists()


def test_play_skips_types_that_name_python_modules(tmp_path):
    """Played from the bag folder (where pwnmod.py is importable): no module runs, no traceback;
    the String is published and each other topic is reported in one line."""
    marker = tmp_path / "marker"
    _hostile_bag(tmp_path / "b", marker)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(
        [sys.executable, "-m", "dipr_ros.tools.play", ".", "--rate", "100", "--no-clock", "--linger", "0"],
        cwd=tmp_path / "b",
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert not marker.exists()
    assert "Beautiful is better than ugly" not in proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and proc.returncode == 1, proc.stdout + proc.stderr
    assert "published 1 messages" in proc.stdout
    problems = [line for line in proc.stdout.splitlines() if line.startswith("problem: ")]
    assert (
        "problem: topic /zen skipped: message type this/msg/X: this is not one of the ROS 2 "
        "Jazzy message packages dipr_play publishes (action_msgs, " in proc.stdout
    )
    assert "problem: topic /pwn skipped: message type pwnmod/msg/X: pwnmod is not one of" in proc.stdout
    assert (
        "problem: topic /join skipped: message type 'os/path/join' is not a ROS 2 type name: "
        "expected 'package/msg/Name' of letters, digits and '_'" in proc.stdout
    )
    assert len(problems) == 4  # the three above and the reader's note on /join's definition


def test_play_errors(drive_bag, tmp_path, capsys):
    assert play.main([str(tmp_path / "nope")]) == 2
    assert "bag not found" in capsys.readouterr().err
    assert play.main([str(drive_bag.path), "--topics", "/nope"]) == 2
    err = capsys.readouterr().err
    assert "--topics ['/nope'] not in the bag" in err and CLOUD in err
    assert play.main([str(drive_bag.path), "--rate", "0"]) == 2
    assert "must be > 0" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# dipr_play -> register_node (use_sim_time) against the offline dipr_replay


def _node_available() -> bool:
    try:
        import dipr_ros.ros.register_node  # noqa: F401 - is the node importable?
        from dipr_ros.ros import harness  # noqa: F401 - and its helpers?
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _node_available(), reason="dipr_ros.ros.register_node is not importable")
def test_live_node_through_play_matches_offline_replay(tmp_path):
    """The same bag, default parameters: every scan's pose from register_node fed by dipr_play at
    rate 1 (sim time from /clock) equals the offline replay's."""
    drive = lidar_drive(seed=5, num_scans=3, speed_mps=6.0, rate_hz=2.0, azimuth_steps=300)
    drive_bag = bagio.write_drive_bag(tmp_path / "bag", drive, "sqlite3")
    from dipr_ros.io import trajectory as traj
    from dipr_ros.ros.harness import pose_matrix, setup_ros_environ
    from dipr_ros.ros.messages import stamp_key
    from dipr_ros.tools import replay

    from ros_fixtures import running_node

    offline = replay.replay(
        replay.ReplayOptions(
            bag=drive_bag.path, topic=CLOUD, out=tmp_path / "offline", progress=False, plot=False
        )
    )
    est = traj.read_tum(tmp_path / "offline" / "poses_tum.txt")
    keys = [f"{s // 1_000_000_000}.{s % 1_000_000_000:09d}" for s in drive_bag.stamps_ns]
    setup_ros_environ()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        # queue_size 10: nothing is dropped however long a registration takes on a busy machine
        params = {"use_sim_time": True, "queue_size": 10}
        with running_node(ctx, params, ("points",), remaps={"/clock": "clock"}) as (node, c):
            ns = c.namespace
            env = dict(os.environ, PYTHONPATH=str(REPO))
            player = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "dipr_ros.tools.play",
                    str(drive_bag.path),
                    "--topics",
                    CLOUD,
                    "--wait-for-subscribers",
                    "30",
                    "--ros-args",
                    "-r",
                    f"{CLOUD}:={ns}/points",
                    "-r",
                    f"/clock:={ns}/clock",
                ],
                capture_output=True,
                text=True,
                env=env,
                timeout=120,
            )
            assert player.returncode == 0, player.stdout + player.stderr
            assert c.wait_until(lambda: all(k in c.diag_by_stamp for k in keys), 120.0), (
                sorted(c.diag_by_stamp),
                node.output(),
            )
            assert c.wait_until(lambda: all(k in c.pose_by_stamp for k in keys), 10.0)
            live = {k: pose_matrix(c.pose_by_stamp[k][1]) for k in keys}
            values = c.diag_by_stamp[keys[-1]][0][2]
            frames = {c.pose_by_stamp[k][1].header.frame_id for k in keys}
    finally:
        rclpy.shutdown(context=ctx)
    assert offline["counts"]["poses"] == 3 and values["queue_drops"] == "0"
    assert values["jobs_processed"] == "3" and frames == {"odom"}
    for k, key in enumerate(keys):
        assert stamp_key(c.pose_by_stamp[key][1].header.stamp) == key
        # same code, same inputs: the node's R(q) against the TUM line's R(q(R(q)))
        atol = quaternion_round_trip_atol(np.float64, quaternion_rotation_atol(np.float64))
        np.testing.assert_allclose(live[key], est.poses[k], rtol=0, atol=atol)
    # the node saw sim time: its latency is measured on the bag's /clock, not the wall clock
    assert float(values["latency_s"]) < 60.0
