"""TUM / KITTI trajectory files, Umeyama alignment, ATE and RPE against hand-computed values."""

import math

import numpy as np
import pytest

from dipr_ros.core.geometry import make_transform, rotation_about_z
from dipr_ros.io import trajectory as traj

from numerics import (
    eigenvector_atol,
    elementwise_rtol,
    gamma,
    quaternion_rotation_atol,
    quaternion_round_trip_atol,
    reduction_atol,
    unit_roundoff,
)

F64 = np.float64
TRIG = elementwise_rtol(F64, 4)  # np.cos / np.sin: within 4 ulp of the exact value (relative)
# rotation_about_z(math.radians(deg)) against the exact rotation: cos / sin (TRIG) of an angle that
# math.radians rounded twice (the product and pi / 180: 2 u |angle| <= 4 pi u)
YAW_ATOL = TRIG + 4 * math.pi * unit_roundoff(F64)


def _pose(x, y, z, yaw_deg=0.0):
    return make_transform(rotation_about_z(math.radians(yaw_deg)), (x, y, z))


def _product_atol(A, B, depth=1):
    """Entrywise bound on fl(A @ B) (numpy / BLAS, any order, FMA or not): reductions over the inner
    dimension whose absolute terms sum to (|A| @ |B|), `depth` chained like that."""
    return reduction_atol(F64, A.shape[-1], float((np.abs(A) @ np.abs(B)).max()), depth)


def _umeyama_atol(x, y, data_atol=0.0):
    """(rotation, translation, relative scale, scale) bounds of umeyama_alignment(x, y) against the
    exact fit of the exact data (x, y within data_atol of it). H = yc^T xc / N: the means and the
    centring put gamma(N + 3) |x| on xc, the sum gamma(N + 1) |yc| |xc|; LAPACK's SVD is exact for
    H + E, ||E|| <= gamma(9) ||H||, with U, V gamma(9) off orthogonal; the rotation (H's polar
    factor) moves by 2 ||dH|| / (s2 + s3) (R.-C. Li; Higham, Functions of Matrices, Thm 8.9), the
    singular values by ||dH|| (Weyl)."""
    n = len(x)
    xc, yc = x - x.mean(0), y - y.mean(0)
    sv = np.linalg.svd(yc.T @ xc / n, compute_uv=False)
    ax, ay, axc, ayc = (float(np.abs(a).max()) for a in (x, y, xc, yc))
    dxc, dyc = gamma(n + 3, F64) * ax + 2 * data_atol, gamma(n + 3, F64) * ay + 2 * data_atol
    entry = dyc * axc + ayc * dxc + gamma(n + 1, F64) * ayc * axc
    dH = 3 * entry + gamma(9, F64) * sv[0]  # ||dH||_2 <= ||dH||_F <= 3 max |dH_ij|
    rot = 2 * dH / (sv[1] + sv[2]) + 2 * gamma(9, F64) + reduction_atol(F64, 3, 1.0, depth=2)  # U S Vt
    var = float((xc**2).sum()) / n
    s = float(sv.sum()) / var
    # s = trace / var_x: Weyl on 3 singular values; var_x: 3N squares of xc summed
    s_rtol = 3 * dH / float(sv.sum()) + 2 * dxc * axc / var + gamma(3 * n + 2, F64)
    mx = float(np.abs(x.mean(0)).sum())
    # t = my - s R mx: the means, R and s as above, mx's error through s R, the rounding
    trans = dyc + 3 * s * dxc + s * (rot + s_rtol) * mx + reduction_atol(F64, 3, s * mx + ay, depth=2)
    return rot, trans, s_rtol, s


def _aligned_atol(x, y, data_atol=0.0):
    """Bound on ate's aligned positions s R x + t against the exact aligned ones: x's error
    through s R (3 terms), the fit's errors times |x|, and the 4-term product (|t| <= |y| + 3 s |x|)."""
    rot, trans, s_rtol, s = _umeyama_atol(x, y, data_atol)
    ax = float(np.abs(x).max())
    rounding = reduction_atol(F64, 4, 6 * s * ax + float(np.abs(y).max()))
    return 3 * s * (data_atol + ax * (rot + s_rtol)) + trans + rounding


def _norm_stats_atol(vector_atol, value):
    """rmse / mean / max of the norms of 3-vectors off by `vector_atol` per entry, the exact norms
    <= `value`: sqrt(3) vector_atol, plus the norms' and the statistic's own rounding (3 squares,
    a sum of <= 4 non-negative terms, division, sqrt, twice): relative gamma(20)."""
    return math.sqrt(3) * vector_atol * (1 + gamma(20, F64)) + gamma(20, F64) * value


def _rotation_chain_atol(products, yaw_factors):
    """Entrywise bound on the rotation block of a chain of `products` 4x4 pose products (each
    rounding 3 reduction_atol(3 terms, |R| |R| <= 1) in 2-norm) with `yaw_factors` factors from
    rotation_about_z (each within sqrt(2) YAW_ATOL of its exact rotation in 2-norm): 2-norm errors
    add through products of (near-)orthogonal factors."""
    return 3 * reduction_atol(F64, 3, 1.0, depth=products) + yaw_factors * math.sqrt(2) * YAW_ATOL


def _angle_atol_deg(entry_atol, angle_deg):
    """relative_rotation_error (or a statistic of a few) of a rotation whose entries are off by
    `entry_atol`: cos = (tr - 1) / 2 moves by 1.5 entry_atol, sin = |skew| / 2 by sqrt(3) entry_atol,
    so atan2 by < 4 entry_atol rad, the product R_est^T R_gt (3 terms) and the trace adding to it;
    atan2 (4 ulp), degrees and the statistic relative gamma(24)."""
    entry = entry_atol + reduction_atol(F64, 3, 1.0) + gamma(3, F64)
    return math.degrees(4 * entry) + gamma(24, F64) * angle_deg


def _random_poses(n, seed=0):
    from dipr_ros.core.geometry import quaternion_to_rotation

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        out.append(make_transform(quaternion_to_rotation(q), rng.uniform(-50, 50, 3)))
    return out


@pytest.mark.numerics
def test_tum_round_trip_is_exact(tmp_path):
    poses = _random_poses(6)
    stamps = [1317646000_103735900 + k * 100_000_000 for k in range(6)]  # integer ns
    path = traj.write_tum(tmp_path / "t.txt", stamps, poses)
    first = path.read_text().splitlines()[0].split()
    assert first[0] == "1317646000.103735900" and len(first) == 8
    back = traj.read_tum(path)
    assert len(back) == 6
    # the decimal parsed (1 rounding) against int -> float64 and / 1e9 (2 roundings)
    np.testing.assert_allclose(back.stamps, np.array(stamps) / 1e9, rtol=elementwise_rtol(F64, 2), atol=0)
    # translations are written with repr(): exact; rotations go through the quaternion
    np.testing.assert_array_equal(back.positions, np.array([T[:3, 3] for T in poses]))
    atol = quaternion_round_trip_atol(F64, quaternion_rotation_atol(F64))  # R was built from a quaternion
    np.testing.assert_allclose(back.poses, np.array(poses), rtol=0, atol=atol)


def test_kitti_round_trip_with_times(tmp_path):
    poses = _random_poses(4, seed=1)
    traj.write_kitti(
        tmp_path / "k.txt", poses, stamps=[0.0, 0.1, 0.2, 0.3], times_path=tmp_path / "times.txt"
    )
    lines = (tmp_path / "k.txt").read_text().splitlines()
    assert len(lines) == 4 and all(len(line.split()) == 12 for line in lines)
    back = traj.read_kitti(tmp_path / "k.txt", tmp_path / "times.txt")
    np.testing.assert_array_equal(back.poses, np.array(poses))  # the 3x4 is written exactly
    np.testing.assert_array_equal(back.stamps, [0.0, 0.1, 0.2, 0.3])  # "0.100000000" parses to 0.1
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


@pytest.mark.numerics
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
    # dst: a 4-term rounding, and R (cos / sin of 37 deg) TRIG off a rotation
    mag = float((2.5 * np.abs(src) @ np.abs(R.T)).max() + np.abs(t).max())
    rot, trans, s_rtol, _ = _umeyama_atol(src, dst, reduction_atol(F64, 4, mag) + TRIG * mag)
    np.testing.assert_allclose(R1, R, rtol=0, atol=rot + TRIG)
    np.testing.assert_allclose(t1, t, rtol=0, atol=trans)
    assert s1 == pytest.approx(2.5, rel=s_rtol, abs=0)
    dst = src @ R.T + t
    R2, t2, s2 = traj.umeyama_alignment(src, dst)  # Horn: no scale
    mag = float((np.abs(src) @ np.abs(R.T)).max() + np.abs(t).max())
    rot, trans, _, _ = _umeyama_atol(src, dst, reduction_atol(F64, 4, mag) + TRIG * mag)
    np.testing.assert_allclose(R2, R, rtol=0, atol=rot + TRIG)
    np.testing.assert_allclose(t2, t, rtol=0, atol=trans)
    assert s2 == 1.0


def _square(z_offsets=(0.0, 0.0, 0.0, 0.0)):
    """GT: the corners of a 4 m square; est: GT moved by a rigid transform, plus z offsets."""
    gt = np.array([_pose(0, 0, 0), _pose(4, 0, 0, 90), _pose(4, 4, 0, 180), _pose(0, 4, 0, 270)])
    M = _pose(5, 2, 1, 90)  # the unknown frame offset of the estimate
    est = np.array([M @ T for T in gt])
    for k, dz in enumerate(z_offsets):
        est[k][:3, 3] += M[:3, :3] @ np.array([0.0, 0.0, dz])
    return est, gt


def _square_atol(est, gt, dz=0.0):
    """Entrywise bound on _square's estimated positions against the exact M applied to the exact
    corners (+ dz): the products M @ T (and M R [0, 0, dz], added), and M's yaw (YAW_ATOL) times
    the corner's |p|."""
    M = _pose(5, 2, 1, 90)
    p1 = float(np.abs(gt[:, :3, 3]).sum(1).max()) + abs(dz)
    return _product_atol(M, gt, depth=2) + YAW_ATOL * p1


@pytest.mark.numerics
def test_ate_hand_computed():
    est, gt = _square()
    x, y, data = est[:, :3, 3], gt[:, :3, 3], _square_atol(est, gt)
    for align in ("se3", "sim3"):
        assert traj.ate(est, gt, align)["rmse"] <= _norm_stats_atol(_aligned_atol(x, y, data), 0.0)
    # origin: inv(M) M p: est's error through R^T, R^T R - I (<= 2 YAW_ATOL) times |p|, 2 products
    S = traj.align_trajectory(est, gt, "origin")[0]
    origin = 3 * data + 2 * YAW_ATOL * float(np.abs(y).sum(1).max()) + _product_atol(S, est, depth=2)
    assert traj.ate(est, gt, "origin")["rmse"] <= _norm_stats_atol(origin, 0.0)
    # no alignment: est positions are M applied to the corners; hand-computed distances (each side
    # within the products' rounding of the exact ones)
    M = _pose(5, 2, 1, 90)
    d = [np.linalg.norm(M[:3, :3] @ T[:3, 3] + M[:3, 3] - T[:3, 3]) for T in gt]
    res = traj.ate(est, gt, "none")
    both = 2 * _norm_stats_atol(_product_atol(M, gt, depth=2), max(d))
    assert res["rmse"] == pytest.approx(math.sqrt(np.mean(np.square(d))), rel=0, abs=both)
    assert res["max"] == pytest.approx(max(d), rel=0, abs=both)
    # +-0.1 m off the plane, zero mean and uncorrelated with x and y: Horn's fit is the true
    # offset, so every residual is exactly 0.1 m
    est, gt = _square((0.1, -0.1, 0.1, -0.1))
    res = traj.ate(est, gt, "se3")
    assert res["n"] == 4 and res["align"] == "se3"
    atol = _norm_stats_atol(_aligned_atol(est[:, :3, 3], gt[:, :3, 3], _square_atol(est, gt, 0.1)), 0.1)
    for stat in ("rmse", "max", "mean"):
        assert res[stat] == pytest.approx(0.1, rel=0, abs=atol), stat


@pytest.mark.numerics
def test_ate_sim3_scale_and_short_trajectories():
    _, gt = _square()
    est = gt.copy()
    est[:, :3, 3] *= 0.5  # a half-scale estimate
    res = traj.ate(est, gt, "sim3")
    x, y = est[:, :3, 3], gt[:, :3, 3]  # exact data: halving is exact
    assert res["rmse"] <= _norm_stats_atol(_aligned_atol(x, y), 0.0)
    assert res["scale"] == pytest.approx(2.0, rel=_umeyama_atol(x, y)[2], abs=0)
    assert traj.ate(est, gt, "se3")["rmse"] > 0.5
    two = traj.ate(est[:2], gt[:2], "se3")  # 2 poses: no rotation fit, origin alignment
    # est[0] = gt[0] = I: the alignment is I, |(2, 0, 0) - (4, 0, 0)| = 2, all exact
    assert two["align"] == "origin" and two["max"] == 2.0
    with pytest.raises(ValueError, match="3 estimated poses for 4"):
        traj.ate(est[:3], gt)
    with pytest.raises(ValueError, match="align"):
        traj.ate(est, gt, "bogus")


@pytest.mark.numerics
def test_rpe_hand_computed():
    gt = np.array([_pose(k, 0, 0) for k in range(5)])  # 1 m steps along x
    est = np.array([_pose(1.1 * k, 0, 0) for k in range(5)])  # 1.1 m steps
    res = traj.rpe(est, gt)
    assert res["translation_m"]["n"] == 4
    # identity rotations: 1.1 k rounded once, then two 4-term products
    t_max = float(np.abs(est[:, :3, 3]).max())
    trans = 2 * unit_roundoff(F64) * t_max + reduction_atol(F64, 4, 2 * t_max, depth=2)
    assert res["translation_m"]["rmse"] == pytest.approx(0.1, rel=0, abs=_norm_stats_atol(trans, 0.1))
    assert res["rotation_deg"]["max"] == 0.0  # identity rotations: every product with 0 or 1, exact
    # 1 m steps with 1 extra degree of yaw each: E = Rz(1 deg) with zero translation
    est = [np.eye(4)]
    for _ in range(4):
        est.append(est[-1] @ _pose(1, 0, 0, 1.0))
    # E = inv(d_gt) inv(est_i) est_j: <= 3 + 4 products (and yaws) in est_i, est_j, and 2
    rot = _rotation_chain_atol(9, 7)
    # translations: rot times the path (<= 4 m) plus the products' rounding; E's: 3 such
    path = 4.0
    trans = 3 * (rot * path + reduction_atol(F64, 4, 2 + path, depth=9))
    res = traj.rpe(np.array(est), gt)
    assert res["rotation_deg"]["rmse"] == pytest.approx(1.0, rel=0, abs=_angle_atol_deg(rot, 1.0))
    assert res["translation_m"]["max"] <= _norm_stats_atol(trans, 0.0)
    res2 = traj.rpe(np.array(est), gt, delta=2)  # two steps: Rz(1) T(1) Rz(1) T(1) vs T(2)
    e = np.linalg.inv(_pose(2, 0, 0)) @ _pose(1, 0, 0, 1) @ _pose(1, 0, 0, 1)
    value = float(np.linalg.norm(e[:3, 3]))
    both = 2 * _norm_stats_atol(trans, value)  # both sides within the bound of the exact value
    assert res2["translation_m"]["rmse"] == pytest.approx(value, rel=0, abs=both)
    assert res2["rotation_deg"]["rmse"] == pytest.approx(2.0, rel=0, abs=_angle_atol_deg(rot, 2.0))


@pytest.mark.numerics
def test_pose_at_nearest_and_interpolated():
    stamps = np.array([0.0, 1.0, 2.0, 5.0])
    poses = np.array([_pose(0, 0, 0), _pose(2, 0, 0, 90), _pose(4, 0, 0), _pose(9, 0, 0)])
    np.testing.assert_array_equal(traj.pose_at(stamps, poses, 1.005), poses[1])
    mid = traj.pose_at(stamps, poses, 0.5, max_gap=1.0)
    # slerp (theta = 45 deg) of eigh's quaternions of I and Rz(90): sensitivity < 4 / sin(theta)
    theta = math.radians(45)
    q_end = eigenvector_atol(F64, 4, 1.0, 4 / 3, gamma(3, F64) + YAW_ATOL)
    q_atol = 4 / math.sin(theta) * (q_end + TRIG * theta + gamma(10, F64)) + 3 * TRIG
    atol = quaternion_rotation_atol(F64, q_atol) + YAW_ATOL  # and _pose(.., 45)'s own yaw
    np.testing.assert_allclose(mid, _pose(1, 0, 0, 45), rtol=0, atol=atol)  # (translation exact)
    assert traj.pose_at(stamps, poses, 3.5, max_gap=1.0) is None  # 2 s .. 5 s: too long a gap
    assert traj.pose_at(stamps, poses, 0.5, max_gap=0.5) is None
    assert traj.pose_at(stamps, poses, -1.0) is None
    assert traj.pose_at(np.zeros(0), np.zeros((0, 4, 4)), 0.0) is None


@pytest.mark.numerics
def test_relative_to_first():
    poses = [_pose(1, 2, 3, 30), _pose(2, 2, 3, 30)]
    rel = traj.relative_to_first(poses)
    # R^T R - I of a yaw (2 TRIG); R^T t - R^T t: two chained 4-term reductions of |t0| + |t1|
    t1 = sum(float(np.abs(T[:3, 3]).sum()) for T in poses)
    atol = 2 * TRIG + reduction_atol(F64, 4, 1.0 + t1, depth=2)
    np.testing.assert_allclose(rel[0], np.eye(4), rtol=0, atol=atol)
    # R^T (1, 0, 0): np.cos / np.sin against math's (TRIG), and the reductions
    np.testing.assert_allclose(
        rel[1][:3, 3], [math.cos(math.radians(30)), -math.sin(math.radians(30)), 0], rtol=0, atol=atol
    )


@pytest.mark.numerics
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
    # identity rotations: 1.01 k rounded once, two chained 4-term sums; / L, mean of 20, * 100
    t_max = float(np.abs(long[:, :3, 3]).max())
    seg = 2 * unit_roundoff(F64) * t_max + reduction_atol(F64, 4, 2 * t_max, depth=2)
    pct = math.sqrt(3) * seg + gamma(28, F64) * 1.01
    assert d["per_length"]["100.0"]["translation_pct"] == pytest.approx(1.01, rel=0, abs=pct)
    assert d["rotation_deg_per_100m"] == 0.0  # identity rotations: exact
    a = 0.01
    turned = np.array([T @ _pose(0, 0, 0, a * k) for k, T in enumerate(gt)])
    r = traj.kitti_drift(turned, gt, lengths=(100.0,))
    assert r["segments"] == 20
    # E = inv(Rz_f^T Rz_l) I: 3 products, 2 yaws (per 100 m of 100 m segments: the angle)
    atol = _angle_atol_deg(_rotation_chain_atol(3, 2), 101 * a)
    assert r["rotation_deg_per_100m"] == pytest.approx(101 * a, rel=0, abs=atol)
    exact = traj.kitti_drift(gt, gt)
    assert exact["translation_pct"] == 0.0  # integer positions, identity rotations: exact


def test_kitti_drift_short_path_and_errors():
    gt = np.array([_pose(float(k), 0.0, 0.0) for k in range(20)])
    d = traj.kitti_drift(gt, gt)
    assert d["segments"] == 0 and d["translation_pct"] is None and d["per_length"] == {}
    np.testing.assert_array_equal(traj.path_distances(gt), np.arange(20.0))  # |(1, 0, 0)| sums: exact
    assert traj.kitti_drift(gt, gt, lengths=(5.0,), step=5)["segments"] == 3  # first 0, 5, 10
    with pytest.raises(ValueError):
        traj.kitti_drift(gt[:3], gt)
    with pytest.raises(ValueError):
        traj.kitti_drift(gt, gt, step=0)
