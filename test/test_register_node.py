"""register_node over real loopback DDS: each test starts the node as a subprocess
(.venv/bin/register_node, its own namespace) and talks to it from a client node in this process.

Measured figures are printed (pytest -s shows them): pose errors, latencies, drops.
"""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from dipr_ros.core.diagnostics import ERROR, OK, WARN
from dipr_ros.core.geometry import inverse_transform, relative_rotation_error, relative_translation_error
from dipr_ros.ros.harness import node_command, pose_matrix, process_usage, ros_env
from dipr_ros.ros.messages import cloud_fields_to_msg, sec_to_stamp, stamp_key

from cloud_variants import malformed_variants
from data_paths import REPO, shared_dataset
from numerics import quaternion_round_trip_atol
from ros_fixtures import ANSWER_TIMEOUT, NO_MAP_NO_REFINE, PAIR_TOPICS, running_node

pytestmark = pytest.mark.ros

DIAG_KEYS = {
    "exit_stage",
    "stages_run",
    "inliers",
    "latency_s",
    "queue_drops",
    "matcher",
    "preset",
    "mode",
    "processing_s",
    "stamp",
    "frame_id",
    "queue_wait_s",
    "input_delay_s",
    "time.total_s",
}


def _gt(drive, k):
    return inverse_transform(drive["poses"][0]) @ drive["poses"][k]


# -- pair mode --------------------------------------------------------------------------------------
def test_pair_mode_kitti_pair(ros_context):
    from dipr_ros.io.pairs import read_pairs

    s = read_pairs(shared_dataset("lidar_kitti00_f0_f1"))[0]
    with running_node(ros_context, {"mode": "pair", "sync_slop": 0.05}, PAIR_TOPICS) as (node, c):
        t_src = c.now()
        t_tgt = sec_to_stamp(t_src.sec + t_src.nanosec * 1e-9 - 0.02)  # within sync_slop
        tgt = c.cloud(s.target, "velodyne_000000", t_tgt)
        src = c.cloud(s.source, "velodyne_000001", t_src)
        key = stamp_key(t_src)
        got = c.send_until_processed(
            [("target_points", tgt), ("source_points", src)], ANSWER_TIMEOUT, key=key
        )
        assert got is not None, node.output()
        _, status, values = got
        assert c.wait_until(lambda: key in c.pose_by_stamp, 10.0)
        pose = c.pose_by_stamp[key][1]
        assert pose.header.frame_id == "velodyne_000000"  # the target's frame
        assert stamp_key(pose.header.stamp) == key  # the source's stamp
        T = pose_matrix(pose)
        rre = relative_rotation_error(T, s.T_target_source)
        rte = relative_translation_error(T, s.T_target_source)
        print(
            f"\nKITTI 00 0<-1 through pair mode: RRE {rre:.3f} deg, RTE {rte:.3f} m, exit "
            f"{values['exit_stage']}, processing {values['processing_s']} s, latency "
            f"{values['latency_s']} s"
        )
        assert rre < 5.0 and rte < 2.0
        assert values["exit_stage"] == "global" or values["exit_stage"].startswith("local_")
        assert status.level[0] in (OK, WARN), status.message
        assert DIAG_KEYS <= set(values), DIAG_KEYS - set(values)
        assert f"{values['exit_stage']}.sc_score" in values
        assert values["mode"] == "pair" and values["preset"] == "kitti" and values["matcher"] == "fpfh"
        assert values["target_frame_id"] == "velodyne_000000"
        assert status.hardware_id == "velodyne_000001"
        assert status.name == c.status_name and status.name.startswith("dipr_ros: ")
        assert float(values["latency_s"]) >= float(values["processing_s"]) > 0

        # outside sync_slop: no pair; a source within it pairs with the waiting target. Jobs run
        # in order, so had the first source been paired its status would come before the second's:
        # the counters at the second's status prove that it was not (no waiting for an absence)
        n_diag = len(c.diagnostics)
        queued = int(values["jobs_queued"])
        base = t_src.sec + 10
        c.publish(c.cloud(s.target, "velodyne_000000", sec_to_stamp(base)), "target_points")
        far = c.publish(c.cloud(s.source, "velodyne_000001", sec_to_stamp(base + 0.5)), "source_points")
        key2 = c.publish(c.cloud(s.source, "velodyne_000001", sec_to_stamp(base + 0.03)), "source_points")
        got2 = c.wait_diag(key2, ANSWER_TIMEOUT)
        assert got2 is not None and got2[2]["target_stamp"] == stamp_key(sec_to_stamp(base))
        assert int(got2[2]["jobs_queued"]) == queued + 1
        assert [r for r in c.diagnostics[n_diag:] if r[2].get("stamp") == far] == []
    assert node.last_rc == 0, node.output()


def test_pair_mode_latest_target_with_sim_time(ros_context):
    """pair_policy latest_target registers every source against the newest target; with
    use_sim_time the latency is measured on the /clock time."""
    from rosgraph_msgs.msg import Clock

    from dipr_ros.sim import lidar_pair

    pair = lidar_pair(5, baseline=(3.0, 6.0), max_yaw_deg=15.0)
    params = {"mode": "pair", "pair_policy": "latest_target", "use_sim_time": True}
    with running_node(ros_context, params, PAIR_TOPICS, remaps={"/clock": "clock"}) as (node, c):
        clock_pub = c.node.create_publisher(Clock, "clock", 10)
        now = 1000.5
        for _ in range(10):
            clock_pub.publish(Clock(clock=sec_to_stamp(now)))
            time.sleep(0.05)
        tgt = c.cloud(pair["target"], "map", sec_to_stamp(1000.0))
        src_a = c.cloud(pair["source"], "velodyne", sec_to_stamp(1000.2))
        got_a = c.send_until_processed(
            [("target_points", tgt), ("source_points", src_a)], ANSWER_TIMEOUT, key="1000.200000000"
        )
        assert got_a is not None, node.output()
        key_b = c.publish(c.cloud(pair["source"], "velodyne", sec_to_stamp(1000.4)), "source_points")
        got_b = c.wait_diag(key_b, ANSWER_TIMEOUT)
        assert got_b is not None
        assert c.wait_until(lambda: {"1000.200000000", key_b} <= set(c.pose_by_stamp), 10.0)
        for key, got, expected_latency in (("1000.200000000", got_a, 0.3), (key_b, got_b, 0.1)):
            pose = c.pose_by_stamp[key][1]
            assert pose.header.frame_id == "map" and stamp_key(pose.header.stamp) == key
            T = pose_matrix(pose)
            assert relative_translation_error(T, pair["T_target_source"]) < 1.0
            assert relative_rotation_error(T, pair["T_target_source"]) < 3.0
            values = got[2]
            assert values["target_stamp"] == "1000.000000000"
            # the sim clock stands still at 1000.5 while the node works
            assert float(values["latency_s"]) == pytest.approx(expected_latency, abs=1e-3)
    assert node.last_rc == 0, node.output()


# -- consecutive mode -------------------------------------------------------------------------------
def test_consecutive_mode_drive(ros_context, drive):
    params = {
        "odom_frame": "odom_test",
        "path_max_length": 4,
        "keyframe_policy": "distance",
        "keyframe_distance": 1.0,
    }
    scans = drive["scans"]
    with running_node(ros_context, params) as (node, c):
        keys, diags = [], []
        for k in range(len(scans)):
            msg = c.drive_cloud(drive, k, "velodyne", intensity=drive["intensities"][k])
            key = stamp_key(msg.header.stamp)
            if k == 0:
                got = c.send_until_processed([("points", msg)], ANSWER_TIMEOUT)
            else:
                c.publish(msg)
                got = c.wait_diag(key, ANSWER_TIMEOUT)
            assert got is not None, f"scan {k}: no diagnostic\n{node.output()}"
            keys.append(key)
            diags.append(got)
        assert c.wait_until(
            lambda: (
                len(c.poses) >= len(scans) and len(c.odometry) >= len(scans) and len(c.paths) >= len(scans)
            ),
            10.0,
        )
        errors = []
        for k, key in enumerate(keys):
            pose = c.pose_by_stamp[key][1]
            assert pose.header.frame_id == "odom_test"
            err = relative_translation_error(pose_matrix(pose), _gt(drive, k))
            errors.append(err)
        odo = {stamp_key(o.header.stamp): o for _, o in c.odometry}
        assert set(keys) <= set(odo)
        last = odo[keys[-1]]
        assert last.header.frame_id == "odom_test" and last.child_frame_id == "velodyne"
        # the same T through the same transform_to_pose (quaternion) in both messages
        np.testing.assert_array_equal(pose_matrix(last), pose_matrix(c.pose_by_stamp[keys[-1]][1]))
        speed = np.linalg.norm([last.twist.twist.linear.x, last.twist.twist.linear.y])
        assert speed > 0  # 5 m between scans published at least 0.5 s apart
        # covariances from the registrations (core.covariance), growing along the trajectory
        pose_var = [np.diag(np.reshape(odo[k].pose.covariance, (6, 6))) for k in keys]
        assert np.all(pose_var[0] == 0)  # the first scan is the odom origin
        assert all(np.all(v > 0) and np.all(v < 1.0) for v in pose_var[1:]), pose_var
        assert pose_var[-1][:3].sum() > pose_var[1][:3].sum()
        assert np.all(np.diag(np.reshape(last.twist.covariance, (6, 6))) > 0)
        assert {"pose_std.xyz_m", "pose_std.rpy_deg", "clock"} <= set(diags[-1][2])
        assert diags[-1][2]["clock"] == "system_time"
        path = c.paths[-1][1]
        assert len(path.poses) == 4 and path.header.frame_id == "odom_test"
        assert [stamp_key(p.header.stamp) for p in path.poses] == keys[-4:]
        stages = [d[2]["exit_stage"] for d in diags]
        assert stages[0] == "none"
        assert all(s in ("prior", "global") or s.startswith("local_") for s in stages[1:])
        assert all(d[1].level[0] in (OK, WARN) for d in diags)
        lat = [float(d[2]["latency_s"]) for d in diags[1:]]
        print(
            f"\nconsecutive drive, {len(scans)} scans over "
            f"{np.linalg.norm(_gt(drive, len(scans) - 1)[:3, 3]):.1f} m: pose error per scan "
            f"{[round(e, 3) for e in errors]} m; exit stages {stages}; latency median "
            f"{np.median(lat):.3f} s"
        )
        assert max(errors) < 0.5

        res = c.call_reset()
        assert res is not None and res.success, res
        msg = c.cloud(scans[3], "velodyne")
        got = c.wait_diag(c.publish(msg), ANSWER_TIMEOUT)
        assert got is not None and got[2]["exit_stage"] == "none"
        key = stamp_key(msg.header.stamp)
        assert c.wait_until(lambda: key in c.pose_by_stamp, 10.0)
        atol = quaternion_round_trip_atol(np.float64, 0.0)  # I through its PoseStamped quaternion
        np.testing.assert_allclose(pose_matrix(c.pose_by_stamp[key][1]), np.eye(4), rtol=0, atol=atol)
        assert c.wait_until(lambda: stamp_key(c.paths[-1][1].header.stamp) == key, 10.0)
        assert len(c.paths[-1][1].poses) == 1
    assert node.last_rc == 0, node.output()
    assert "Traceback" not in node.output()
    try:
        import tf2_msgs.msg  # noqa: F401 - is it installed?
    except ImportError:  # said once, and pose / odometry / path are published anyway
        assert node.output().count("neither tf2_ros nor tf2_msgs is importable") == 1, node.output()


def test_malformed_clouds_give_errors_and_the_node_keeps_working(ros_context, drive):
    variants = malformed_variants()
    assert len(variants) >= 15
    with running_node(ros_context) as (node, c):
        first = c.send_until_processed([("points", c.drive_cloud(drive, 0, "velodyne"))], ANSWER_TIMEOUT)
        assert first is not None and first[1].level[0] == OK, node.output()
        for name, cf, words in variants:
            msg = cloud_fields_to_msg(cf, f"bad_{name}", c.now())
            got = c.wait_diag(c.publish(msg), ANSWER_TIMEOUT)
            assert got is not None, f"{name}: no diagnostic\n{node.output()}"
            _, status, values = got
            assert status.level[0] == ERROR, (name, status.message)
            assert words in status.message, (name, status.message)
            assert status.hardware_id == f"bad_{name}"
            assert values["exit_stage"] == "failed"
        key = c.publish(c.drive_cloud(drive, 1, "velodyne"))
        got = c.wait_diag(key, ANSWER_TIMEOUT)
        assert got is not None and got[1].level[0] in (OK, WARN), got and got[1].message
        assert got[2]["exit_stage"] != "failed"
        assert c.wait_until(lambda: key in c.pose_by_stamp, 10.0)
        err = relative_translation_error(pose_matrix(c.pose_by_stamp[key][1]), _gt(drive, 1))
        assert err < 0.5
        assert int(got[2]["jobs_processed"]) == int(first[2]["jobs_processed"]) + len(variants) + 1
        errors = [d for d in c.diagnostics if d[1].level[0] == ERROR]
        assert len(errors) == len(variants)
        assert node.alive()
    assert node.last_rc == 0
    error_lines = [ln for ln in node.output().splitlines() if ln.startswith("[ERROR]")]
    assert len(error_lines) == len(variants) and "truncated data" in "\n".join(error_lines)


# -- parameters -------------------------------------------------------------------------------------
def test_parameters_from_file_and_validated_on_set(ros_context, drive):
    params_file = str(REPO / "config" / "register_node.yaml")
    with running_node(ros_context, {"keyframe_distance": 2.5}, params_file=params_file) as (node, c):
        got = c.get_parameters(
            [
                "mode",
                "preset",
                "keyframe_distance",
                "queue_size",
                "overrides",
                "keyframe_policy",
                "use_sim_time",
            ]
        )
        assert got == {
            "mode": "consecutive",
            "preset": "kitti",
            "keyframe_distance": 2.5,
            "queue_size": 1,
            "overrides": [""],
            "keyframe_policy": "distance",
            "use_sim_time": False,
        }
        desc = c.describe_parameters(["keyframe_distance", "queue_size", "mode", "keyframe_policy"])
        kd = desc["keyframe_distance"]
        assert kd.description and not kd.read_only
        assert (kd.floating_point_range[0].from_value, kd.floating_point_range[0].to_value) == (0.0, 1000.0)
        qs = desc["queue_size"]
        assert qs.read_only and (qs.integer_range[0].from_value, qs.integer_range[0].to_value) == (1, 100)
        assert desc["mode"].read_only and "consecutive" in desc["mode"].additional_constraints
        assert "always" in desc["keyframe_policy"].additional_constraints
        results = dict(
            (n, (ok, why))
            for n, ok, why in c.set_parameters(
                {
                    "keyframe_distance": -1.0,
                    "keyframe_angle_deg": 3,
                    "mode": "pair",
                    "keyframe_policy": "sometimes",
                    "max_local_iterations": 6,
                    "odom_frame": "",
                }
            )
        )
        assert results["keyframe_distance"][0] is False and "out of range" in results["keyframe_distance"][1]
        assert results["keyframe_angle_deg"][0] is False and "type" in results["keyframe_angle_deg"][1]
        assert results["mode"][0] is False and "read-only" in results["mode"][1]
        assert results["keyframe_policy"][0] is False
        assert "'sometimes' is not one of" in results["keyframe_policy"][1]
        assert results["max_local_iterations"][0] is False
        assert "max_local_iterations = 6" in results["max_local_iterations"][1]
        assert results["odom_frame"][0] is False and "empty" in results["odom_frame"][1]
        ok = c.set_parameters(
            {
                "keyframe_policy": "always",
                "max_local_iterations": 0,
                "classifier_enabled": False,
                "odom_frame": "world",
            }
        )
        assert all(r[1] for r in ok), ok
        assert c.get_parameters(["keyframe_policy", "max_local_iterations"]) == {
            "keyframe_policy": "always",
            "max_local_iterations": 0,
        }
        assert (
            c.send_until_processed([("points", c.drive_cloud(drive, 0, "velodyne"))], ANSWER_TIMEOUT)
            is not None
        )
        key = c.publish(c.drive_cloud(drive, 1, "velodyne"))
        got = c.wait_diag(key, ANSWER_TIMEOUT)
        assert got is not None and got[2]["stages_run"] == "1"  # max_local_iterations 0
        assert c.wait_until(lambda: key in c.pose_by_stamp, 10.0)
        assert c.pose_by_stamp[key][1].header.frame_id == "world"
    assert node.last_rc == 0


@pytest.mark.parametrize(
    "args,words",
    [
        (["-p", "mode:=bogus"], "mode: 'bogus' is not one of ['consecutive', 'pair']"),
        (["-p", "queue_size:=0"], "queue_size out of range"),
        (["-p", "max_local_iterations:=6"], "max_local_iterations = 6"),
        (["-p", "keyframe_distance:=1"], "keyframe_distance"),
        (["--params-file", "/nonexistent/params.yaml"], "params.yaml"),
    ],
)
def test_bad_start_parameters_exit_2_with_the_reason(args, words):
    cmd = node_command() + args
    proc = subprocess.run(
        cmd, env=ros_env(), capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL
    )
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert words in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


# -- overload ---------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timing
def test_overload_keeps_queue_bounded_and_latency_low(ros_context, drive):
    """Input at 3x the processing rate for 20 s: the queue (size 1) stays bounded, every job is
    either processed or counted as dropped (counters), and the latency stays within a few
    processing periods (a generous bound: the figures are printed). The period is measured here
    (the node's processing_s), and the input rate follows it, so the test holds on a loaded
    machine too."""
    scans = drive["scans"]
    order = list(range(len(scans))) + list(range(len(scans) - 2, 0, -1))  # 0..5..1 ping-pong
    with running_node(ros_context, {"keyframe_policy": "always", "queue_size": 1}) as (node, c):
        # 1. the processing period, one scan at a time
        assert c.send_until_processed([("points", c.cloud(scans[0], "velodyne"))], ANSWER_TIMEOUT) is not None
        proc_seen = []
        for k in (1, 2, 3):
            got = c.wait_diag(c.publish(c.cloud(scans[k], "velodyne")), ANSWER_TIMEOUT)
            assert got is not None
            proc_seen.append(float(got[2]["processing_s"]))
        period0 = float(np.median(proc_seen))
        rss0 = process_usage(node.pid)["rss_bytes"]
        received0 = int(got[2]["messages_received"])
        # 2. overload: 3x the processing rate (median processing_s so far) for 20 s
        n0 = len(c.diagnostics)
        t_start = time.monotonic()
        t_next, sent = t_start, 0
        while time.monotonic() - t_start < 20.0:
            c.publish(c.cloud(scans[order[sent % len(order)]], "velodyne"))
            sent += 1
            period = float(np.median(proc_seen + [float(r[2]["processing_s"]) for r in c.diagnostics[n0:]]))
            t_next += period / 3.0
            time.sleep(max(0.0, t_next - time.monotonic()))
        t_end = time.monotonic()
        # 3. drain: every queued job processed or dropped, and then nothing more for a while

        def drained():
            t, _, v = c.diagnostics[-1]
            balanced = int(v["jobs_queued"]) == int(v["jobs_processed"]) + int(v["queue_drops"])
            return balanced and time.monotonic() - t > max(3 * period, 2.0)

        assert c.wait_until(drained, 180.0), c.diagnostics[-1][2]
        rss1 = process_usage(node.pid)["rss_bytes"]
        recs = c.diagnostics[n0:]
        assert len(recs) >= 4
        last = recs[-1][2]
        received = int(last["messages_received"]) - received0
        processed = int(last["jobs_processed"])
        drops = int(last["queue_drops"])
        assert int(last["jobs_queued"]) == processed + drops  # every job accounted for
        assert all(int(r[2]["queue_depth"]) <= 1 for r in recs)
        assert all(r[2]["queue_size"] == "1" for r in recs)
        proc = np.array([proc_seen[-1]] + [float(r[2]["processing_s"]) for r in recs])
        lat = np.array([float(r[2]["latency_s"]) for r in recs])  # message stamp -> publish
        in_node = np.array(
            [float(r[2]["queue_wait_s"]) + float(r[2]["processing_s"]) for r in recs]
        )  # callback -> publish
        period = float(np.median(proc[1:]))
        rate_ratio = sent / (t_end - t_start) * period
        ratios = lat / period
        # with queue_size 1 a job waits at most for the one in progress: its time in the node is
        # under its own plus the previous job's processing period
        two_periods = proc[1:] + proc[:-1]
        print(
            f"\noverload: processing period {period0:.3f} s before, {period:.3f} s during; sent "
            f"{sent} at {sent / (t_end - t_start):.2f} Hz = {rate_ratio:.1f}x the processing "
            f"rate; node received {received}, processed {len(recs)}, dropped {drops}; "
            f"latency / period: median {np.median(ratios):.2f}, p90 "
            f"{np.percentile(ratios, 90):.2f}, max {ratios.max():.2f} (stamp to callback: "
            f"median {np.median([float(r[2]['input_delay_s']) for r in recs]):.3f} s, max "
            f"{max(float(r[2]['input_delay_s']) for r in recs):.3f} s); time in node / (own + "
            f"previous period) max {np.max(in_node / two_periods):.2f}; RSS "
            f"{rss0 / 2**20:.0f} -> {rss1 / 2**20:.0f} MiB"
        )
        assert drops > 0  # it really was overloaded: the queue dropped
        assert received >= 0.5 * sent  # best-effort transport may lose a few
        assert processed + drops <= int(last["jobs_queued"]) <= received + received0
        assert np.median(ratios) < 5.0  # bounded by the queue, not by how long the input lasted
        assert rss1 - rss0 < 300 * 2**20  # nothing piles up
    assert node.last_rc == 0


# -- make run ---------------------------------------------------------------------------------------
def test_live_demo_runs_over_dds(tmp_path):
    """`make run`'s job, shortened: a 3-scan drive through a register_node subprocess."""
    import json
    import sys

    out = tmp_path / "demo.json"
    proc = subprocess.run(
        [sys.executable, "-m", "dipr_ros.ros.live_demo", "--scans", "3", "--json", str(out)],
        env=ros_env(),
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "register_node exited with code 0; OK" in proc.stdout
    assert "latency s" in proc.stdout and "exit" in proc.stdout
    report = json.loads(out.read_text())
    s = report["summary"]
    assert s["poses"] == 3 and s["success"] and s["final_error_m"] < 0.5
    assert set(s["exit_stages"]) <= {"prior", "global", "local_1", "local_2"}


# -- parameters applied in order (issue 11) ---------------------------------------------------------
def test_several_parameter_changes_before_a_scan_all_apply(ros_context, drive):
    """refine icp, then other parameters before the next scan: every change reaches the worker
    (the last one used to replace the pending pipeline). No local map: the pair ICP refines."""
    with running_node(ros_context, NO_MAP_NO_REFINE) as (node, c):
        assert (
            c.send_until_processed([("points", c.drive_cloud(drive, 0, "velodyne"))], ANSWER_TIMEOUT)
            is not None
        )
        results = c.set_parameters(
            {
                "refine": "icp",
                "classifier_enabled": False,
                "max_local_iterations": 1,
                "keyframe_distance": 2.0,
                "min_inliers_warn": 5,
            }
        )
        assert all(ok for _, ok, _ in results), results
        got = c.wait_diag(c.publish(c.drive_cloud(drive, 1, "velodyne")), ANSWER_TIMEOUT)
        assert got is not None, node.output()
        values = got[2]
        assert "time.refine_s" in values, values  # refine icp
        assert values["stages_run"] == "2"  # no classifier, max_local_iterations 1
    assert node.last_rc == 0


# -- REP 105 base frame with the parameter extrinsic (issue 11) -------------------------------------
def test_base_frame_with_the_parameter_extrinsic(ros_context, drive):
    from dipr_ros.ros.frames import extrinsic_matrix

    extrinsic = [1.2, 0.0, 1.8, 0.0, 0.05, 0.3]
    E = extrinsic_matrix(extrinsic)
    params = {
        "base_frame": "base_link",
        "base_to_sensor": extrinsic,
        "tf_timeout": 0.2,
        "keyframe_policy": "always",
    }
    with running_node(ros_context, params) as (node, c):
        keys = []
        for k in range(3):
            msg = c.drive_cloud(drive, k, "velodyne")
            got = (
                c.send_until_processed([("points", msg)], ANSWER_TIMEOUT)
                if k == 0
                else c.wait_diag(c.publish(msg), ANSWER_TIMEOUT)
            )
            assert got is not None and got[1].level[0] in (OK, WARN), node.output()
            assert got[2]["child_frame_id"] == "base_link"
            keys.append(stamp_key(msg.header.stamp))
        assert c.wait_until(lambda: len(c.odometry) >= 3, 10.0)
        odo = {stamp_key(o.header.stamp): o for _, o in c.odometry}
        for k, key in enumerate(keys):
            assert odo[key].child_frame_id == "base_link" and odo[key].header.frame_id == "odom"
            expected = E @ _gt(drive, k) @ inverse_transform(E)  # odom = base_link at scan 0
            assert relative_translation_error(pose_matrix(odo[key]), expected) < 0.5
        # another sensor frame with neither TF nor the parameter: an ERROR names what is missing
        from rclpy.parameter import Parameter

        empty = Parameter("base_to_sensor", Parameter.Type.DOUBLE_ARRAY, [])
        assert all(ok for _, ok, _ in c.set_parameters({"base_to_sensor": empty}))
        got = c.wait_diag(c.publish(c.drive_cloud(drive, 3, "lidar_2")), ANSWER_TIMEOUT)
        assert got is not None and got[1].level[0] == ERROR
        assert "no transform base_link -> 'lidar_2'" in got[1].message, got[1].message
    assert node.last_rc == 0
    assert "extrinsic base_link -> velodyne from parameter base_to_sensor" in node.output()


def test_tracking_lost_reanchors_and_the_path_goes_on(ros_context, drive):
    """Every registration rejected, no local map: with odometry.max_failures 2, scans 2 and 4
    re-anchor (WARN 'tracking lost', a pose with an inflated covariance); scans 1, 3 and 5 have no
    pose (ERROR); the path keeps the poses of scans 0, 2 and 4 (no reset)."""
    overrides = [
        "acceptance.min_sc_fraction=1.0",
        "odometry.local_map.enabled=false",
        "odometry.max_failures=2",
    ]
    params = {"odom_frame": "odom", "overrides": overrides, "max_local_iterations": 0}
    with running_node(ros_context, params) as (node, c):
        keys, diags = [], []
        for k in range(5):
            msg = c.drive_cloud(drive, k, "velodyne")
            key = stamp_key(msg.header.stamp)
            if k == 0:
                got = c.send_until_processed([("points", msg)], ANSWER_TIMEOUT)
            else:
                c.publish(msg)
                got = c.wait_diag(key, ANSWER_TIMEOUT)
            assert got is not None, f"scan {k}: no diagnostic\n{node.output()}"
            keys.append(key)
            diags.append(got)
        levels = [d[1].level[0] for d in diags]
        assert levels == [OK, ERROR, WARN, ERROR, WARN], [d[1].message for d in diags]
        assert diags[2][1].message.startswith("tracking lost") and diags[2][2]["tracking_gap"] == "true"
        assert diags[4][2]["odometry.tracking_lost"] == "2" and diags[4][2]["scan_index"] == "4"
        assert c.wait_until(lambda: keys[4] in c.pose_by_stamp and c.paths, 10.0)
        assert c.wait_until(lambda: stamp_key(c.paths[-1][1].header.stamp) == keys[4], 10.0)
        path = c.paths[-1][1]
        assert [stamp_key(p.header.stamp) for p in path.poses] == [keys[0], keys[2], keys[4]]
        assert keys[1] not in c.pose_by_stamp and keys[3] not in c.pose_by_stamp
        odo = {stamp_key(o.header.stamp): o for _, o in c.odometry}
        var = np.diag(np.reshape(odo[keys[4]].pose.covariance, (6, 6)))
        assert np.all(var[:3] >= 1.0)  # at least a keyframe spacing (1 m) of uncertainty
    assert node.last_rc == 0, node.output()
    assert "Traceback" not in node.output()
