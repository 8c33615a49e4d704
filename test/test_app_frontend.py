"""dipr_ros.app.frontend: what register_node's worker (and dipr_replay) does with one job, on
ROS-free (rosbags) PointCloud2 messages: bad input becomes an ERROR diagnosis, odometry and pair
registration otherwise."""

import numpy as np
import pytest

from dipr_ros.app.frontend import ConsecutiveFrontend, PairFrontend
from dipr_ros.app.jobs import Job
from dipr_ros.core.diagnostics import ERROR, OK
from dipr_ros.io import bag_messages
from dipr_ros.io.ros_types import stamp_to_ns

from cloud_variants import malformed_variants


@pytest.fixture(scope="module")
def sim_pair():
    from dipr_ros.sim import lidar_pair

    return lidar_pair(3, baseline=(3.0, 5.0), max_yaw_deg=10.0)


def _cloud(points, frame_id, stamp_s):
    return bag_messages.pointcloud(round(stamp_s * 1e9), frame_id, points)


def _bad(cf, stamp_s):
    return bag_messages.cloud_message(round(stamp_s * 1e9), "velodyne", cf)


def _key(msg) -> str:
    ns = stamp_to_ns(msg.header.stamp)
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _job(msg, kind="scan", target=None):
    return Job(
        kind,
        msg,
        stamp_to_ns(msg.header.stamp) / 1e9,
        _key(msg),
        msg.header.frame_id,
        target_msg=target,
        target_stamp=None if target is None else stamp_to_ns(target.header.stamp) / 1e9,
        target_stamp_str="" if target is None else _key(target),
        target_frame_id="" if target is None else target.header.frame_id,
    )


def test_consecutive_frontend_survives_bad_input(sim_pair):
    from dipr_ros.core.geometry import relative_translation_error
    from dipr_ros.core.pipeline import DiprPipeline

    fe = ConsecutiveFrontend(DiprPipeline("kitti"), "always", odom_frame="odom")
    first = fe.process(_job(_cloud(sim_pair["target"], "velodyne", 1.0)))
    assert first.diagnosis.level == OK and first.diagnosis.values["exit_stage"] == "none"
    np.testing.assert_array_equal(first.transform, np.eye(4))
    # what the clouds show (dipr_ros.app.clouds): the scan as registered, the odometry's local map
    np.testing.assert_array_equal(first.points, sim_pair["target"].astype(np.float64))
    assert first.local_map is fe.odometry.map.points and len(first.local_map) > 0
    bad = fe.process(_job(_bad(malformed_variants()[0][1], 1.5)))
    assert bad.diagnosis.level == ERROR and "truncated data" in bad.diagnosis.message
    assert bad.transform is None and bad.timings["processing_s"] >= 0
    assert bad.points is None and bad.local_map is None
    out = fe.process(_job(_cloud(sim_pair["source"], "velodyne", 2.0)))
    assert out.diagnosis.level in (OK, 1) and out.frame_id == "odom" and out.child_frame_id == "velodyne"
    np.testing.assert_array_equal(out.points, sim_pair["source"].astype(np.float64))
    assert relative_translation_error(out.transform, sim_pair["T_target_source"]) < 0.5
    assert out.twist is not None and out.keyframe
    fe.reset()
    again = fe.process(_job(_cloud(sim_pair["source"], "velodyne", 3.0)))
    np.testing.assert_array_equal(again.transform, np.eye(4))


def test_pair_frontend_names_the_bad_side(sim_pair):
    from dipr_ros.core.pipeline import DiprPipeline

    fe = PairFrontend(DiprPipeline("kitti"))
    tgt = _cloud(sim_pair["target"], "map", 1.0)
    bad = _bad(malformed_variants()[4][1], 1.0)  # missing x
    out = fe.process(_job(bad, "pair", tgt))
    assert out.diagnosis.level == ERROR and "source cloud: missing field(s) ['x']" in out.diagnosis.message
    out = fe.process(_job(_cloud(sim_pair["source"], "velodyne", 1.0), "pair", bad))
    assert "target cloud: missing field(s) ['x']" in out.diagnosis.message
    out = fe.process(_job(_cloud(sim_pair["source"], "velodyne", 1.0), "pair", tgt))
    assert out.transform is not None and out.frame_id == "map" and out.child_frame_id == "velodyne"
    assert out.diagnosis.values["target_frame_id"] == "map"


@pytest.mark.slow
def test_consecutive_frontend_reports_recoveries_and_tracking_lost():
    """Scan 2 rejected and saved on the local map (WARN); scans 4-6 fail every retry: two ERRORs
    without a pose, then the re-anchor (WARN, a pose with an inflated covariance, counted once);
    the scan index and the trajectory go on."""
    from dipr_ros.core.diagnostics import WARN
    from dipr_ros.core.pipeline import DiprPipeline
    from dipr_ros.sim import lidar_drive

    drive = lidar_drive(seed=5, num_scans=8, speed_mps=10.0, rate_hz=10.0)  # 1 m steps
    pipe, strict = DiprPipeline("kitti"), DiprPipeline("kitti", {"acceptance.min_sc_fraction": 1.0})
    fe = ConsecutiveFrontend(pipe)
    outs = []
    for k, scan in enumerate(drive["scans"]):
        fe.set_pipeline(strict if k in (2, 4, 5, 6) else pipe)
        # scans 4-6: the pose found on the map (1 m in 0.1 s) is too fast as well
        fe.odometry.configure(max_speed=5.0 if k in (4, 5, 6) else pipe.cfg.odometry.max_speed)
        outs.append(fe.process(_job(_cloud(scan, "velodyne", 10.0 + 0.1 * k))))
    saved = outs[2]
    assert saved.diagnosis.level == WARN and "recovered by retry 'local_map'" in saved.diagnosis.message
    assert saved.transform is not None and saved.recovery == "local_map"
    assert saved.diagnosis.values["odometry.recovered_local_map"] == "1"
    assert np.sqrt(saved.covariance[0, 0]) < 0.5
    for k in (4, 5):
        d = outs[k].diagnosis
        assert d.level == ERROR and outs[k].transform is None and f"failure {k - 3} of 3" in d.message
        assert d.values["odometry.failures_in_a_row"] == str(k - 3)
    anchor = outs[6]
    d = anchor.diagnosis
    assert d.level == WARN and d.message.startswith("tracking lost") and d.values["tracking_gap"] == "true"
    assert d.values["odometry.tracking_lost"] == "1" and d.values["scan_index"] == "6"
    assert anchor.transform is not None and anchor.keyframe and anchor.recovery == "reanchor"
    # the gap's uncertainty: at least a keyframe spacing (1 m), carried by the next pose
    assert np.sqrt(anchor.covariance[0, 0]) >= fe.odometry.config.keyframe_distance
    after = outs[7]
    assert after.transform is not None and after.diagnosis.values["scan_index"] == "7"
    assert after.covariance[0, 0] >= anchor.covariance[0, 0]
    assert np.linalg.norm(after.transform[:3, 3]) > 5.0  # no jump back to the odom origin
    assert fe.counters["tracking_lost"] == 1 and fe.counters["steps_failed"] == 3
