"""dipr_replay on the readers' inputs: the real raw22 bag's clouds written here as .bin / .pcd /
.ply / .npy folders and as a ROS 1 bag replay to the rosbag2 replay's poses, bit for bit; a bad
file is one unusable cloud; a folder of .pcd files goes to a trajectory and a plot in one command;
pair mode on a ROS 1 bag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dipr_ros.io.bag_messages import pose_of
from dipr_ros.io.bag_reader import BagReader
from dipr_ros.io.pairs import read_pairs
from dipr_ros.io.pointcloud2 import decode
from dipr_ros.io.readers import Scan, cloud_message
from dipr_ros.io.ros_types import CLOUD_TYPE, stamp_to_ns
from dipr_ros.sim import lidar_drive
from dipr_ros.tools import replay

from data_paths import shared_data_root
from scan_inputs import write_folder, write_ros1_bag, write_tum

CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"
SCANS = 8  # of raw22's 22: enough for keyframes and the prior stage, short enough for the CPU


def _run(argv, capsys, plot=False):
    rc = replay.main([str(a) for a in argv] + ["--no-progress"] + ([] if plot else ["--no-plot"]))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def raw22(tmp_path_factory):
    """raw22's first SCANS clouds (decoded: points, intensity, header stamp) and ground truth, and
    the rosbag2 replay of them (the reference)."""
    bag = shared_data_root() / "rosbag_kitti_raw22"
    if not (bag / "metadata.yaml").is_file():
        pytest.skip(f"real data not available: {bag} (set DIPR_SHARED_DATA)")
    clouds, stamps, gt, items = [], [], [], []
    with BagReader(bag) as r:
        for m in r.messages([CLOUD, GT]):
            msg = r.deserialize(m)
            if m.topic == CLOUD and len(clouds) < SCANS:
                d = decode(msg)
                clouds.append((d.points, d.intensity))
                stamps.append(stamp_to_ns(msg.header.stamp))
                items.append((CLOUD, m.timestamp, CLOUD_TYPE, msg))
            elif m.topic == GT:
                gt.append(pose_of(msg, m.msgtype)[:2])
                items.append((GT, m.timestamp, m.msgtype, msg))
    root = tmp_path_factory.mktemp("raw22")
    out = root / "ref"
    rc = replay.main([str(bag), "--topic", CLOUD, "--max-scans", str(SCANS), "--out", str(out)] + _QUIET)
    assert rc == 0
    return {
        "bag": bag,
        "root": root,
        "clouds": clouds,
        "stamps": stamps,
        "gt": gt,
        "items": items,
        "ref": out,
    }


_QUIET = ["--no-progress", "--no-plot"]


@pytest.mark.parametrize("suffix", [".bin", ".pcd", ".ply", ".npy"])
def test_scan_folder_replays_like_the_rosbag2(raw22, tmp_path, capsys, suffix):
    folder = write_folder(tmp_path / "scans", raw22["clouds"], suffix, raw22["stamps"])
    rc, out, err = _run([folder, "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    s = _summary(tmp_path / "out")
    assert s["status"] == "complete" and s["topic"] == "/points" and s["counts"]["clouds"] == SCANS
    assert s["storage"] == f"folder of {suffix} scans"
    for name in ("poses_tum.txt", "poses_kitti.txt", "poses_times.txt"):
        assert (tmp_path / "out" / name).read_bytes() == (raw22["ref"] / name).read_bytes(), name


def test_ros1_bag_replays_like_the_rosbag2(raw22, tmp_path, capsys):
    bag = write_ros1_bag(tmp_path / "raw22.bag", raw22["items"])
    rc, out, err = _run([bag, "--topic", CLOUD, "--max-scans", SCANS, "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    assert _summary(tmp_path / "out")["storage"] == "rosbag1"
    for name in ("poses_tum.txt", "poses_kitti.txt"):
        assert (tmp_path / "out" / name).read_bytes() == (raw22["ref"] / name).read_bytes(), name


# a velodyne -> camera 0 calibration like KITTI's (axes permuted, a few cm offset)
TR = np.array([[0.0, -1.0, 0.0, -0.004], [0.0, 0.0, -1.0, -0.076], [1.0, 0.0, 0.0, -0.272], [0, 0, 0, 1]])


@pytest.mark.parametrize("form", ["tum", "kitti", "kitti+calib"])
def test_ground_truth_file_gives_the_bag_topics_metrics(raw22, tmp_path, capsys, form):
    """--gt FILE gives the metrics --gt-topic gives: the bag's ground truth as a TUM file, as KITTI
    poses (pose i at scan i), and as KITTI camera poses Tr P Tr^-1 with a calib.txt holding Tr."""
    ref = tmp_path / "ref"
    argv = ["--max-scans", SCANS, "--out"]
    assert _run([raw22["bag"], "--topic", CLOUD, "--gt-topic", GT] + argv + [ref], capsys)[0] == 0
    gt_stamps = [s for s, _ in raw22["gt"]]
    assert gt_stamps[:SCANS] == raw22["stamps"]  # pose i is at scan i
    extra = []
    if form == "tum":
        gt = write_tum(tmp_path / "gt_tum.txt", raw22["gt"])
    else:
        poses = [T for _, T in raw22["gt"]]
        if form == "kitti+calib":
            poses = [TR @ T @ np.linalg.inv(TR) for T in poses]
            (tmp_path / "calib.txt").write_text("Tr: " + " ".join(repr(float(v)) for v in TR[:3].reshape(-1)))
            extra = ["--calib", tmp_path / "calib.txt"]
        gt = tmp_path / "00.txt"
        gt.write_text("".join(" ".join(repr(float(v)) for v in T[:3].reshape(-1)) + "\n" for T in poses))
        extra += ["--gt-format", "kitti"]
    folder = write_folder(tmp_path / "scans", raw22["clouds"], ".bin", raw22["stamps"])
    rc, out, err = _run([folder, "--gt", gt] + extra + argv + [tmp_path / "out"], capsys)
    assert rc == 0, err
    a, b = _summary(ref)["metrics"], _summary(tmp_path / "out")["metrics"]
    assert b is not None and b.keys() == a.keys()
    # the file's poses went through a TUM line: the metrics agree far within a millimetre / degree
    _same_metrics(a, b)


def _same_metrics(a: dict, b: dict) -> None:
    """The metrics of the same poses against the same ground truth, one through a TUM line: far
    within a millimetre / a thousandth of a degree."""
    assert a["pairs_with_gt"] == b["pairs_with_gt"] > 0 and a["rr"] == b["rr"]
    for k in ("rre_deg", "rte_m"):
        assert b[k]["median"] == pytest.approx(a[k]["median"], abs=1e-3), k
    assert b["ate_m"]["n"] == a["ate_m"]["n"]
    assert b["ate_m"]["rmse"] == pytest.approx(a["ate_m"]["rmse"], abs=1e-3)


def test_bad_file_is_one_unusable_cloud(raw22, tmp_path, capsys):
    folder = write_folder(tmp_path / "scans", raw22["clouds"], ".pcd")
    bad = folder / "scan_0003.pcd"
    bad.write_text(bad.read_bytes().decode("latin-1").replace("FIELDS x y z", "FIELDS x y w", 1), "latin-1")
    rc, out, err = _run([folder, "--rate", 10, "--out", tmp_path / "out"], capsys)
    s = _summary(tmp_path / "out")
    assert s["counts"]["clouds"] == SCANS and s["counts"]["cloud_errors"] == 1, s["counts"]
    line = next(p for p in s["problems"] if "scan_0003.pcd" in p)
    assert "scan_0003.pcd: field 'z' missing; expected x, y, z" in line
    assert len((tmp_path / "out" / "poses_tum.txt").read_text().splitlines()) == SCANS - 1


def test_pcd_folder_to_trajectory_and_plot_in_one_command(tmp_path, capsys, monkeypatch):
    """`dipr_replay path/to/pcd_folder --rate 10`: no topic, no times.txt, the default output."""
    drive = lidar_drive(seed=3, num_scans=4, speed_mps=6.0, rate_hz=2.0, azimuth_steps=500)
    folder = write_folder(tmp_path / "pcd_folder", list(zip(drive["scans"], drive["intensities"])), ".pcd")
    monkeypatch.chdir(tmp_path)
    rc, out, err = _run([folder, "--rate", 10], capsys, plot=True)
    assert rc == 0, err
    out_dir = tmp_path / "dipr_replay_pcd_folder"
    s = _summary(out_dir)
    assert s["status"] == "complete" and s["counts"]["registered"] == 3
    assert (out_dir / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stamps = [float(line.split()[0]) for line in (out_dir / "poses_tum.txt").read_text().splitlines()]
    assert stamps == pytest.approx([0.0, 0.1, 0.2, 0.3], abs=1e-3)  # the first at 1 ns


def test_pair_mode_on_a_ros1_bag_and_on_folders(tmp_path, capsys):
    """Pair mode reads a ROS 1 bag as it reads a rosbag2 (each /a cloud into the /b cloud), and
    two folders (--target) as that bag."""
    drive = lidar_drive(seed=3, num_scans=3, speed_mps=6.0, rate_hz=2.0, azimuth_steps=500)
    items = []
    for k in range(2):
        ns = 1_700_000_000_000_000_000 + k * 500_000_000
        src = cloud_message(Scan(ns, drive["scans"][k + 1], drive["intensities"][k + 1], "velodyne"))
        tgt = cloud_message(Scan(ns, drive["scans"][k], drive["intensities"][k], "velodyne"))
        items += [("/a", ns, CLOUD_TYPE, src), ("/b", ns, CLOUD_TYPE, tgt)]
    bag = write_ros1_bag(tmp_path / "pairs.bag", items)
    argv = ["--mode", "pair", "--topic", "/a", "--target-topic", "/b", "--out", tmp_path / "out"]
    rc, out, err = _run([bag] + argv, capsys)
    assert rc == 0, err
    s = _summary(tmp_path / "out")
    assert s["counts"]["pairs"] == 2 and s["counts"]["registered"] == 2, s["counts"]
    for k, row in enumerate(
        json.loads(x) for x in (tmp_path / "out" / "pairs.jsonl").read_text().splitlines()
    ):
        T = np.array(row["transform"])  # target_T_source: the step from scan k to scan k + 1
        step = np.linalg.inv(drive["poses"][k]) @ drive["poses"][k + 1]
        assert np.linalg.norm(T[:3, 3] - step[:3, 3]) < 0.2
    stamps = [1_700_000_000_000_000_000 + k * 500_000_000 for k in range(2)]
    clouds = list(zip(drive["scans"], drive["intensities"]))
    src = write_folder(tmp_path / "src", clouds[1:], ".bin", stamps)
    tgt = write_folder(tmp_path / "tgt", clouds[:2], ".bin", stamps)
    rc, out, err = _run([src, "--mode", "pair", "--target", tgt, "--out", tmp_path / "folders"], capsys)
    assert rc == 0, err
    assert _summary(tmp_path / "folders")["target_topic"] == "/target_points"
    for name in ("poses_tum.txt", "poses_kitti.txt"):
        assert (tmp_path / "folders" / name).read_bytes() == (tmp_path / "out" / name).read_bytes(), name
    rc, out, err = _run([src, "--target", tgt, "--out", tmp_path / "x"], capsys)
    assert rc == 2 and "--target FOLDER is the target folder of --mode pair" in err


@pytest.mark.parametrize("suffix", [".pcd", ".bin"])
def test_dipr_eval_real_pair_through_the_readers(tmp_path, capsys, suffix):
    """The real KITTI 00 pair's clouds written here as .pcd / .bin (pairs.json naming them, and a
    folder with poses.txt) register as the .npy pairs.json does."""
    from dipr_ros.tools import eval as dipr_eval

    from data_paths import shared_dataset
    from scan_inputs import WRITERS

    src = shared_dataset("lidar_kitti00_f0_f1")
    meta = json.loads(src.read_text())
    folder = tmp_path / "scans"
    folder.mkdir()
    for p in meta["pairs"]:
        for key in ("target", "source"):
            npy = src.parent / p[key]
            name = Path(p[key]).with_suffix(suffix).name
            WRITERS[suffix](folder / name, np.load(npy), np.load(npy.with_name(npy.stem + "_intensity.npy")))
            p[key] = f"scans/{name}"
    (tmp_path / "pairs.json").write_text(json.dumps(meta))
    ref, got = tmp_path / "ref.json", tmp_path / "got.json"
    assert dipr_eval.main([str(src), "--json", str(ref)]) == 0
    assert dipr_eval.main([str(tmp_path / "pairs.json"), "--json", str(got)]) == 0
    a, b = (json.loads(f.read_text())["pairs"][0] for f in (ref, got))
    assert b["success"] and (b["rre_deg"], b["rte_m"]) == (a["rre_deg"], a["rte_m"])  # the same points
    T = np.array(meta["pairs"][0]["T_target_source"])
    (folder / "poses.txt").write_text(
        "".join(" ".join(str(float(v)) for v in P[:3].reshape(-1)) + "\n" for P in (np.eye(4), T))
    )
    (one,) = dipr_eval.evaluate_samples(read_pairs(folder))["pairs"]
    assert one["success"] and one["rre_deg"] == a["rre_deg"] and one["rte_m"] == a["rte_m"]


def test_cli_errors_name_what_is_wrong(raw22, tmp_path, capsys):
    """A bag without --topic, a bad --gt file, --gt with --gt-topic: exit 2, one line, no outputs."""
    rc, out, err = _run([raw22["bag"], "--out", tmp_path / "a"], capsys)
    assert (
        rc == 2
        and "a bag needs --topic: its sensor_msgs/msg/PointCloud2 topics are ['/velodyne_points']" in err
    )
    folder = write_folder(tmp_path / "scans", raw22["clouds"][:2], ".npy")
    (tmp_path / "gt.txt").write_text("0 1 2 3\n")
    rc, out, err = _run([folder, "--rate", 10, "--gt", tmp_path / "gt.txt", "--out", tmp_path / "b"], capsys)
    assert rc == 2 and err.strip().endswith(
        "gt.txt: line 1: 4 numbers; expected 12 (KITTI 3x4 pose) or 8 (TUM t x y z qx qy qz qw)"
    )
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "b").exists()
    argv = [folder, "--rate", 10, "--gt", tmp_path / "gt.txt", "--gt-topic", GT, "--out", tmp_path / "c"]
    rc, out, err = _run(argv, capsys)
    assert rc == 2 and "--gt FILE and --gt-topic both give the ground truth" in err


def test_ground_truth_file_with_a_rosbag2(raw22, tmp_path, capsys):
    """--gt TUM merged into a rosbag2's messages gives the metrics its --gt-topic gives."""
    argv = [raw22["bag"], "--topic", CLOUD, "--max-scans", SCANS, "--out"]
    assert _run(argv + [tmp_path / "ref", "--gt-topic", GT], capsys)[0] == 0
    gt = write_tum(tmp_path / "gt_tum.txt", raw22["gt"])
    rc, out, err = _run(argv + [tmp_path / "out", "--gt", gt], capsys)
    assert rc == 0, err
    a, b = _summary(tmp_path / "ref"), _summary(tmp_path / "out")
    assert b["gt_topic"] == "/ground_truth" and b["counts"]["poses"] == a["counts"]["poses"]
    assert (tmp_path / "out" / "poses_tum.txt").read_bytes() == (
        tmp_path / "ref" / "poses_tum.txt"
    ).read_bytes()
    _same_metrics(a["metrics"], b["metrics"])
