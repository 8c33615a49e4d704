"""TUM / KITTI trajectory files, Umeyama alignment, ATE and RPE against hand-computed values."""

import math

import numpy as np
import pytest

from dipr_ros.core.geometry import make_transform, rotation_about_z
from dipr_ros.io import trajectory as traj


def _pose(x, y, z, yaw_deg=0.0):
    return make_transform(rotation_about_z(math.radians(yaw_deg)), (x, y, z))


def _random_poses(n, seed=0):
    from dipr_ros.core.geometry import quaternion_to_rotation

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        out.append(make_transform(quaternion_to_rotation(q), rng.uniform(-50, 50, 3)))
    return out


def test_tum_round_trip_is_exact(tmp_path):
    poses = _random_poses(6)
    stamps = [1317646000_103735900 + k * 100_000_000 for k in range(6)]  # integer ns
    path = traj.write_tum(tmp_path / "t.txt", stamps, poses)
    first = path.read_text().splitlines()[0].split()
    assert first[0] == "1317646000.103735900" and len(first) == 8
    back = traj.read_tum(path)
    assert len(back) == 6
    np.testing.assert_allclose(back.stamps, np.array(stamps) / 1e9, rtol=0, atol=1e-6)
    # translations are written with repr(): exact; rotations go through the quaternion
    np.testing.assert_array_equal(back.positions, np.array([T[:3, 3] for T in poses]))
    np.testing.assert_allclose(back.poses, np.array(poses), atol=1e-12)


def test_kitti_round_trip_with_times(tmp_path):
    poses = _random_poses(4, seed=1)
    traj.write_kitti(
        tmp_path / "k.txt", poses, stamps=[0.0, 0.1, 0.2, 0.3], times_path=tmp_path / "times.txt"
    )
    lines = (tmp_path / "k.txt").read_text().splitlines()
    assert len(lines) == 4 and all(len(line.split()) == 12 for line in lines)
    back = traj.read_kitti(tmp_path / "k.txt", tmp_path / "times.txt")
    np.testing.assert_array_equal(back.poses, np.array(poses))  # the 3x4 is written exactly
    np.testing.assert_allclose(back.stamps, [0.0, 0.1, 0.2, 0.3])
    assert list(traj.read_kitti(tmp_path / "k.txt").stamps) == [0, 1, 2, 3]


def test_writer_flushes_each_line(tmp_path):
    w = traj.TrajectoryWriter(tmp_path / "a.txt", tmp_path / "b.txt", tmp_path / "c.txt")
    w.add(5, np.eye(4))
    # readable before close: nothing is lost when the process stops here
    assert traj.read_tum(tmp_path / "a.txt").stamps.tolist() == [5e-9]
    assert len(traj.read_kitti(tmp_path / "b.txt")) == 1
    w.close()
    w.close()


@pytest.mark.parametrize(
    "text, match",
    [
        ("1.0 0 0 0 0 0 0\n", r"a\.txt:1: 7 values, expected 8"),
        ("# comment\n1.0 0 0 0 0 0 0 x\n", r"a\.txt:2: not a number"),
        ("1.0 0 0 0 0 0 0 0\n", r"zero quaternion"),
        ("1.0 nan 0 0 0 0 0 1\n", r"non-finite"),
    ],
)
def test_tum_parse_errors_name_file_and_line(tmp_path, text, match):
    (tmp_path / "a.txt").write_text(text)
    with pytest.raises(traj.TrajectoryFormatError, match=match):
        traj.read_tum(tmp_path / "a.txt")


def test_kitti_parse_errors(tmp_path):
    (tmp_path / "k.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(traj.TrajectoryFormatError, match="11 values, expected 12"):
        traj.read_kitti(tmp_path / "k.txt")
    (tmp_path / "k.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    (tmp_path / "t.txt").write_text("0\n1\n")
    with pytest.raises(traj.TrajectoryFormatError, match="2 stamps for 1 poses"):
        traj.read_kitti(tmp_path / "k.txt", tmp_path / "t.txt")
    with pytest.raises(traj.TrajectoryFormatError, match="no such"):
        traj.read_tum(tmp_path / "missing.txt")


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(20, 3)) * 5
    R = (
        _pose(0, 0, 0, 37.0)[:3, :3]
        @ make_transform(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]), (0, 0, 0))[:3, :3]
    )
    t = np.array([3.0, -2.0, 0.5])
    dst = 2.5 * src @ R.T + t
    R1, t1, s1 = traj.umeyama_alignment(src, dst, with_scale=True)
    np.testing.assert_allclose(R1, R, atol=1e-10)
    np.testing.assert_allclose(t1, t, atol=1e-9)
    assert s1 == pytest.approx(2.5)
    R2, t2, s2 = traj.umeyama_alignment(src, src @ R.T + t)  # Horn: no scale
    np.testing.assert_allclose(R2, R, atol=1e-10)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    assert s2 == 1.0


def _square(z_offsets=(0.0, 0.0, 0.0, 0.0)):
    """GT: the corners of a 4 m square; est: GT moved by a rigid transform, plus z offsets."""
    gt = np.array([_pose(0, 0, 0), _pose(4, 0, 0, 90), _pose(4, 4, 0, 180), _pose(0, 4, 0, 270)])
    M = _pose(5, 2, 1, 90)  # the unknown frame offset of the estimate
    est = np.array([M @ T for T in gt])
    for k, dz in enumerate(z_offsets):
        est[k][:3, 3] += M[:3, :3] @ np.array([0.0, 0.0, dz])
    return est, gt


def test_ate_hand_computed():
    est, gt = _square()
    for align in ("se3", "sim3", "origin"):
        assert traj.ate(est, gt, align)["rmse"] == pytest.approx(0.0, abs=1e-9)
    # no alignment: est positions are M applied to the corners; hand-computed distances
    M = _pose(5, 2, 1, 90)
    d = [np.linalg.norm(M[:3, :3] @ T[:3, 3] + M[:3, 3] - T[:3, 3]) for T in gt]
    res = traj.ate(est, gt, "none")
    assert res["rmse"] == pytest.approx(math.sqrt(np.mean(np.square(d))))
    assert res["max"] == pytest.approx(max(d))
    # +-0.1 m off the plane, zero mean and uncorrelated with x and y: Horn's fit is the true
    # offset, so every residual is exactly 0.1 m
    est, gt = _square((0.1, -0.1, 0.1, -0.1))
    res = traj.ate(est, gt, "se3")
    assert res["n"] == 4 and res["align"] == "se3"
    assert res["rmse"] == pytest.approx(0.1) and res["max"] == pytest.approx(0.1)
    assert res["mean"] == pytest.approx(0.1)


def test_ate_sim3_scale_and_short_trajectories():
    _, gt = _square()
    est = gt.copy()
    est[:, :3, 3] *= 0.5  # a half-scale estimate
    res = traj.ate(est, gt, "sim3")
    assert res["rmse"] == pytest.approx(0.0, abs=1e-9) and res["scale"] == pytest.approx(2.0)
    assert traj.ate(est, gt, "se3")["rmse"] > 0.5
    two = traj.ate(est[:2], gt[:2], "se3")  # 2 poses: no rotation fit, origin alignment
    assert two["align"] == "origin" and two["max"] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="3 estimated poses for 4"):
        traj.ate(est[:3], gt)
    with pytest.raises(ValueError, match="align"):
        traj.ate(est, gt, "bogus")


def test_rpe_hand_computed():
    gt = np.array([_pose(k, 0, 0) for k in range(5)])  # 1 m steps along x
    est = np.array([_pose(1.1 * k, 0, 0) for k in range(5)])  # 1.1 m steps
    res = traj.rpe(est, gt)
    assert res["translation_m"]["n"] == 4
    assert res["translation_m"]["rmse"] == pytest.approx(0.1)
    assert res["rotation_deg"]["max"] == pytest.approx(0.0, abs=1e-6)
    # 1 m steps with 1 extra degree of yaw each: E = Rz(1 deg) with zero translation
    est = [np.eye(4)]
    for _ in range(4):
        est.append(est[-1] @ _pose(1, 0, 0, 1.0))
    res = traj.rpe(np.array(est), gt)
    assert res["rotation_deg"]["rmse"] == pytest.approx(1.0)
    assert res["translation_m"]["max"] == pytest.approx(0.0, abs=1e-12)
    res2 = traj.rpe(np.array(est), gt, delta=2)  # two steps: Rz(1) T(1) Rz(1) T(1) vs T(2)
    e = np.linalg.inv(_pose(2, 0, 0)) @ _pose(1, 0, 0, 1) @ _pose(1, 0, 0, 1)
    assert res2["translation_m"]["rmse"] == pytest.approx(np.linalg.norm(e[:3, 3]))
    assert res2["rotation_deg"]["rmse"] == pytest.approx(2.0)


def test_pose_at_nearest_and_interpolated():
    stamps = np.array([0.0, 1.0, 2.0, 5.0])
    poses = np.array([_pose(0, 0, 0), _pose(2, 0, 0, 90), _pose(4, 0, 0), _pose(9, 0, 0)])
    np.testing.assert_array_equal(traj.pose_at(stamps, poses, 1.005), poses[1])
    mid = traj.pose_at(stamps, poses, 0.5, max_gap=1.0)
    np.testing.assert_allclose(mid, _pose(1, 0, 0, 45), atol=1e-12)
    assert traj.pose_at(stamps, poses, 3.5, max_gap=1.0) is None  # 2 s .. 5 s: too long a gap
    assert traj.pose_at(stamps, poses, 0.5, max_gap=0.5) is None
    assert traj.pose_at(stamps, poses, -1.0) is None
    assert traj.pose_at(np.zeros(0), np.zeros((0, 4, 4)), 0.0) is None


def test_relative_to_first():
    poses = [_pose(1, 2, 3, 30), _pose(2, 2, 3, 30)]
    rel = traj.relative_to_first(poses)
    np.testing.assert_allclose(rel[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(
        rel[1][:3, 3], [math.cos(math.radians(30)), -math.sin(math.radians(30)), 0], atol=1e-12
    )


def test_kitti_drift_scale_error_and_rotation_drift():
    """A straight 1 m-step drive of 301 poses: 1 % too long -> 1 % translation drift, 0 rotation;
    an extra yaw of a deg per pose -> rotation drift (frames in the segment - 1) * a per segment."""
    gt = np.array([_pose(float(k), 0.0, 0.0) for k in range(301)])
    long = np.array([_pose(1.01 * k, 0.0, 0.0) for k in range(301)])
    d = traj.kitti_drift(long, gt)
    # segments of 100 / 200 / 300 m: first poses 0, 10, ... with a pose more than L further on
    assert d["per_length"]["100.0"]["segments"] == 20 and d["per_length"]["200.0"]["segments"] == 10
    assert "300.0" not in d["per_length"] and d["segments"] == 30
    # the segment ends at the first pose more than L on (L + 1 m): the error is 1 % of L + 1
    assert d["per_length"]["100.0"]["translation_pct"] == pytest.approx(1.01, rel=1e-9)
    assert d["rotation_deg_per_100m"] == pytest.approx(0.0, abs=1e-9)
    a = 0.01
    turned = np.array([T @ _pose(0, 0, 0, a * k) for k, T in enumerate(gt)])
    r = traj.kitti_drift(turned, gt, lengths=(100.0,))
    assert r["segments"] == 20
    assert r["rotation_deg_per_100m"] == pytest.approx(101 * a, rel=1e-6)
    exact = traj.kitti_drift(gt, gt)
    assert exact["translation_pct"] == pytest.approx(0.0, abs=1e-12)


def test_kitti_drift_short_path_and_errors():
    gt = np.array([_pose(float(k), 0.0, 0.0) for k in range(20)])
    d = traj.kitti_drift(gt, gt)
    assert d["segments"] == 0 and d["translation_pct"] is None and d["per_length"] == {}
    np.testing.assert_allclose(traj.path_distances(gt), np.arange(20.0))
    assert traj.kitti_drift(gt, gt, lengths=(5.0,), step=5)["segments"] == 3  # first 0, 5, 10
    with pytest.raises(ValueError):
        traj.kitti_drift(gt[:3], gt)
    with pytest.raises(ValueError):
        traj.kitti_drift(gt, gt, step=0)
