"""dipr_ros.core.evaluation: RRE / RTE / RMSE / IR and the benchmarks' success rules."""

import numpy as np
import pytest

from dipr_ros.core.evaluation import (
    IR_RADIUS,
    RMSE_OVERLAP_RADIUS,
    evaluate,
    inlier_ratio,
    preset_for_benchmark,
)
from dipr_ros.core.geometry import make_transform

from conftest import axis_angle_rotation, random_transform, structured_scene, transform_points
from numerics import (
    gamma,
    quaternion_rotation_atol,
    reduction_atol,
    rodrigues_rotation_atol,
    rotation_angle_atol_deg,
)

F64 = np.float64
# conftest's rotations against exact ones (entrywise); T_est's is a product of two of them
ROTATION_ATOL = max(quaternion_rotation_atol(F64), rodrigues_rotation_atol(F64))
PRODUCT_ATOL = 6 * ROTATION_ATOL + gamma(3, F64)


def _rte_atol(T_gt, shift):
    """t + offset - t: two roundings per coordinate of |t| + shift, and the 3-term norm."""
    return reduction_atol(F64, 3, np.abs(T_gt[:3, 3]).max() + shift)


def _rmse_atol(points, T_est, T_gt, rmse):
    """Two evaluations (the test's, evaluate's) of the RMS of T_est p - T_gt p: per coordinate
    four evaluations of R p + t, gamma(4) (|p| + |t|) each; the RMS is a norm (off by <= sqrt(3)
    times the largest coordinate error), its squares, sums and sqrt gamma(N + 5) relative."""
    mag = np.linalg.norm(points, axis=1).max() + max(np.abs(T_est[:3, 3]).max(), np.abs(T_gt[:3, 3]).max())
    return np.sqrt(3) * 2 * reduction_atol(F64, 4, mag) + 2 * gamma(len(points) + 5, F64) * rmse


def _offset(T_gt, angle_deg=0.0, translation=(0.0, 0.0, 0.0), axis=(0, 0, 1)):
    """T_est = (rotation about `axis` by angle, then translation) composed on T_gt's left."""
    D = make_transform(axis_angle_rotation(axis, np.radians(angle_deg)), translation)
    return D @ T_gt


@pytest.mark.numerics
@pytest.mark.parametrize("benchmark", ["KITTI", "LiDAR"])
@pytest.mark.parametrize(
    "angle, shift, ok",
    [
        (4.9, 1.9, True),
        (5.1, 0.0, False),
        (0.0, 2.1, False),
        (0.5, 0.1, True),
    ],
)
def test_lidar_success_rule(benchmark, angle, shift, ok):
    rng = np.random.default_rng(0)
    T_gt = random_transform(rng)
    T_est = T_gt.copy()
    T_est[:3, :3] = axis_angle_rotation([1, 2, 3], np.radians(angle)) @ T_gt[:3, :3]
    T_est[:3, 3] += np.array([0.6, 0.8, 0.0]) * shift
    out = evaluate(T_est, T_gt, benchmark)
    assert out["rre_deg"] == pytest.approx(
        angle, rel=0, abs=rotation_angle_atol_deg(F64, PRODUCT_ATOL, angle)
    )
    assert out["rte_m"] == pytest.approx(shift, rel=0, abs=_rte_atol(T_gt, shift))
    assert out["success"] is ok
    assert out["rmse_m"] is None and out["ir"] is None
    assert evaluate(T_est, T_gt, benchmark, registered=False)["success"] is False


@pytest.fixture(scope="module")
def rgbd_pair():
    """Source fragment half overlapping a target fragment (metres, indoor-sized)."""
    scene = structured_scene(seed=5, n_points=20000, extent=6.0, noise=0.0) / 2.0
    rng = np.random.default_rng(1)
    T_gt = random_transform(rng, max_translation=2.0)
    x = scene[:, 0]
    source = scene[x < 0.5]  # overlap region: 0 <= x < 0.5 (plus the walls' shared part)
    target_scene = scene[x >= 0.0]
    target = transform_points(target_scene, T_gt)
    return source, target, T_gt


@pytest.mark.numerics
def test_rgbd_rmse_over_overlap_only(rgbd_pair):
    source, target, T_gt = rgbd_pair
    from scipy.spatial import cKDTree

    d, _ = cKDTree(target).query(transform_points(source, T_gt))
    overlap = d < RMSE_OVERLAP_RADIUS
    assert 0.05 < overlap.mean() < 0.7  # a partial overlap
    centre = source[overlap].mean(0)
    # rotate by 15 deg about a y-parallel axis through the overlap strip's centre: small error
    # in the strip, large far away from it
    D = np.eye(4)
    D[:3, :3] = axis_angle_rotation([0, 1, 0], np.radians(15.0))
    D[:3, 3] = centre - D[:3, :3] @ centre
    T_est = T_gt @ D
    err = np.linalg.norm(transform_points(source, T_est) - transform_points(source, T_gt), axis=1)
    rmse_overlap = np.sqrt(np.mean(err[overlap] ** 2))
    rmse_all = np.sqrt(np.mean(err**2))
    out = evaluate(T_est, T_gt, "3DMatch", source, target)
    assert out["rmse_m"] == pytest.approx(
        rmse_overlap, rel=0, abs=_rmse_atol(source, T_est, T_gt, rmse_overlap)
    )
    assert rmse_overlap < 0.2 < rmse_all  # the rule is decided by the overlap points only
    assert out["success"] is True
    rre_atol = rotation_angle_atol_deg(F64, PRODUCT_ATOL, 15.0)
    assert out["rre_deg"] == pytest.approx(15.0, rel=0, abs=rre_atol)  # a LiDAR rule would fail it
    assert evaluate(T_est, T_gt, "3DMatch", source, target, registered=False)["success"] is False


@pytest.mark.numerics
@pytest.mark.parametrize("benchmark", ["3DMatch", "3DLoMatch"])
@pytest.mark.parametrize("shift, ok", [(0.15, True), (0.199, True), (0.21, False), (0.5, False)])
def test_rgbd_success_rule_by_translation(rgbd_pair, benchmark, shift, ok):
    source, target, T_gt = rgbd_pair
    T_est = _offset(T_gt, translation=(0.0, shift, 0.0))
    out = evaluate(T_est, T_gt, benchmark, source, target)
    # pure translation: RMSE = shift (D @ T_gt keeps R exactly, t + shift rounds once)
    rmse_atol = _rmse_atol(source, T_est, T_gt, shift) + np.sqrt(3) * _rte_atol(T_gt, shift)
    assert out["rmse_m"] == pytest.approx(shift, rel=0, abs=rmse_atol)
    assert out["success"] is ok
    # the offset is applied in the target frame, so RTE = shift as well
    assert out["rte_m"] == pytest.approx(shift, rel=0, abs=_rte_atol(T_gt, shift))


def test_rgbd_without_clouds_is_not_a_success():
    T = np.eye(4)
    out = evaluate(T, T, "3DMatch")
    assert out["rmse_m"] is None and out["success"] is False


@pytest.mark.numerics
def test_rgbd_no_overlap_falls_back_to_all_points():
    source = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    target = np.array([[100.0, 0, 0]])
    T_gt = np.eye(4)
    T_est = _offset(T_gt, translation=(0.1, 0, 0))
    out = evaluate(T_est, T_gt, "3DLoMatch", source, target)
    assert out["rmse_m"] == pytest.approx(0.1, rel=0, abs=_rmse_atol(source, T_est, T_gt, 0.1))


def test_inlier_ratio_and_radius_per_benchmark():
    rng = np.random.default_rng(2)
    T_gt = random_transform(rng)
    src = rng.uniform(-10, 10, size=(100, 3))
    tgt = transform_points(src, T_gt)
    # errors of known size: 0.05 m (indoor inliers), 0.3 m (outdoor only), 2 m (neither)
    dirs = rng.normal(size=(100, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    mag = np.r_[np.full(30, 0.05), np.full(30, 0.3), np.full(40, 2.0)]
    tgt = tgt + dirs * mag[:, None]
    # counts over 100, far from the radii: the same correctly rounded division
    assert inlier_ratio(src, tgt, T_gt, 0.1) == 30 / 100
    assert inlier_ratio(src, tgt, T_gt, 0.6) == 60 / 100
    assert inlier_ratio(src[:0], tgt[:0], T_gt, 0.6) == 0.0
    assert IR_RADIUS["KITTI"] == 0.6 and IR_RADIUS["3DMatch"] == 0.1
    out = evaluate(T_gt, T_gt, "KITTI", corr_source=src, corr_target=tgt)
    assert out["ir"] == 60 / 100
    out = evaluate(T_gt, T_gt, "3DLoMatch", corr_source=src, corr_target=tgt)
    assert out["ir"] == 30 / 100


def test_unknown_benchmark_and_presets():
    with pytest.raises(ValueError, match="ETH"):
        evaluate(np.eye(4), np.eye(4), "ETH")
    assert preset_for_benchmark("KITTI") == "kitti"
    assert preset_for_benchmark("LiDAR") == "kitti"
    assert preset_for_benchmark("3DMatch") == "3dmatch"
    assert preset_for_benchmark("3DLoMatch") == "3dlomatch"
