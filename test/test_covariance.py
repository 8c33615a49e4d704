"""dipr_ros.core.covariance: the registration covariance against Monte-Carlo fits, its
composition and frame changes (exact adjoint identities), the ROS convention."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dipr_ros.core import covariance as cov

from numerics import (
    eigenvector_atol,
    elementwise_rtol,
    first_order_atol,
    gamma,
    quaternion_rotation_atol,
    reduction_atol,
    unit_roundoff,
)

SIGMA = 0.02  # m, correspondence noise of the Monte-Carlo fits
F64 = np.float64
# scipy's Rotation.from_rotvec(...).as_matrix(): the quaternion from sin / cos of theta / 2 and a
# norm (<= 8 roundings per component), then its matrix
SCIPY_ROTATION_ATOL = quaternion_rotation_atol(F64, gamma(8, F64))


def _V(phi) -> np.ndarray:
    """SE(3) left Jacobian of rotation vector phi: Exp((rho, phi)) has translation V rho."""
    th, K = np.linalg.norm(phi), cov.skew(phi)
    if th < 1e-9:
        return np.eye(3) + K / 2
    return np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * K @ K


def _exp(xi) -> np.ndarray:
    """SE(3) exponential of (translation, rotation) xi."""
    return _transform(xi[3:], _V(xi[3:]) @ xi[:3])


def _log(T) -> np.ndarray:
    phi = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return np.concatenate([np.linalg.solve(_V(phi), T[:3, 3]), phi])


def _transform(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _exp_atol(xi) -> np.ndarray:
    """Entrywise bound (4, 4) of _exp(xi) against the exact exponential: the rotation's
    (SCIPY_ROTATION_ATOL); t = V rho with V's entries <= 3 rounded ~11 times, and (1 - cos) /
    theta^2 cancelling to 2 u / theta^2, times K (<= theta): 2 u / theta; below 1e-9 the dropped
    terms of V = I + K / 2 (<= theta^2)."""
    theta, rho = np.linalg.norm(xi[3:]), np.abs(xi[:3]).sum()
    v_coef = theta**2 if theta < 1e-9 else 2 * unit_roundoff(F64) / theta
    out = np.zeros((4, 4))
    out[:3, :3] = SCIPY_ROTATION_ATOL
    out[:3, 3] = (3 * gamma(11, F64) + v_coef) * rho
    return out


def _product(A, A_atol, B, B_atol):
    """fl(A @ B) and its entrywise bound against the exact product of the exact factors."""
    absA, absB = np.abs(A), np.abs(B)
    return A @ B, A_atol @ absB + absA @ B_atol + gamma(A.shape[1], F64) * (absA @ absB)


def _kabsch(p, q) -> np.ndarray:
    """Least-squares T with q ~ T p (an independent reference fit)."""
    pc, qc = p.mean(0), q.mean(0)
    U, _, Vt = np.linalg.svd((p - pc).T @ (q - qc))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return _transform(Rotation.from_matrix(R).as_rotvec(), qc - R @ pc)


def _corr(p, q):
    return {
        "source": p.astype(np.float32),
        "target": q.astype(np.float32),
        "inliers": np.ones(len(p), bool),
        "scores": np.ones(len(p), np.float32),
    }


@pytest.fixture(scope="module")
def monte_carlo():
    """400 fits of 150 noisy correspondences of an off-centre cloud: (T_true, fits, predicted)."""
    rng = np.random.default_rng(0)
    p = rng.uniform([15.0, -5.0, -1.0], [25.0, 5.0, 3.0], size=(150, 3))
    T = _transform([0.05, -0.02, 0.6], [3.0, -1.0, 0.2])
    fits, predicted = [], []
    for _ in range(400):
        q = p @ T[:3, :3].T + T[:3, 3] + rng.normal(scale=SIGMA, size=p.shape)
        T_hat = _kabsch(p, q)
        fits.append(T_hat)
        predicted.append(cov.registration_covariance(T_hat, _corr(p, q)))
    return T, fits, np.mean(predicted, axis=0)


def _close(empirical, predicted, tol):
    """Relative Frobenius distance of the correlation-scaled matrices (and the diagonals)."""
    d = np.sqrt(np.diag(predicted))
    rel = np.linalg.norm((empirical - predicted) / np.outer(d, d)) / 6.0
    ratio = np.diag(empirical) / np.diag(predicted)
    return rel < tol and np.all(np.abs(ratio - 1.0) < 0.25), (rel, ratio)


def test_registration_covariance_matches_the_spread_of_fits(monte_carlo):
    T, fits, predicted = monte_carlo
    errors = np.array([_log(T_hat @ np.linalg.inv(T)) for T_hat in fits])  # left perturbations
    ok, why = _close(np.cov(errors.T), predicted, 0.1)
    assert ok, why


def test_ros_convention_is_position_and_orientation_error(monte_carlo):
    T, fits, predicted = monte_carlo
    errors = np.array(
        [
            np.concatenate(
                [T_hat[:3, 3] - T[:3, 3], Rotation.from_matrix(T_hat[:3, :3] @ T[:3, :3].T).as_rotvec()]
            )
            for T_hat in fits
        ]
    )
    ros = cov.ros_pose_covariance(predicted, T)
    ok, why = _close(np.cov(errors.T), ros, 0.1)
    assert ok, why
    # the pose is away from the origin, so a rotation about the origin also moves it: the two
    # conventions differ
    assert np.max(np.abs(np.diag(predicted)[:3] / np.diag(ros)[:3] - 1)) > 0.2


@pytest.mark.numerics
def test_noise_floor_and_too_few_inliers():
    p = np.random.default_rng(1).uniform(-5, 5, size=(50, 3))
    exact = cov.registration_covariance(np.eye(4), _corr(p, p))
    assert np.all(np.diag(exact) > 0)  # MIN_SIGMA_M, never "perfect"
    assert np.sqrt(exact[0, 0]) == pytest.approx(cov.MIN_SIGMA_M / np.sqrt(50), rel=0.05)
    c = _corr(p, p)
    c["inliers"][2:] = False
    np.testing.assert_array_equal(cov.registration_covariance(np.eye(4), c), cov.unknown())


@pytest.mark.numerics
def test_points_on_a_line_leave_the_rotation_about_it_unknown():
    x = np.linspace(-10, 10, 40)
    p = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    q = p + np.random.default_rng(2).normal(scale=SIGMA, size=p.shape)
    c = cov.registration_covariance(np.eye(4), _corr(p, q))
    var = np.diag(c)
    # rotation about x: no information. V diag(var) V^T's entry: the eigenvector of the zero
    # eigenvalue within delta of e_rx (H = sum J^T J, J = [I, -[p]x], rounded as 40-term sums), so
    # the variance is UNKNOWN_VARIANCE to 2 delta^2 (the other columns' share of it is <= delta^2
    # of the smaller variances) and the 6-term reconstruction's rounding
    y = p.astype(np.float32).astype(F64)
    J = np.concatenate([np.tile(np.eye(3), (len(y), 1, 1)), -np.stack([cov.skew(v) for v in y])], axis=2)
    w = np.linalg.eigvalsh(np.einsum("nki,nkj->ij", J, J))
    delta = eigenvector_atol(F64, 6, w[-1], w[1] - w[0], reduction_atol(F64, len(y), w[-1]))
    assert var[3] == pytest.approx(cov.UNKNOWN_VARIANCE, rel=2 * delta**2 + gamma(7, F64), abs=0)
    assert np.all(var[[0, 1, 2, 4, 5]] < 1e-3)


@pytest.mark.numerics
def test_adjoint_identity():
    rng = np.random.default_rng(3)
    E = _transform(rng.normal(size=3), rng.normal(size=3) * 2)
    xi = rng.normal(size=6) * 0.1
    # E within SCIPY_ROTATION_ATOL of a rigid transform (its rotation block; t is given). Left:
    # Ad(E) xi (R, and [t]x R's 3-term products; a 6-term product) through _exp. Right: the two
    # 4x4 products and inv(E): LU is backward stable (E + F, |F| <= gamma(3 n) |L||U| <= gamma(12)
    # |E|), so inv(E) is off by |E^-1| (|E_atol| + gamma(12) |E|) |E^-1|
    E_atol = np.zeros((4, 4))
    E_atol[:3, :3] = SCIPY_ROTATION_ATOL
    Ad, xi_ad = cov.adjoint(E), cov.adjoint(E) @ xi
    Ad_atol = np.zeros((6, 6))
    Ad_atol[:3, :3] = Ad_atol[3:, 3:] = SCIPY_ROTATION_ATOL
    Ad_atol[:3, 3:] = np.abs(cov.skew(E[:3, 3])) @ (np.abs(E[:3, :3]) * gamma(3, F64) + SCIPY_ROTATION_ATOL)
    xi_atol = Ad_atol @ np.abs(xi) + gamma(6, F64) * (np.abs(Ad) @ np.abs(xi))
    left_atol = _exp_atol(xi_ad) + first_order_atol(_exp, xi_ad, xi_atol)
    Ei = np.linalg.inv(E)
    Ei_atol = np.abs(Ei) @ (E_atol + gamma(12, F64) * np.abs(E)) @ np.abs(Ei)
    EX, EX_atol = _product(E, E_atol, _exp(xi), _exp_atol(xi))
    right, right_atol = _product(EX, EX_atol, Ei, Ei_atol)
    np.testing.assert_allclose(_exp(xi_ad), right, rtol=0, atol=(left_atol + right_atol).max())


@pytest.mark.numerics
def test_compose_against_sampled_poses():
    rng = np.random.default_rng(4)
    A, B = _transform([0.1, 0.2, 1.0], [5.0, 2.0, 0.5]), _transform([0.0, 0.1, -0.4], [2.0, 0.0, 1.0])
    La, Lb = np.diag([3e-3, 2e-3, 1e-3, 2e-3, 1e-3, 3e-3]), np.diag([1e-3, 3e-3, 2e-3, 1e-3, 2e-3, 1e-3])
    errors = []
    for _ in range(3000):
        A2, B2 = _exp(La @ rng.normal(size=6)) @ A, _exp(Lb @ rng.normal(size=6)) @ B
        errors.append(_log(A2 @ B2 @ np.linalg.inv(A @ B)))
    predicted = cov.compose(La @ La, A, Lb @ Lb)
    ok, why = _close(np.cov(np.array(errors).T), predicted, 0.08)
    assert ok, why


@pytest.mark.numerics
def test_change_frame_and_body_covariance():
    rng = np.random.default_rng(5)
    E, T = _transform([0.0, 0.3, 0.2], [0.5, 0.0, 1.8]), _transform([0.1, 0.0, 0.4], [4.0, 1.0, 0.0])
    L = np.diag([2e-2, 1e-2, 3e-2, 1e-2, 2e-2, 1e-2])
    xis = [L @ rng.normal(size=6) for _ in range(2000)]
    base = [_log(E @ _exp(xi) @ T @ np.linalg.inv(E) @ np.linalg.inv(E @ T @ np.linalg.inv(E))) for xi in xis]
    assert _close(np.cov(np.array(base).T), cov.change_frame(L @ L, E), 0.08)[0]
    body = [_log(np.linalg.inv(T) @ _exp(xi) @ T) for xi in xis]  # T Exp(eta) = Exp(xi) T
    assert _close(np.cov(np.array(body).T), cov.body_covariance(L @ L, T), 0.08)[0]


@pytest.mark.numerics
def test_twist_covariance():
    rel, c = _transform([0, 0, 0.1], [1.0, 0, 0]), np.diag([4e-4] * 3 + [1e-4] * 3)
    # the same body_covariance call, over dt^2 = 0.25 (a power of two: exact)
    np.testing.assert_array_equal(cov.twist_covariance(c, rel, 0.5), cov.body_covariance(c, rel) / 0.25)
    np.testing.assert_array_equal(cov.twist_covariance(c, rel, 0.0), cov.unknown())


@pytest.mark.numerics
def test_odometry_covariance_grows_with_keyframes_and_resets():
    oc = cov.OdometryCovariance()
    step, rel_cov = _transform([0, 0, 0.05], [1.0, 0, 0]), np.diag([1e-4] * 3 + [1e-5] * 3)
    pose, traces = np.eye(4), []
    for _ in range(5):
        traces.append(np.trace(oc.update(pose, rel_cov, new_keyframe=True)[:3, :3]))
        pose = pose @ step
    assert all(b > a for a, b in zip(traces, traces[1:]))
    kf = oc.keyframe.copy()
    oc.update(pose, rel_cov * 100, new_keyframe=False)  # not a keyframe: the next one builds on kf
    np.testing.assert_array_equal(oc.keyframe, kf)
    oc.reset()
    np.testing.assert_array_equal(oc.keyframe, np.zeros((6, 6)))
    sx, sr = cov.std_devs(np.diag([4.0, 9.0, 16.0, 1.0, 0.25, 0.0]))
    np.testing.assert_array_equal(sx, [2, 3, 4])  # square roots of squares: exact
    np.testing.assert_array_equal(sr, [1, 0.5, 0])


def test_point_to_plane_covariance_orders_translation_first():
    """Information in the ICP's (omega, v) order -> covariance in (translation, rotation) order."""
    info = np.diag([1.0, 4.0, 16.0, 100.0, 400.0, 1600.0])  # (omega, v): powers of two over 1e2
    c = cov.point_to_plane_covariance(info, 0.5)  # sigma^2 = 0.25
    np.testing.assert_allclose(
        np.diag(c),
        [0.25 / 100, 0.25 / 400, 0.25 / 1600, 0.25, 0.25 / 4, 0.25 / 16],
        rtol=4 * gamma(6, F64),  # eigendecomposition of a diagonal matrix, then a division
        atol=0,
    )
    floor = cov.point_to_plane_covariance(info, 0.0)  # no residual: the noise floor
    assert floor[3, 3] == pytest.approx(cov.MIN_SIGMA_M**2, rel=4 * gamma(6, F64))
    np.testing.assert_array_equal(cov.point_to_plane_covariance(None, 0.1), cov.unknown())


def test_prediction_covariance_is_the_extrapolated_motion_with_a_floor():
    moved = _transform([0, 0, np.radians(20.0)], [3.0, 4.0, 0.0])  # 5 m, 20 deg
    c = cov.prediction_covariance(moved, 1.0, 10.0)
    np.testing.assert_allclose(np.sqrt(np.diag(c)[:3]), 5.0, rtol=gamma(4, F64), atol=0)
    # cos = (trace - 1) / 2 of entries within SCIPY_ROTATION_ATOL (+ its 3-term sum), through arccos
    # (slope 1 / sin 20 deg, 4 ulp of its own), then the square root of the square (gamma(2))
    dcos = 1.5 * SCIPY_ROTATION_ATOL + gamma(3, F64)
    angle_atol = np.degrees(dcos / np.sin(np.radians(20.0)) + elementwise_rtol(F64, 4)) + 20.0 * gamma(2, F64)
    np.testing.assert_allclose(np.degrees(np.sqrt(np.diag(c)[3:])), 20.0, rtol=0, atol=angle_atol)
    still = cov.prediction_covariance(np.eye(4), 1.0, 10.0)  # no motion: one keyframe spacing
    np.testing.assert_array_equal(np.diag(still)[:3], [1.0] * 3)
    np.testing.assert_allclose(np.sqrt(np.diag(still)[3:]), np.radians(10.0), rtol=gamma(2, F64), atol=0)


def test_odometry_covariance_recoveries_and_reanchor():
    """Recoveries compose with the last pose's covariance (previous scan), add the map fit's to
    the keyframe's (local map); a re-anchor's inflated covariance becomes the keyframe's."""
    oc = cov.OdometryCovariance()
    step, rel_cov = _transform([0, 0, 0.05], [1.0, 0, 0]), np.diag([1e-4] * 3 + [1e-5] * 3)
    kf = oc.update(np.eye(4), rel_cov, new_keyframe=True)
    last = oc.update(step, rel_cov, new_keyframe=False)
    np.testing.assert_array_equal(oc.last, last)
    np.testing.assert_array_equal(oc.update_from_last(step, rel_cov, False), cov.compose(last, step, rel_cov))
    np.testing.assert_array_equal(oc.keyframe, kf)
    np.testing.assert_array_equal(oc.update_on_map(rel_cov, True), kf + rel_cov)
    gap = cov.prediction_covariance(step, 1.0, 10.0)
    anchored = oc.reanchor(step, gap)
    np.testing.assert_array_equal(oc.keyframe, anchored)
    assert np.all(np.diag(anchored) >= np.diag(gap))


def test_pose_std_values():
    from dipr_ros.core.covariance import pose_std_values

    assert pose_std_values(None, np.eye(4)) == {}
    cov = np.diag([0.01, 0.01, 0.01, 0.04, 0.04, 0.04])  # rotation first or not: all equal here
    v = pose_std_values(cov, np.eye(4))
    assert set(v) == {"pose_std.xyz_m", "pose_std.rpy_deg"}
    assert [len(v[k].split()) for k in sorted(v)] == [3, 3]
