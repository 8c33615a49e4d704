"""dipr_ros.io.readers.poses: KITTI pose files (+ calib.txt Tr: camera poses in the LiDAR frame),
TUM files and times.txt written here; each bad line one error naming file, line and field."""

from __future__ import annotations

import numpy as np
import pytest

from dipr_ros.core.geometry import quaternion_to_rotation, rotation_to_quaternion
from dipr_ros.io.readers import (
    ReaderError,
    read_calib,
    read_ground_truth,
    read_kitti_poses,
    read_times,
    read_tum,
)

from numerics import quaternion_rotation_atol, quaternion_round_trip_atol

# a rotation of a quaternion through its quaternion again (the TUM line)
TUM_ROUND_TRIP = quaternion_round_trip_atol(np.float64, quaternion_rotation_atol(np.float64))


def _pose(seed):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation(rng.normal(size=4))
    T[:3, 3] = rng.normal(0, 5, 3)
    return T


def _kitti_line(T):
    return " ".join(repr(float(v)) for v in T[:3].reshape(-1)) + "\n"


def test_kitti_poses_and_calibration(tmp_path):
    poses = [_pose(i) for i in range(4)]
    (tmp_path / "00.txt").write_text("".join(_kitti_line(T) for T in poses))
    got = read_kitti_poses(tmp_path / "00.txt")
    assert all(np.array_equal(a, b) for a, b in zip(got, poses))
    Tr = _pose(9)  # velodyne -> camera 0
    (tmp_path / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + _kitti_line(Tr))
    assert np.array_equal(read_calib(tmp_path / "calib.txt"), Tr)
    lidar = read_kitti_poses(tmp_path / "00.txt", tmp_path / "calib.txt")
    for P, L in zip(poses, lidar):  # the LiDAR pose is Tr^-1 P Tr
        np.testing.assert_array_equal(L, np.linalg.inv(Tr) @ P @ Tr)
    gt = read_ground_truth(tmp_path / "00.txt", "auto", tmp_path / "calib.txt", stamps=[5, 6, 7, 8])
    assert [s for s, _ in gt] == [5, 6, 7, 8] and np.array_equal(gt[1][1], lidar[1])
    with pytest.raises(ReaderError, match="KITTI poses have no stamps"):
        read_ground_truth(tmp_path / "00.txt")


def test_tum_and_times(tmp_path):
    T = _pose(1)
    q = rotation_to_quaternion(T[:3, :3])
    (tmp_path / "gt.txt").write_text(
        "# t x y z qx qy qz qw\n1317646000.1 " + " ".join(repr(float(v)) for v in (*T[:3, 3], *q)) + "\n"
    )
    ((stamp, got),) = read_tum(tmp_path / "gt.txt")
    assert stamp == 1317646000_100_000_000
    np.testing.assert_allclose(got, T, atol=TUM_ROUND_TRIP)
    assert read_ground_truth(tmp_path / "gt.txt")[0][0] == stamp  # auto: 8 columns is TUM
    (tmp_path / "times.txt").write_text("0.000000e+00\n1.036400e-01\n")
    assert read_times(tmp_path / "times.txt") == [0, 103_640_000]


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("00.txt", "1 0 0 0 0 1 0 0 0 0 1\n", "00.txt: line 1: 11 numbers; expected 12 (KITTI"),
        ("gt.txt", "0 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 x\n", "gt.txt: line 2: 'x' is not a number"),
        ("gt.txt", "0 0 0 0 0 0 0 0\n", "gt.txt: line 1: field 'qx qy qz qw' is not a rotation"),
        ("calib.txt", "P0: 1 2 3\n", "calib.txt: field 'Tr' missing"),
        ("calib.txt", "Tr: 1 2 3\n", "calib.txt: field 'Tr' has 3 numbers; expected 12"),
        ("times.txt", "0.1\nabc\n", "times.txt: line 2: 'abc' is not a number"),
    ],
)
def test_bad_lines(tmp_path, name, text, message):
    (tmp_path / name).write_text(text)
    read = {
        "00.txt": lambda p: read_ground_truth(p, "kitti", stamps=[0]),
        "gt.txt": read_tum,
        "calib.txt": read_calib,
        "times.txt": read_times,
    }[name]
    with pytest.raises(ReaderError) as err:
        read(tmp_path / name)
    assert str(err.value).startswith(message) and "\n" not in str(err.value), str(err.value)
