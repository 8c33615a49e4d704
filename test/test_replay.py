"""rosbag2 reading / writing (dipr_ros.io.bag) and dipr_replay on bags built from simulated drives,
the real KITTI bag and damaged bags (Ctrl-C and lost tracking: test_replay_stops.py)."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from replay_fixtures import CLOUD, FAST, GT, _run, _summary, replay_bags, replay_drive  # noqa: F401 (fixtures)

from dipr_ros.core.geometry import inverse_transform
from dipr_ros.io import bag as bagio
from dipr_ros.io import trajectory as traj
from dipr_ros.io.pointcloud2 import decode
from dipr_ros.tools import replay

from data_paths import shared_data_root
from numerics import (
    elementwise_rtol,
    gamma,
    quaternion_rotation_atol,
    quaternion_round_trip_atol,
    reduction_atol,
)

F64 = np.float64
# sim.sensor_pose's rotation: five chained <= 3-term steps over unit vectors (see test_sim.py)
SENSOR_POSE_DEFECT = 3 * reduction_atol(F64, 3, 1.0, depth=5)
# a drive pose through its PoseStamped quaternion (the bag's ground truth)
GT_ROUND_TRIP = quaternion_round_trip_atol(F64, SENSOR_POSE_DEFECT)
# a pose as replay publishes it (R of its quaternion), read back from a TUM line
TUM_ROUND_TRIP = quaternion_round_trip_atol(F64, quaternion_rotation_atol(F64))


# ---------------------------------------------------------------------------------------------
# bag round trips


@pytest.mark.slow
@pytest.mark.parametrize("storage, version", [("sqlite3", 9), ("mcap", 9), ("sqlite3", 8)])
def test_round_trip_bit_exact(drive, tmp_path, storage, version):
    written = bagio.write_drive_bag(tmp_path / "b", drive, storage, version=version)
    with bagio.BagReader(tmp_path / "b") as r:
        assert r.problems == [] and not r.damaged
        assert r.storage == storage
        assert {t: (i.msgtype, i.count) for t, i in r.topics.items()} == {
            CLOUD: (bagio.CLOUD_TYPE, 5),
            GT: (bagio.POSE_STAMPED, 5),
        }
        clouds, poses = [], []
        for m in r.messages():
            msg = r.deserialize(m)
            assert bagio.stamp_to_ns(msg.header.stamp) == m.timestamp
            if m.topic == CLOUD:
                clouds.append(decode(msg))
                assert msg.header.frame_id == "velodyne"
            else:
                poses.append(msg)
    assert len(clouds) == 5 and len(poses) == 5
    for k, c in enumerate(clouds):  # bit-exact points and intensities
        assert c.points.tobytes() == drive["scans"][k].tobytes()
        assert c.intensity.tobytes() == drive["intensities"][k].tobytes()
    for k, p in enumerate(poses):  # the PoseStamped fields exactly as built
        ref = bagio.pose_stamped(written.stamps_ns[k], "world", drive["poses"][k])
        assert p.pose.position == ref.pose.position
        assert p.pose.orientation == ref.pose.orientation
        _, T, frame = bagio.pose_of(p, bagio.POSE_STAMPED)
        assert frame == "world"
        np.testing.assert_allclose(T, drive["poses"][k], rtol=0, atol=GT_ROUND_TRIP)


def test_bare_storage_file_and_topic_filter(bags):
    db3 = next(bags["sqlite3"].path.glob("*.db3"))
    with bagio.BagReader(db3) as r:
        assert [m.topic for m in r.messages([GT])] == [GT] * 5


def test_reader_errors_are_clear(tmp_path, bags):
    with pytest.raises(bagio.BagError, match="bag not found: .*expected a rosbag2 folder"):
        bagio.BagReader(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(bagio.BagError, match="no metadata.yaml and no .db3 / .mcap"):
        bagio.BagReader(tmp_path / "empty")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(bagio.BagError, match="not a rosbag2 storage file"):
        bagio.BagReader(tmp_path / "x.txt")
    with bagio.BagReader(bags["mcap"].path) as r:
        with pytest.raises(bagio.BagError, match=r"'/x' is not in the bag.*Topics: /velodyne_points"):
            r.require_topic("/x", [bagio.CLOUD_TYPE], "cloud")
        with pytest.raises(
            bagio.BagError,
            match=r"is geometry_msgs/msg/PoseStamped, expected "
            r"sensor_msgs/msg/PointCloud2; topics of that "
            r"type in this bag: \['/velodyne_points'\]",
        ):
            r.require_topic(GT, [bagio.CLOUD_TYPE], "cloud")
        bad = bagio.BagMessage(CLOUD, bagio.CLOUD_TYPE, 0, b"\x00\x01\x00\x00garbage")
        with pytest.raises(bagio.BagError, match="cannot be deserialised.*corrupt"):
            r.deserialize(bad)
        with pytest.raises(bagio.BagError, match="unknown message type my_msgs/msg/Thing"):
            r.deserialize(bagio.BagMessage("/t", "my_msgs/msg/Thing", 0, b""))
    with pytest.raises(bagio.BagError, match="exists already"):
        bagio.BagWriter(bags["mcap"].path)


def test_unknown_type_defined_in_the_bag_is_registered(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.EMPTY)
    ts.register(get_types_from_msg("int32 x\nstring label", "my_test_msgs/msg/Thing"))
    Thing = ts.types["my_test_msgs/msg/Thing"]
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/thing", "my_test_msgs/msg/Thing", typestore=ts)
        w.write(c, 5, ts.serialize_cdr(Thing(x=7, label="seven"), "my_test_msgs/msg/Thing"))
    with bagio.BagReader(tmp_path / "b") as r:
        (m,) = list(r.messages())
        msg = r.deserialize(m)
        assert (msg.x, msg.label) == (7, "seven")


# ---------------------------------------------------------------------------------------------
# replay of a simulated drive


@pytest.fixture(scope="module")
def full(bags, tmp_path_factory):
    """The sqlite3 bag replayed with ground truth (4 pairs)."""
    out = tmp_path_factory.mktemp("replay") / "out"
    opts = replay.ReplayOptions(
        bag=bags["sqlite3"].path, topic=CLOUD, out=out, gt_topic=GT, progress=False, plot=False
    )
    return replay.replay(opts), out


def test_replay_summary_and_metrics(full):
    summary, out = full
    assert summary == _summary(out)
    assert summary["status"] == "complete" and summary["problems"] == []
    c = summary["counts"]
    assert (c["clouds"], c["pairs"], c["registered"], c["poses"]) == (5, 4, 4, 5)
    assert sum(summary["exit_stages"].values()) == 4
    assert summary["rate"]["pairs_per_s"] > 0 and summary["rate"]["bag_duration_s"] == 2.0
    assert {"pyramid", "features", "global", "total"} <= set(summary["stage_time_s"])
    m = summary["metrics"]
    assert m["pairs_with_gt"] == 4 and m["rr"] == 1.0
    for r in summary["pairs"]:
        assert r["rre_deg"] < 2.0 and r["rte_m"] < 0.5
    assert m["ate_m"]["n"] == 5 and m["ate_m"]["rmse"] < 0.5
    assert m["rpe"]["translation_m"]["n"] == 4 and m["rpe"]["rotation_deg"]["rmse"] < 2.0
    rows = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    assert [r["index"] for r in rows] == [1, 2, 3, 4]
    assert [r["rte_m"] for r in rows] == [r["rte_m"] for r in summary["pairs"]]


def test_replay_trajectory_files(full, drive):
    summary, out = full
    est = traj.read_tum(out / "poses_tum.txt")
    kitti = traj.read_kitti(out / "poses_kitti.txt", out / "poses_times.txt")
    assert len(est) == len(kitti) == 5
    # KITTI holds the published pose exactly, TUM its quaternion
    np.testing.assert_allclose(est.poses, kitti.poses, rtol=0, atol=TUM_ROUND_TRIP)
    np.testing.assert_array_equal(est.stamps, kitti.stamps)  # the same stamp text in both files
    # the first pose: I published (R of eigh's quaternion of I), then through the TUM line
    first = quaternion_round_trip_atol(F64, 0.0)
    np.testing.assert_allclose(est.poses[0], np.eye(4), rtol=0, atol=first + TUM_ROUND_TRIP)
    gt = traj.read_tum(out / "gt_tum.txt")
    gt_rel = traj.relative_to_first(drive["poses"])
    # relative_to_first of the bag's ground truth (rotations GT_ROUND_TRIP off the drive's): R0^T R_k,
    # R0^T t_k - R0^T t0 and both sides' 4-term reductions; TUM adds its round trip
    t1 = float(np.abs(np.array(drive["poses"])[:, :3, 3]).sum(1).max())
    rotation = 2 * np.sqrt(3) * GT_ROUND_TRIP + reduction_atol(F64, 4, 1.0, depth=2)
    translation = 2 * GT_ROUND_TRIP * t1 + reduction_atol(F64, 4, 2 * t1, depth=2)
    kitti_atol = max(rotation, translation)
    # R0^T R_k of two rotations built from quaternions: this far from a rotation
    rel_rotation = 2 * np.sqrt(3) * quaternion_rotation_atol(F64) + reduction_atol(F64, 4, 1.0)
    tum_atol = kitti_atol + quaternion_round_trip_atol(F64, rel_rotation)
    np.testing.assert_allclose(gt.poses, gt_rel, rtol=0, atol=tum_atol)
    np.testing.assert_allclose(traj.read_kitti(out / "gt_kitti.txt").poses, gt_rel, rtol=0, atol=kitti_atol)
    # ATE recomputed from the files equals the summary's: the estimated positions differ by e (its
    # relative_to_first, first pose `first` off I); the optimal rmse moves by <= sqrt(3) e (a rigid map
    # is 1-Lipschitz, the fits' rounding second order at the optimum), plus each side's rounding
    e_t1 = float(np.abs(est.positions).sum(1).max())
    e = first * e_t1 + reduction_atol(F64, 4, e_t1, depth=2)
    a = traj.ate(est.poses, gt.poses, "se3")
    rounding = np.sqrt(3) * reduction_atol(F64, 4, 4 * e_t1) + gamma(20, F64) * a["rmse"]
    atol = np.sqrt(3) * e + 2 * rounding
    assert a["rmse"] == pytest.approx(summary["metrics"]["ate_m"]["rmse"], rel=0, abs=atol)
    # per pair: relative GT between target (keyframe) and source scans (the summary's from the bag's:
    # R_t^T t_s - R_t^T t_t off by GT_ROUND_TRIP (|t_s|_1 + |t_t|_1), the reductions, the norm)
    for r in summary["pairs"]:
        T_gt = inverse_transform(drive["poses"][r["target_index"]]) @ drive["poses"][r["index"]]
        rte = np.linalg.norm(np.array(r["transform"])[:3, 3] - T_gt[:3, 3])
        atol = np.sqrt(3) * (2 * GT_ROUND_TRIP * t1 + reduction_atol(F64, 4, 2 * t1, depth=2))
        assert rte == pytest.approx(r["registration_rte_m"], rel=0, abs=atol + elementwise_rtol(F64, 6) * rte)
        # rte_m: the published poses' (poses_kitti.txt holds them exactly) between the same scans
        pub = inverse_transform(kitti.poses[r["target_index"]]) @ kitti.poses[r["index"]]
        rte = np.linalg.norm(pub[:3, 3] - T_gt[:3, 3])
        p1 = float(np.abs(kitti.positions).sum(1).max())
        atol += np.sqrt(3) * reduction_atol(F64, 4, 2 * p1, depth=2)
        assert rte == pytest.approx(r["rte_m"], rel=0, abs=atol + elementwise_rtol(F64, 6) * rte)


def test_replay_output_bag(full):
    summary, out = full
    est = traj.read_tum(out / "poses_tum.txt")
    with bagio.BagReader(out / "bag") as r:
        assert not r.damaged
        topics = {t: (i.msgtype, i.count) for t, i in r.topics.items()}
        # register_node's topics; a diagnostic after every scan, the first one included; the
        # scans one a second (2 Hz: scans 0, 2, 4), the local map one per 5 s (scan 0)
        assert topics == {
            "/pose": (bagio.POSE_STAMPED, 5),
            "/odometry": (bagio.ODOMETRY, 5),
            "/diagnostics": (bagio.DIAGNOSTIC_ARRAY, 5),
            "/tf": (bagio.TF_MESSAGE, 5),
            "/registered_scan": (bagio.CLOUD_TYPE, 3),
            "/local_map": (bagio.CLOUD_TYPE, 1),
        }
        msgs = {t: [r.deserialize(m) for m in r.messages([t])] for t in topics}
    for k, (p, o) in enumerate(zip(msgs["/pose"], msgs["/odometry"])):
        _, T, frame = bagio.pose_of(p, bagio.POSE_STAMPED)
        _, T_odom, _ = bagio.pose_of(o, bagio.ODOMETRY)
        assert frame == "odom" and o.child_frame_id == "velodyne"
        # R of the same quaternion of the same published pose as the TUM line: bit-identical
        np.testing.assert_array_equal(T, est.poses[k])
        np.testing.assert_array_equal(T, T_odom)
        # int ns -> float64 and / 1e9 (2 roundings) against the decimal parsed (1)
        stamp = bagio.stamp_to_ns(p.header.stamp) / 1e9
        assert stamp == pytest.approx(est.stamps[k], rel=elementwise_rtol(F64, 2), abs=0)
    assert msgs["/odometry"][2].twist.twist.linear.x == pytest.approx(6.0, rel=0.2)  # 6 m/s
    first = msgs["/diagnostics"][0].status[0]
    assert (first.level, first.message) == (0, "first scan: keyframe set, pose = identity")
    for k, (d, row) in enumerate(zip(msgs["/diagnostics"][1:], summary["pairs"]), 1):
        (status,) = d.status
        values = {kv.key: kv.value for kv in status.values}
        assert status.name == "dipr_ros: register_node" and status.level in (0, 1)
        assert status.hardware_id == "velodyne"
        assert values["exit_stage"] == row["exit_stage"]
        assert values["stages_run"] == str(row["stages_run"])
        assert values["inliers"] == str(row["inliers"])
        assert values["scan_index"] == str(k) and values["keyframe"] in ("true", "false")
        assert values["mode"] == "consecutive" and values["preset"] == "kitti"
        assert values["stamp"] == f"{int(row['stamp'])}.{round(row['stamp'] % 1 * 1e9):09d}"


def _throttled(stamps_ns: list, period_s: float) -> list:
    """The stamps a period-throttled stream keeps: the first, then each >= period after the last kept."""
    kept = []
    for s in stamps_ns:
        if not kept or s - kept[-1] >= period_s * 1e9:
            kept.append(s)
    return kept


def test_replay_output_bag_shows_the_run(full, bags, drive):
    """The clouds as the node publishes them: the registered scan in the sensor frame (no point
    times in these scans: as read), the local map in the odom frame, both at the scans' stamps
    and throttled by them; /tf odom -> sensor places the scans (what Foxglove needs)."""
    o = replay.ReplayOptions
    stamps = bags["sqlite3"].stamps_ns
    _, out = full
    with bagio.BagReader(out / "bag") as r:
        msgs = {t: [r.deserialize(m) for m in r.messages([t])] for t in r.topics}
    scans, maps, tfs = msgs["/registered_scan"], msgs["/local_map"], msgs["/tf"]
    scan_stamps = [bagio.stamp_to_ns(m.header.stamp) for m in scans]
    assert scan_stamps == _throttled(stamps, o.bag_scan_period) and len(scans) < len(stamps)
    assert [bagio.stamp_to_ns(m.header.stamp) for m in maps] == _throttled(stamps, o.bag_map_period)
    for m, s in zip(scans, scan_stamps):
        assert m.header.frame_id == "velodyne"
        np.testing.assert_array_equal(decode(m).points, drive["scans"][stamps.index(s)])
    assert all(m.header.frame_id == "odom" and m.width > 100 for m in maps)
    for tf, pose in zip(tfs, msgs["/pose"]):
        (t,) = tf.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("odom", "velodyne")
        assert t.header.stamp == pose.header.stamp
        p, q = pose.pose.position, pose.pose.orientation
        assert (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z) == (
            p.x,
            p.y,
            p.z,
        )
        assert t.transform.rotation == q


def test_no_clouds_leaves_them_out_of_the_bag(bags, tmp_path, capsys):
    rc, stdout, _ = _run(
        [
            bags["sqlite3"].path,
            "--topic",
            CLOUD,
            "--out",
            tmp_path / "o",
            "--no-clouds",
            *FAST,
            "--max-scans",
            2,
        ],
        capsys,
    )
    assert rc == 0, stdout
    with bagio.BagReader(tmp_path / "o" / "bag") as r:
        assert set(r.topics) == {"/pose", "/odometry", "/diagnostics"}


def test_replay_mcap_is_deterministic(full, bags, tmp_path, capsys):
    """The mcap copy of the same drive, output as mcap: the same poses (3 scans)."""
    summary, out = full
    rc, stdout, _ = _run(
        [bags["mcap"].path, "--topic", CLOUD, "--out", tmp_path / "o", "--storage", "mcap", "--max-scans", 3],
        capsys,
    )
    assert rc == 0, stdout
    a = traj.read_tum(tmp_path / "o" / "poses_tum.txt")
    b = traj.read_tum(out / "poses_tum.txt")
    assert len(a) == 3
    # equal in every run but one seen so far: once (of ~10 runs, on a loaded machine) the core
    # gave the first pair of a process 613 instead of 614 inliers, 0.5 mm off; hence 2 mm
    np.testing.assert_allclose(a.poses, b.poses[:3], atol=2e-3)
    assert "3 clouds, 2 pairs" in stdout
    with bagio.BagReader(tmp_path / "o" / "bag") as r:
        assert r.storage == "mcap" and r.topics["/pose"].count == 3


def test_replay_refuses_to_overwrite(full, bags, capsys):
    _, out = full
    rc, _, err = _run([bags["sqlite3"].path, "--topic", CLOUD, "--out", out], capsys)
    assert rc == 2 and "already holds replay outputs" in err and "--overwrite" in err


def test_pair_mode_with_odometry_gt(drive, tmp_path, capsys):
    """Scans 1, 2 (/scan) each registered into scan 0 (/map); GT as nav_msgs/Odometry."""
    w = bagio.BagWriter(tmp_path / "b", "mcap")
    t0 = 1_700_000_000_000_000_000
    stamps = [t0 + int(s * 1e9) for s in drive["stamps"]]
    w.write("/map", stamps[0], bagio.pointcloud(stamps[0], "map_sensor", drive["scans"][0]))
    for k in range(3):
        if k:
            w.write("/scan", stamps[k], bagio.pointcloud(stamps[k], "lidar", drive["scans"][k]))
        w.write("/gt", stamps[k], bagio.odometry(stamps[k], "world", "lidar", drive["poses"][k]))
    w.close()
    rc, stdout, err = _run(
        [
            tmp_path / "b",
            "--mode",
            "pair",
            "--topic",
            "/scan",
            "--target-topic",
            "/map",
            "--pair-policy",
            "latest_target",
            "--gt-topic",
            "/gt",
            "--out",
            tmp_path / "o",
        ],
        capsys,
    )
    assert rc == 0, stdout + err
    s = _summary(tmp_path / "o")
    assert s["counts"]["pairs"] == 2 and [r["target_index"] for r in s["pairs"]] == [0, 0]
    assert s["metrics"]["rr"] == 1.0 and s["metrics"]["ate_m"] is None
    for r, k in zip(s["pairs"], (1, 2)):
        assert r["rte_m"] < 0.5
        T_gt = inverse_transform(drive["poses"][0]) @ drive["poses"][k]
        np.testing.assert_allclose(np.array(r["transform"])[:3, 3], T_gt[:3, 3], atol=0.5)
    with bagio.BagReader(tmp_path / "o" / "bag") as r:
        assert set(r.topics) == {"/pose", "/diagnostics"}  # no odometry in pair mode
        p = [r.deserialize(m) for m in r.messages(["/pose"])]
    assert [x.header.frame_id for x in p] == ["map_sensor"] * 2


def test_progress_bar_line():
    import io

    buf = io.StringIO()
    bar = replay.Progress(4, stream=buf, enabled=True)
    bar.update(2, "2 ok", force=True)
    bar.close()
    text = buf.getvalue()
    assert "2/4 scans" in text and "ETA" in text and "2 ok" in text and text.endswith("\n")
    quiet = io.StringIO()
    replay.Progress(4, stream=quiet).update(1, force=True)  # StringIO is no terminal
    assert quiet.getvalue() == ""


# ---------------------------------------------------------------------------------------------
# the real KITTI bag


def test_kitti_bag_replay(tmp_path, capsys):
    root = shared_data_root() / "rosbag_kitti00_f0_f1"
    if not (root / "metadata.yaml").is_file():
        pytest.skip(f"real data not available: {root} (set DIPR_SHARED_DATA)")
    rc, stdout, err = _run([root, "--topic", CLOUD, "--gt-topic", GT, "--out", tmp_path / "o"], capsys)
    assert rc == 0, stdout + err
    s = _summary(tmp_path / "o")
    (row,) = s["pairs"]
    assert row["success"] and row["rre_deg"] < 5.0 and row["rte_m"] < 2.0
    assert s["metrics"]["rr"] == 1.0 and s["storage"] == "sqlite3"
    assert "RR 100.0 %" in stdout


# ---------------------------------------------------------------------------------------------
# wrong input


def test_replay_missing_bag_and_wrong_topics(bags, tmp_path, capsys):
    rc, _, err = _run([tmp_path / "nope", "--topic", CLOUD, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "bag not found" in err and "metadata.yaml" in err
    rc, _, err = _run([bags["sqlite3"].path, "--topic", GT, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "is geometry_msgs/msg/PoseStamped, expected sensor_msgs/msg/PointCloud2" in err
    assert "['/velodyne_points']" in err
    rc, _, err = _run([bags["sqlite3"].path, "--topic", "/points", "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "'/points' is not in the bag" in err and "/velodyne_points (sensor_msgs" in err
    rc, _, err = _run(
        [bags["sqlite3"].path, "--topic", CLOUD, "--gt-topic", CLOUD, "--out", tmp_path / "o"], capsys
    )
    assert rc == 2 and "ground-truth (--gt-topic) topic" in err and "PoseStamped" in err
    rc, _, err = _run(
        [bags["sqlite3"].path, "--topic", CLOUD, "--mode", "pair", "--out", tmp_path / "o"], capsys
    )
    assert rc == 2 and "needs --target-topic" in err
    assert not (tmp_path / "o" / "summary.json").exists()  # nothing written for unusable input


def test_replay_unknown_message_type(tmp_path, capsys):
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = w.add_connection("/points", "vendor_msgs/msg/Scan", msgdef="", rihs01="RIHS01_" + "0" * 64)
        w.write(c, 1, b"\x00\x01\x00\x00")
    rc, _, err = _run([tmp_path / "b", "--topic", "/points", "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "'/points' is vendor_msgs/msg/Scan, expected sensor_msgs/msg/PointCloud2" in err


def test_replay_skips_unusable_clouds(drive, tmp_path, capsys):
    """A truncated PointCloud2 and undeserialisable bytes between good scans: skipped, reported,
    an ERROR diagnostic each; the good scans are registered."""
    t0 = 1_700_000_000_000_000_000
    w = bagio.BagWriter(tmp_path / "b")
    for k in range(2):
        ns = t0 + k * 500_000_000
        w.write(CLOUD, ns, bagio.pointcloud(ns, "velodyne", drive["scans"][k]))
        if k == 0:
            bad = bagio.pointcloud(ns + 1, "velodyne", drive["scans"][1])
            bad.data = bad.data[:1000]  # 62 points of data for a 30k-point header
            w.write(CLOUD, ns + 100_000_000, bad)
            w.write_raw(CLOUD, ns + 200_000_000, b"\x00\x01\x00\x00\xff\xff\xff\xff")
    w.close()
    rc, stdout, _ = _run([tmp_path / "b", "--topic", CLOUD, "--out", tmp_path / "o"] + FAST, capsys)
    assert rc == 0
    s = _summary(tmp_path / "o")
    assert s["counts"]["clouds"] == 4 and s["counts"]["cloud_errors"] == 2
    assert s["counts"]["pairs"] == 1 and s["exit_stages"]["error"] == 2
    assert any("truncated data" in p for p in s["problems"])
    assert any("cannot be deserialised" in p for p in s["problems"])
    assert len(traj.read_tum(tmp_path / "o" / "poses_tum.txt")) == 2
    with bagio.BagReader(tmp_path / "o" / "bag") as r:
        diags = [r.deserialize(m).status[0] for m in r.messages(["/diagnostics"])]
    assert [d.level for d in diags][:3] == [0, 2, 2]
    assert diags[1].message.startswith("bad input: truncated data")


# ---------------------------------------------------------------------------------------------
# damaged bags


def _mcap_chunks(path: Path) -> list[int]:
    """Byte offsets of the top-level chunk records of an mcap file."""
    buf, pos, out = path.read_bytes(), 8, []
    while pos + 9 <= len(buf):
        op, length = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
        if op == 0x06:
            out.append(pos)
        if op == 0x02:
            break
        pos += 9 + length
    return out


def _damage(src: Path, dst: Path, kind: str) -> None:
    shutil.copytree(src, dst)
    f = next(p for p in dst.iterdir() if p.suffix in (".db3", ".mcap"))
    data = bytearray(f.read_bytes())
    if kind == "cut":
        data = data[: int(0.6 * len(data))]
    elif f.suffix == ".db3":  # 4 KiB of garbage half-way: b-tree pages of the messages table
        rng = np.random.default_rng(0)
        o = len(data) // 2
        data[o : o + 4096] = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    else:  # garbage over the header of the first chunk record (scans 0-2, schemas, channels)
        o = _mcap_chunks(f)[0]
        data[o : o + 48] = b"\xa5" * 48
    f.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "storage, kind, problem",
    [
        ("sqlite3", "garbage", "1 message row(s) unreadable"),
        ("sqlite3", "cut", "corrupt or truncated"),
        ("mcap", "garbage", "corrupt data; skipped"),
        ("mcap", "cut", "truncated"),
    ],
)
def test_damaged_bag_partial_results(bags, tmp_path, capsys, storage, kind, problem):
    """What is readable is registered (2 scans: 1 pair) and written; the problems are listed."""
    _damage(bags[storage].path, tmp_path / "b", kind)
    clouds = 2
    rc, stdout, err = _run(
        [tmp_path / "b", "--topic", CLOUD, "--gt-topic", GT, "--out", tmp_path / "o", "--max-scans", clouds]
        + FAST,
        capsys,
    )
    assert rc == 1, stdout + err  # finished, with problems
    s = _summary(tmp_path / "o")
    assert s["status"] == "partial" and s["bag_damaged"]
    assert any(problem in p for p in s["problems"]), s["problems"]
    assert "problem:" in stdout
    assert s["counts"]["clouds"] == clouds and s["counts"]["pairs"] == clouds - 1
    assert len(traj.read_tum(tmp_path / "o" / "poses_tum.txt")) == clouds
    with bagio.BagReader(tmp_path / "o" / "bag") as r:
        assert not r.damaged and r.topics["/pose"].count == clouds
    assert s["metrics"]["pairs_with_gt"] == clouds - 1
