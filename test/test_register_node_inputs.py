"""register_node's diagnostics of its inputs: stamp problems, clouds dropped unpaired, the idle
heartbeat."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from dipr_ros.core.diagnostics import ERROR, OK, WARN
from dipr_ros.ros.harness import pose_matrix
from dipr_ros.ros.messages import sec_to_stamp, stamp_key

from numerics import quaternion_round_trip_atol
from ros_fixtures import ANSWER_TIMEOUT, PAIR_TOPICS, running_node

pytestmark = pytest.mark.ros


# -- input stamps (issue 15 item 3) -----------------------------------------------------------------
def test_stamp_problems_are_diagnosed_and_old_scans_not_integrated(ros_context, drive):
    scans = drive["scans"]
    with running_node(ros_context, {"keyframe_policy": "always", "max_stamp_gap": 1.0}) as (node, c):
        now = c.now()
        T = now.sec + now.nanosec * 1e-9

        def send(k, t, frame="velodyne", first=False):
            """(level, message, values, stamp key) of the diagnostic for this new message."""
            msg = c.cloud(scans[k], frame, sec_to_stamp(t))
            key = stamp_key(msg.header.stamp)
            if first:
                assert c.send_until_processed([("points", msg)], ANSWER_TIMEOUT), node.output()
            else:
                seen = len(c.diag_by_stamp.get(key, []))
                c.publish(msg)
                assert c.wait_until(lambda: len(c.diag_by_stamp.get(key, [])) > seen, ANSWER_TIMEOUT), (
                    node.output()
                )
            _, status, values = c.diag_by_stamp[key][-1]
            return status.level[0], status.message, values, key

        level, _, v, _ = send(0, T, first=True)
        assert level == OK and v["exit_stage"] == "none" and "latency_s" in v
        level, _, v, k1 = send(1, T + 0.5)
        assert level in (OK, WARN) and v["exit_stage"] != "skipped"
        level, msg, v, k2 = send(2, T + 0.25)  # older than the keyframe (scan 1)
        assert level == ERROR and "went backwards by 0.250 s" in msg and "not integrated" in msg
        assert v["input_problems"] == "backwards" and v["exit_stage"] == "skipped"
        level, msg, v, _ = send(2, T + 0.5)  # the keyframe's stamp again
        assert level == ERROR and "repeats the keyframe's" in msg
        level, msg, v, _ = send(2, 0.0)
        assert level == ERROR and "stamp is zero" in msg and v["input_problems"] == "zero"
        assert "latency_s" not in v and v["latency_unavailable"] == "the stamp is zero"
        level, msg, v, k5 = send(2, T + 0.75, frame="")
        assert level == WARN and "header.frame_id is empty" in msg and v["exit_stage"] != "skipped"
        level, msg, v, k6 = send(3, T - 100.0)  # time went back: a new trajectory
        assert level == ERROR and "odometry reset" in msg and v["scan_index"] == "0"
        level, msg, v, k7 = send(4, T + 1000.0)  # from the future
        assert "gap" in v["input_problems"] and "latency_s" not in v
        assert "ahead of the node clock" in v["latency_unavailable"] and v["clock"] == "system_time"
        assert c.wait_until(lambda: {k1, k5, k6, k7} <= set(c.pose_by_stamp), 10.0)
        assert k2 not in c.pose_by_stamp
        atol = quaternion_round_trip_atol(np.float64, 0.0)  # I through its PoseStamped quaternion
        np.testing.assert_allclose(pose_matrix(c.pose_by_stamp[k6][1]), np.eye(4), rtol=0, atol=atol)
        assert c.wait_until(lambda: stamp_key(c.paths[-1][1].header.stamp) == k7, 10.0)
        assert len(c.paths[-1][1].poses) == 2  # the path restarted at the reset
    assert node.last_rc == 0
    assert "went backwards" in node.output()  # logged (throttled)


# -- pair mode drops (issue 11) ---------------------------------------------------------------------
def test_pair_mode_reports_every_cloud_dropped_unpaired(ros_context, drive):
    params = {"mode": "pair", "sync_slop": 0.05, "sync_buffer": 1}
    with running_node(ros_context, params, PAIR_TOPICS) as (node, c):
        now = c.now()
        T = now.sec + now.nanosec * 1e-9
        scan = drive["scans"][0]
        a = c.cloud(scan, "velodyne", sec_to_stamp(T))
        b = c.cloud(scan, "velodyne", sec_to_stamp(T + 1.0))
        c.publish(a, "source_points")
        got = c.send_until_processed([("source_points", b)], ANSWER_TIMEOUT, key=stamp_key(a.header.stamp))
        assert got is not None, node.output()
        _, status, v = got
        assert status.level[0] == WARN and v["exit_stage"] == "unpaired"
        assert "dropped unpaired: no target cloud received" in status.message
        assert v["dropped_side"] == "source" and v["stamp_gap_s"] == "none"
        x = c.publish(c.cloud(scan, "map", sec_to_stamp(T + 1.5)), "target_points")
        c.publish(c.cloud(scan, "map", sec_to_stamp(T + 3.0)), "target_points")
        got = c.wait_diag(x, ANSWER_TIMEOUT)  # target x dropped: the nearest source is b
        assert got is not None and got[1].level[0] == WARN
        assert "target cloud" in got[1].message and "nearest source cloud 0.500 s away" in got[1].message
        assert got[2]["stamp_gap_s"] == "0.5000" and got[2]["frame_id"] == "map"
        pair = c.wait_diag(
            c.publish(c.cloud(scan, "velodyne", sec_to_stamp(T + 3.02)), "source_points"), ANSWER_TIMEOUT
        )
        assert pair is not None and pair[2]["exit_stage"] != "unpaired"
        assert int(pair[2]["sync_drops"]) >= 2 and int(pair[2]["unpaired_drops"]) >= 2
    assert node.last_rc == 0
    assert "dropped unpaired" in node.output()


# -- heartbeat (issue 11) ---------------------------------------------------------------------------
def test_idle_node_sends_a_heartbeat_with_its_counters(ros_context, drive):
    with running_node(ros_context) as (node, c):
        assert c.wait_until(lambda: len(c.heartbeats) >= 3, 30.0), node.output()
        _, status, v = c.heartbeats[-1]
        assert status.name == c.status_name and status.level[0] == OK
        assert v["state"] == "idle" and v["messages_received"] == "0"
        assert {"jobs_processed", "queue_drops", "queue_depth", "input_problem_count"} <= set(v)
        assert (
            c.send_until_processed([("points", c.drive_cloud(drive, 0, "velodyne"))], ANSWER_TIMEOUT)
            is not None
        )
        n = len(c.heartbeats)
        assert c.wait_until(lambda: len(c.heartbeats) >= n + 2, 30.0)
        v = c.heartbeats[-1][2]
        assert int(v["jobs_processed"]) >= 1 and "first scan" in v["last_message"]
        gaps = np.diff([t for t, _, _ in c.heartbeats[-3:]])
        assert np.all(gaps < 5.0), gaps  # about once a second
    assert node.last_rc == 0
