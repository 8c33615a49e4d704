"""dipr_ros.core.geometry: SE(3) helpers, weighted Procrustes, RRE / RTE / RMSE / overlap."""

import inspect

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
from numerics import (
    eigenvector_atol,
    elementwise_rtol,
    gamma,
    quaternion_rotation_atol,
    reduction_atol,
    rodrigues_rotation_atol,
    rotation_angle_atol_deg,
    unit_roundoff,
    weighted_fit_atol,
)

F64 = np.float64
U64 = unit_roundoff(F64)
# conftest's rotations (random_rotation: a quaternion's, axis_angle_rotation: Rodrigues') against
# an exact rotation, entrywise
ROTATION_ATOL = max(quaternion_rotation_atol(F64), rodrigues_rotation_atol(F64))
# rotation_about_z: cos and sin, within 4 ulp each (elementwise_rtol counts them as 4 operations)
ROT_Z_ATOL = elementwise_rtol(F64, 4) / 2
PROCRUSTES_EPS = inspect.signature(weighted_procrustes).parameters["eps"].default


def _t(x):
    return torch.as_tensor(x, dtype=torch.float64)


def _rigid_atol(points, T, evaluations=2):
    """p' = R p + t by two implementations (`evaluations` = 1: one against the exact value): per
    coordinate a 3-term dot plus t, its |terms| summing to <= |p| + |t| (|R_i| = 1)."""
    mag = np.linalg.norm(points, axis=-1).max() + np.abs(np.asarray(T)[..., :3, 3]).max()
    return reduction_atol(F64, 4, mag) * evaluations / 2


def _procrustes_atol(src, ref, w=None, dtype=F64, data_atol=0.0, truth_atol=0.0, t=None):
    """weighted_fit_atol of weighted_procrustes (centred H, weights normalised by W + its eps)."""
    return weighted_fit_atol(src, ref, w, dtype, data_atol, truth_atol, t, eps=PROCRUSTES_EPS)


def _assert_fit(est, R, t, atols):
    """est (..., 4, 4) against the rotation R and translation t within the (rotation, translation)
    bounds `atols`; the last row is exact."""
    est = np.asarray(est)
    np.testing.assert_allclose(est[..., :3, :3], R, rtol=0, atol=atols[0])
    np.testing.assert_allclose(est[..., :3, 3], t, rtol=0, atol=atols[1])
    np.testing.assert_array_equal(est[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], est[..., 3, :].shape))


# ---------------------------------------------------------------------------------------------
# SE(3) helpers


@pytest.mark.numerics
def test_make_inverse_apply():
    rng = np.random.default_rng(0)
    T = random_transform(rng)
    assert is_rigid(T)
    pts = rng.normal(size=(50, 3)) * 3
    np.testing.assert_allclose(
        apply_transform(pts, T), transform_points(pts, T), rtol=0, atol=_rigid_atol(pts, T)
    )
    Ti = inverse_transform(T)
    # R^T R: twice R's distance from a rotation (3 terms); R^T t - R^T t: two 3-term sums of |t|
    t_norm = np.linalg.norm(T[:3, 3])
    inverse_atol = 6 * ROTATION_ATOL + reduction_atol(F64, 4, 2 * t_norm + 1.0)
    np.testing.assert_allclose(Ti @ T, np.eye(4), rtol=0, atol=inverse_atol)
    # there and back: two applications of gamma(4) (|p| + 2 |t|) each, and R^T R's distance from I
    p_norm = np.linalg.norm(pts, axis=1).max()
    back_atol = 2 * reduction_atol(F64, 4, p_norm + 2 * t_norm) + 6 * np.sqrt(3) * ROTATION_ATOL * p_norm
    np.testing.assert_allclose(apply_transform(apply_transform(pts, T), Ti), pts, rtol=0, atol=back_atol)
    M = make_transform(T[:3, :3], T[:3, 3].tolist())
    assert np.array_equal(M, T)
    # p' = R p + t by hand for one point
    p = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(
        apply_transform(p[None], T)[0], T[:3, :3] @ p + T[:3, 3], rtol=0, atol=_rigid_atol(p[None], T)
    )


@pytest.mark.numerics
def test_rotation_about_z():
    R = rotation_about_z(np.pi / 2)
    # fl(pi / 2) is within u pi / 2 of pi / 2, so its cosine is within that of 0
    np.testing.assert_allclose(R @ [1.0, 0, 0], [0, 1.0, 0], rtol=0, atol=U64 * np.pi / 2 + ROT_Z_ATOL)
    np.testing.assert_allclose(
        R, axis_angle_rotation([0, 0, 1], np.pi / 2), rtol=0, atol=ROT_Z_ATOL + ROTATION_ATOL
    )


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


@pytest.mark.numerics
def test_transform_torch_batched_and_single():
    rng = np.random.default_rng(1)
    Ts = np.stack([random_transform(rng) for _ in range(4)])
    pts = rng.normal(size=(4, 20, 3))
    out = transform_torch(_t(pts), _t(Ts)).numpy()
    for b in range(4):
        np.testing.assert_allclose(
            out[b], transform_points(pts[b], Ts[b]), rtol=0, atol=_rigid_atol(pts[b], Ts[b])
        )
    np.testing.assert_allclose(
        transform_torch(_t(pts[0]), _t(Ts[0])).numpy(),
        transform_points(pts[0], Ts[0]),
        rtol=0,
        atol=_rigid_atol(pts[0], Ts[0]),
    )


# ---------------------------------------------------------------------------------------------
# weighted Procrustes


@pytest.mark.numerics
def test_procrustes_recovers_exact_transform_unbatched():
    rng = np.random.default_rng(2)
    src = structured_scene(seed=1, n_points=500)
    for _ in range(5):
        T = random_transform(rng, max_translation=20.0)
        ref = transform_points(src, T)
        est = weighted_procrustes(_t(src), _t(ref)).numpy()
        assert est.shape == (4, 4)
        # ref = R src + t up to transform_points' rounding
        atols = _procrustes_atol(src, ref, None, F64, _rigid_atol(src, T, 1), ROTATION_ATOL, T[:3, 3])
        _assert_fit(est, T[:3, :3], T[:3, 3], atols)


@pytest.mark.numerics
def test_procrustes_recovers_exact_transform_batched_float32():
    rng = np.random.default_rng(3)
    B, N = 6, 40
    src = rng.normal(size=(B, N, 3)) * 2
    Ts = np.stack([random_transform(rng) for _ in range(B)])
    ref = np.stack([transform_points(src[b], Ts[b]) for b in range(B)])
    w = rng.uniform(0.1, 1.0, size=(B, N))
    est = weighted_procrustes(_t(src), _t(ref), _t(w)).numpy()
    assert est.shape == (B, 4, 4)
    data = max(_rigid_atol(src[b], Ts[b], 1) for b in range(B))
    _assert_fit(
        est,
        Ts[:, :3, :3],
        Ts[:, :3, 3],
        _procrustes_atol(src, ref, w, F64, data, ROTATION_ATOL, Ts[:, :3, 3]),
    )
    est32 = weighted_procrustes(_t(src).float(), _t(ref).float(), _t(w).float())
    assert est32.dtype == torch.float32
    # the float32 copies of src and ref are off by u32 |x| (the weights' rounding leaves H = C R^T)
    data32 = data + unit_roundoff(np.float32) * max(np.abs(src).max(), np.abs(ref).max())
    atols32 = _procrustes_atol(src, ref, w, np.float32, data32, ROTATION_ATOL, Ts[:, :3, 3])
    _assert_fit(est32.numpy(), Ts[:, :3, :3], Ts[:, :3, 3], atols32)


@pytest.mark.numerics
def test_procrustes_ignores_zero_weight_outliers():
    rng = np.random.default_rng(4)
    src = rng.uniform(-5, 5, size=(60, 3))
    T = random_transform(rng)
    ref = transform_points(src, T)
    w = np.ones(60)
    out = rng.choice(60, size=30, replace=False)
    ref[out] = rng.uniform(-50, 50, size=(30, 3))  # 50 % gross outliers
    w[out] = 0.0
    atols = _procrustes_atol(src, ref, w, F64, _rigid_atol(src, T, 1), ROTATION_ATOL, T[:3, 3])
    _assert_fit(weighted_procrustes(_t(src), _t(ref), _t(w)).numpy(), T[:3, :3], T[:3, 3], atols)
    # negative weights are clamped to zero, not used as negative mass
    w[out] = -3.0
    _assert_fit(weighted_procrustes(_t(src), _t(ref), _t(w)).numpy(), T[:3, :3], T[:3, 3], atols)
    # and without the weights the outliers do spoil the fit (the test is able to fail)
    bad = weighted_procrustes(_t(src), _t(ref)).numpy()
    assert np.abs(bad - T).max() > 0.1


# scipy's Rotation keeps a quaternion: from_matrix (a square root, a division and <= 4 sums per
# component) and back to a matrix
SCIPY_ROUND_TRIP = quaternion_rotation_atol(F64, gamma(8, F64))


@pytest.mark.numerics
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
    # two evaluations of the same optimum, each within the fit's bound
    rot_atol, trans_atol = _procrustes_atol(src, ref, w, t=est[:3, 3])
    _assert_fit(
        est,
        R,
        cr - R @ cs,
        (2 * rot_atol + SCIPY_ROUND_TRIP, 2 * trans_atol + SCIPY_ROUND_TRIP * np.abs(cs).sum()),
    )


@pytest.mark.numerics
def test_procrustes_never_returns_reflection():
    rng = np.random.default_rng(6)
    src = rng.normal(size=(80, 3)) * np.array([3.0, 2.0, 1.0])
    mirror = np.diag([1.0, 1.0, -1.0])
    R0 = axis_angle_rotation([1, 2, 3], 0.7)
    ref = src @ (R0 @ mirror).T + np.array([1.0, 2.0, 3.0])  # improper map
    T = weighted_procrustes(_t(src), _t(ref)).numpy()
    assert is_rigid(T)
    # R = V D U^T: U and V orthonormal to gamma(9) (LAPACK) and a 3-term product, so R^T R = I + E
    # with |E| <= 2 (2 gamma(9) + gamma(3)); det R = 1 + tr(E) / 2, and det's own 6 triple products
    det_atol = 3 * (2 * gamma(9, F64) + gamma(3, F64)) + gamma(9, F64) * 6
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, rel=0, abs=det_atol)
    # it is the best *proper* rotation: the same as scipy's (proper) Kabsch (two evaluations)
    rot, _ = Rotation.align_vectors(ref - ref.mean(0), src - src.mean(0))
    rot_atol = 2 * _procrustes_atol(src, ref)[0] + SCIPY_ROUND_TRIP
    np.testing.assert_allclose(T[:3, :3], rot.as_matrix(), rtol=0, atol=rot_atol)
    # batched: every element proper
    Tb = weighted_procrustes(_t(np.stack([src, src])), _t(np.stack([ref, transform_points(src, np.eye(4))])))
    assert all(np.linalg.det(R) == pytest.approx(1.0, rel=0, abs=det_atol) for R in Tb[:, :3, :3].numpy())
    identity_atols = _procrustes_atol(src, src, None, F64, _rigid_atol(src, np.eye(4), 1), 0.0, np.zeros(3))
    _assert_fit(Tb[1].numpy(), np.eye(3), np.zeros(3), identity_atols)


@pytest.mark.numerics
def test_procrustes_degenerate_planar_set():
    """Coplanar correspondences still give the exact (proper) transform."""
    rng = np.random.default_rng(7)
    src = np.c_[rng.uniform(-2, 2, size=(30, 2)), np.zeros(30)]
    T = random_transform(rng)
    ref = transform_points(src, T)
    atols = _procrustes_atol(src, ref, None, F64, _rigid_atol(src, T, 1), ROTATION_ATOL, T[:3, 3])
    _assert_fit(weighted_procrustes(_t(src), _t(ref)).numpy(), T[:3, :3], T[:3, 3], atols)


# ---------------------------------------------------------------------------------------------
# metrics


def _rmse_atol(src, T, rotation_atol, rmse, coord_atol=0.0):
    """registration_rmse: per coordinate two evaluations of R p + t, `rotation_atol` of the estimate's
    rotation (entrywise, times |p|_1) and `coord_atol`; the RMS is a norm (off by <= the RMS of the
    coordinate errors, sqrt(3) times the largest), its squares, sums and sqrt gamma(N + 5)."""
    coord = _rigid_atol(src, T) + rotation_atol * np.abs(src).sum(1).max() + coord_atol
    return np.sqrt(3) * coord + gamma(len(src) + 5, F64) * rmse


@pytest.mark.numerics
def test_rre_rte_known_values():
    I = np.eye(4)
    for deg in (0.0, 1.0, 10.0, 45.0, 90.0, 179.0):
        T = make_transform(rotation_about_z(np.radians(deg)), [0, 0, 0])
        atol = rotation_angle_atol_deg(F64, ROT_Z_ATOL, deg)
        assert relative_rotation_error(T, I) == pytest.approx(deg, rel=0, abs=atol)
        assert relative_rotation_error(I, T) == pytest.approx(deg, rel=0, abs=atol)
    # about an arbitrary axis, relative to a non-identity ground truth
    rng = np.random.default_rng(8)
    T_gt = random_transform(rng)
    T_est = T_gt.copy()
    T_est[:3, :3] = axis_angle_rotation([1, -1, 2], np.radians(7.5)) @ T_gt[:3, :3]
    # T_est's rotation: a product of two of conftest's rotations
    atol = rotation_angle_atol_deg(F64, 6 * ROTATION_ATOL + gamma(3, F64), 7.5)
    assert relative_rotation_error(T_est, T_gt) == pytest.approx(7.5, rel=0, abs=atol)
    T_est[:3, 3] += [0.3, -0.4, 0.0]
    # t + offset - t rounds twice per coordinate (|t| + 0.4), the 2-norm gamma(4)
    rte_atol = reduction_atol(F64, 3, np.abs(T_gt[:3, 3]).max() + 0.5)
    assert relative_translation_error(T_est, T_gt) == pytest.approx(0.5, rel=0, abs=rte_atol)
    # 180 deg (trace = -1) is clipped, not NaN: atan2(0, -1) = fl(pi), then the degree conversion
    rre = relative_rotation_error(np.diag([-1.0, -1.0, 1.0, 1.0]), I)
    assert rre == pytest.approx(180.0, rel=elementwise_rtol(F64, 2) + elementwise_rtol(F64, 4))


def test_overlap_mask_simple():
    source = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0]])
    T_gt = make_transform(np.eye(3), [10.0, 0, 0])
    target = np.array([[10.0, 0.02, 0], [11.05, 0, 0], [30, 0, 0]])
    assert overlap_mask(source, target, T_gt, radius=0.0375).tolist() == [True, False, False]
    assert overlap_mask(source, target, T_gt, radius=0.06).tolist() == [True, True, False]


@pytest.mark.numerics
def test_registration_rmse():
    rng = np.random.default_rng(9)
    src = rng.normal(size=(200, 3))
    T_gt = random_transform(rng)
    T_est = T_gt.copy()
    T_est[:3, 3] += [0.1, 0.0, 0.0]
    shift = U64 * (np.abs(T_gt[:3, 3]).max() + 0.1)  # t + 0.1 rounded
    atol = _rmse_atol(src, T_est, 0.0, 0.1, shift)
    assert registration_rmse(src, T_est, T_gt) == pytest.approx(0.1, rel=0, abs=atol)
    # a rotation error of theta about z through the origin of the source frame:
    # ||R p - p|| = 2 sin(theta / 2) * radial distance of p from the z axis
    theta = np.radians(4.0)
    T_est = T_gt @ make_transform(rotation_about_z(theta), [0, 0, 0])
    rad = np.linalg.norm(src[:, :2], axis=1)
    expected = np.sqrt(np.mean((2 * np.sin(theta / 2) * rad) ** 2))
    # R_gt Rz: Rz's entries (3 terms) and the product; R_gt is used by both sides (|R_gt x| = |x|
    # to 6 ROTATION_ATOL); the expected value's own sin, norms, squares, mean and sqrt
    rotation_atol = 3 * ROT_Z_ATOL + gamma(3, F64)
    exact = lambda e, n: (gamma(n + 10, F64) + 6 * ROTATION_ATOL) * e
    atol = _rmse_atol(src, T_est, rotation_atol, expected) + exact(expected, len(src))
    assert registration_rmse(src, T_est, T_gt) == pytest.approx(expected, rel=0, abs=atol)
    mask = rad > 1.0
    exp_m = np.sqrt(np.mean((2 * np.sin(theta / 2) * rad[mask]) ** 2))
    atol_m = _rmse_atol(src[mask], T_est, rotation_atol, exp_m) + exact(exp_m, int(mask.sum()))
    assert registration_rmse(src, T_est, T_gt, mask) == pytest.approx(exp_m, rel=0, abs=atol_m)
    assert np.isnan(registration_rmse(src, T_est, T_gt, np.zeros(200, bool)))


@pytest.mark.numerics
def test_quaternion_round_trip():
    from dipr_ros.core.geometry import quaternion_to_rotation, rotation_to_quaternion

    # R from a quaternion; back through the eigenvector of the Bar-Itzhack matrix (||.|| = 1, gap
    # 4 / 3, entries 3 terms of R over 3); the test's q is unit to gamma(6) (its normalisation)
    R_atol = quaternion_rotation_atol(F64)
    q_atol = eigenvector_atol(F64, 4, 1.0, 4.0 / 3.0, gamma(3, F64) + R_atol) + gamma(6, F64)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quaternion_to_rotation(q)
        q2 = rotation_to_quaternion(R)
        assert q2[3] >= 0
        np.testing.assert_allclose(q2, q if q[3] >= 0 else -q, rtol=0, atol=q_atol)
        np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=6 * R_atol + gamma(3, F64))
    exact_atol = eigenvector_atol(F64, 4, 1.0, 4.0 / 3.0, gamma(3, F64))
    np.testing.assert_allclose(
        rotation_to_quaternion(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0], rtol=0, atol=exact_atol
    )
