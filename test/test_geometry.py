"""dipr_ros.core.geometry: SE(3) helpers, weighted Procrustes, RRE / RTE / RMSE / overlap."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dipr_ros.core.geometry import (
    apply_transform,
    inverse_transform,
    is_rigid,
    make_transform,
    overlap_mask,
    registration_rmse,
    relative_rotation_error,
    relative_translation_error,
    rotation_about_z,
    transform_torch,
    weighted_procrustes,
)

from conftest import axis_angle_rotation, random_transform, structured_scene, transform_points


def _t(x):
    return torch.as_tensor(x, dtype=torch.float64)


# ---------------------------------------------------------------------------------------------
# SE(3) helpers


def test_make_inverse_apply():
    rng = np.random.default_rng(0)
    T = random_transform(rng)
    assert is_rigid(T)
    pts = rng.normal(size=(50, 3)) * 3
    np.testing.assert_allclose(apply_transform(pts, T), transform_points(pts, T), atol=1e-12)
    Ti = inverse_transform(T)
    np.testing.assert_allclose(Ti @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(apply_transform(apply_transform(pts, T), Ti), pts, atol=1e-12)
    M = make_transform(T[:3, :3], T[:3, 3].tolist())
    assert np.array_equal(M, T)
    # p' = R p + t by hand for one point
    p = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(apply_transform(p[None], T)[0], T[:3, :3] @ p + T[:3, 3])


def test_rotation_about_z():
    R = rotation_about_z(np.pi / 2)
    np.testing.assert_allclose(R @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(R, axis_angle_rotation([0, 0, 1], np.pi / 2), atol=1e-15)


def test_is_rigid_rejects():
    assert not is_rigid(np.diag([1.0, 1.0, -1.0, 1.0]))  # reflection
    assert not is_rigid(np.diag([2.0, 1.0, 1.0, 1.0]))  # scale
    bad = np.eye(4)
    bad[3, 0] = 1.0
    assert not is_rigid(bad)
    nan = np.eye(4)
    nan[0, 3] = np.nan
    assert not is_rigid(nan)
    assert not is_rigid(np.eye(3))


def test_transform_torch_batched_and_single():
    rng = np.random.default_rng(1)
    Ts = np.stack([random_transform(rng) for _ in range(4)])
    pts = rng.normal(size=(4, 20, 3))
    out = transform_torch(_t(pts), _t(Ts)).numpy()
    for b in range(4):
        np.testing.assert_allclose(out[b], transform_points(pts[b], Ts[b]), atol=1e-12)
    np.testing.assert_allclose(
        transform_torch(_t(pts[0]), _t(Ts[0])).numpy(), transform_points(pts[0], Ts[0]), atol=1e-12
    )


# ---------------------------------------------------------------------------------------------
# weighted Procrustes


def test_procrustes_recovers_exact_transform_unbatched():
    rng = np.random.default_rng(2)
    src = structured_scene(seed=1, n_points=500)
    for _ in range(5):
        T = random_transform(rng, max_translation=20.0)
        ref = transform_points(src, T)
        est = weighted_procrustes(_t(src), _t(ref)).numpy()
        assert est.shape == (4, 4)
        np.testing.assert_allclose(est, T, atol=1e-9)


def test_procrustes_recovers_exact_transform_batched_float32():
    rng = np.random.default_rng(3)
    B, N = 6, 40
    src = rng.normal(size=(B, N, 3)) * 2
    Ts = np.stack([random_transform(rng) for _ in range(B)])
    ref = np.stack([transform_points(src[b], Ts[b]) for b in range(B)])
    w = rng.uniform(0.1, 1.0, size=(B, N))
    est = weighted_procrustes(_t(src), _t(ref), _t(w)).numpy()
    assert est.shape == (B, 4, 4)
    np.testing.assert_allclose(est, Ts, atol=1e-9)
    est32 = weighted_procrustes(_t(src).float(), _t(ref).float(), _t(w).float())
    assert est32.dtype == torch.float32
    np.testing.assert_allclose(est32.numpy(), Ts, atol=2e-4)


def test_procrustes_ignores_zero_weight_outliers():
    rng = np.random.default_rng(4)
    src = rng.uniform(-5, 5, size=(60, 3))
    T = random_transform(rng)
    ref = transform_points(src, T)
    w = np.ones(60)
    out = rng.choice(60, size=30, replace=False)
    ref[out] = rng.uniform(-50, 50, size=(30, 3))  # 50 % gross outliers
    w[out] = 0.0
    np.testing.assert_allclose(weighted_procrustes(_t(src), _t(ref), _t(w)).numpy(), T, atol=1e-9)
    # negative weights are clamped to zero, not used as negative mass
    w[out] = -3.0
    np.testing.assert_allclose(weighted_procrustes(_t(src), _t(ref), _t(w)).numpy(), T, atol=1e-9)
    # and without the weights the outliers do spoil the fit (the test is able to fail)
    bad = weighted_procrustes(_t(src), _t(ref)).numpy()
    assert np.abs(bad - T).max() > 0.1


def test_procrustes_weighted_least_squares_optimum_matches_scipy():
    """Noisy correspondences: the weighted fit equals an independent Kabsch solution."""
    rng = np.random.default_rng(5)
    src = rng.normal(size=(100, 3)) * 3
    T = random_transform(rng)
    ref = transform_points(src, T) + rng.normal(scale=0.05, size=src.shape)
    w = rng.uniform(0.0, 1.0, size=100)
    est = weighted_procrustes(_t(src), _t(ref), _t(w)).numpy()
    wn = w / w.sum()
    cs, cr = wn @ src, wn @ ref
    rot, _ = Rotation.align_vectors(ref - cr, src - cs, weights=w)
    R = rot.as_matrix()
    np.testing.assert_allclose(est[:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(est[:3, 3], cr - R @ cs, atol=1e-9)


def test_procrustes_never_returns_reflection():
    rng = np.random.default_rng(6)
    src = rng.normal(size=(80, 3)) * np.array([3.0, 2.0, 1.0])
    mirror = np.diag([1.0, 1.0, -1.0])
    R0 = axis_angle_rotation([1, 2, 3], 0.7)
    ref = src @ (R0 @ mirror).T + np.array([1.0, 2.0, 3.0])  # improper map
    T = weighted_procrustes(_t(src), _t(ref)).numpy()
    assert is_rigid(T)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, abs=1e-9)
    # it is the best *proper* rotation: the same as scipy's (proper) Kabsch
    rot, _ = Rotation.align_vectors(ref - ref.mean(0), src - src.mean(0))
    np.testing.assert_allclose(T[:3, :3], rot.as_matrix(), atol=1e-8)
    # batched: every element proper
    Tb = weighted_procrustes(_t(np.stack([src, src])), _t(np.stack([ref, transform_points(src, np.eye(4))])))
    assert all(np.linalg.det(R) > 0.999999 for R in Tb[:, :3, :3].numpy())
    np.testing.assert_allclose(Tb[1].numpy(), np.eye(4), atol=1e-9)


def test_procrustes_degenerate_planar_set():
    """Coplanar correspondences still give the exact (proper) transform."""
    rng = np.random.default_rng(7)
    src = np.c_[rng.uniform(-2, 2, size=(30, 2)), np.zeros(30)]
    T = random_transform(rng)
    ref = transform_points(src, T)
    np.testing.assert_allclose(weighted_procrustes(_t(src), _t(ref)).numpy(), T, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# metrics


def test_rre_rte_known_values():
    I = np.eye(4)
    for deg in (0.0, 1.0, 10.0, 45.0, 90.0, 179.0):
        T = make_transform(rotation_about_z(np.radians(deg)), [0, 0, 0])
        assert relative_rotation_error(T, I) == pytest.approx(deg, abs=1e-6)
        assert relative_rotation_error(I, T) == pytest.approx(deg, abs=1e-6)
    # about an arbitrary axis, relative to a non-identity ground truth
    rng = np.random.default_rng(8)
    T_gt = random_transform(rng)
    T_est = T_gt.copy()
    T_est[:3, :3] = axis_angle_rotation([1, -1, 2], np.radians(7.5)) @ T_gt[:3, :3]
    assert relative_rotation_error(T_est, T_gt) == pytest.approx(7.5, abs=1e-6)
    T_est[:3, 3] += [0.3, -0.4, 0.0]
    assert relative_translation_error(T_est, T_gt) == pytest.approx(0.5, abs=1e-12)
    # 180 deg (trace = -1) is clipped, not NaN
    assert relative_rotation_error(np.diag([-1.0, -1.0, 1.0, 1.0]), I) == pytest.approx(180.0)


def test_overlap_mask_simple():
    source = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0]])
    T_gt = make_transform(np.eye(3), [10.0, 0, 0])
    target = np.array([[10.0, 0.02, 0], [11.05, 0, 0], [30, 0, 0]])
    assert overlap_mask(source, target, T_gt, radius=0.0375).tolist() == [True, False, False]
    assert overlap_mask(source, target, T_gt, radius=0.06).tolist() == [True, True, False]


def test_registration_rmse():
    rng = np.random.default_rng(9)
    src = rng.normal(size=(200, 3))
    T_gt = random_transform(rng)
    T_est = T_gt.copy()
    T_est[:3, 3] += [0.1, 0.0, 0.0]
    assert registration_rmse(src, T_est, T_gt) == pytest.approx(0.1, abs=1e-12)
    # a rotation error of theta about z through the origin of the source frame:
    # ||R p - p|| = 2 sin(theta / 2) * radial distance of p from the z axis
    theta = np.radians(4.0)
    T_est = T_gt @ make_transform(rotation_about_z(theta), [0, 0, 0])
    rad = np.linalg.norm(src[:, :2], axis=1)
    expected = np.sqrt(np.mean((2 * np.sin(theta / 2) * rad) ** 2))
    assert registration_rmse(src, T_est, T_gt) == pytest.approx(expected, rel=1e-9)
    mask = rad > 1.0
    exp_m = np.sqrt(np.mean((2 * np.sin(theta / 2) * rad[mask]) ** 2))
    assert registration_rmse(src, T_est, T_gt, mask) == pytest.approx(exp_m, rel=1e-9)
    assert np.isnan(registration_rmse(src, T_est, T_gt, np.zeros(200, bool)))


def test_quaternion_round_trip():
    from dipr_ros.core.geometry import quaternion_to_rotation, rotation_to_quaternion

    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quaternion_to_rotation(q)
        q2 = rotation_to_quaternion(R)
        assert q2[3] >= 0
        np.testing.assert_allclose(q2, q if q[3] >= 0 else -q, atol=1e-9)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rotation_to_quaternion(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0], atol=1e-12)
