"""dipr_ros.ros.frames: REP 105 odom -> base from sensor odometry and a base -> sensor extrinsic."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from dipr_ros.app.frontend import twist_between
from dipr_ros.app.settings import extrinsic_problem
from dipr_ros.core.covariance import change_frame
from dipr_ros.core.geometry import inverse_transform
from dipr_ros.ros import frames

from numerics import elementwise_rtol, gamma, quaternion_rotation_atol, reduction_atol

F64 = np.float64
TRIG = elementwise_rtol(F64, 4)  # np.cos / np.sin (and scipy's): within 4 ulp (relative)
# scipy's quaternion of an Euler triple: three elementary quaternions (sin / cos of half angles,
# TRIG) composed by two Hamilton products (4-term sums of unit terms): off the exact one by
QUAT_ATOL = 3 * TRIG + reduction_atol(F64, 4, 1.0, depth=2)


def _mul(*factors):
    """(product, entrywise error bound) of a left-to-right chain of (matrix, its error) factors:
    each step reduces 4 terms whose absolute values sum to |P| @ |M| (numerics.reduction_atol per
    entry) and carries both factors' errors (first order)."""
    P, err = factors[0]
    for M, e in factors[1:]:
        err = err @ np.abs(M) + np.abs(P) @ e + reduction_atol(F64, 4, 1.0) * (np.abs(P) @ np.abs(M))
        P = P @ M
    return P, err


def _inv(A, err):
    """np.linalg.inv (LAPACK gesv) and its entrywise error bound: |X - A^-1| <= gamma(3n) |X| |L| |U|
    |X| (Higham, ASNA Thm 9.4: the residual, through A^-1 ~ X; L, U from scipy's getrf, the same
    factorisation), and A's error through A^-1 dA A^-1."""
    X = np.linalg.inv(A)
    P, L, U = scipy.linalg.lu(A)  # A = P L U
    residual = gamma(12, F64) * P @ np.abs(L) @ np.abs(U) @ np.abs(X)
    return X, np.abs(X) @ residual + np.abs(X) @ err @ np.abs(X)


def _rigid_inv(T, err):
    """inverse_transform(T) = [R^T, -R^T t] and its error against T^-1: R^T - R^-1 = R^-1 (R R^T - I)
    for an R that is not exactly orthogonal (this product's rounding included), the 3-term product
    -R^T t, and T's error."""
    R, t = T[:3, :3], T[:3, 3]
    Rt, eR, et = np.abs(R.T), err[:3, :3].T, err[:3, 3]
    out = np.zeros((4, 4))
    out[:3, :3] = Rt @ (np.abs(R @ R.T - np.eye(3)) + reduction_atol(F64, 3, 1.0)) + eR
    out[:3, 3] = out[:3, :3] @ np.abs(t) + Rt @ et + reduction_atol(F64, 3, 1.0) * (Rt @ np.abs(t))
    return inverse_transform(T), out


def _transform(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


# a LiDAR 1.2 m ahead of and 1.8 m above base_link, pitched down 5 deg and yawed 90 deg
E = _transform(Rotation.from_euler("xyz", [0.0, 0.087, np.pi / 2]).as_rotvec(), [1.2, 0.0, 1.8])


def _world_T_base(t: float) -> np.ndarray:
    """A robot driving a left curve at 2 m/s, 0.3 rad/s, on a slight slope."""
    return _transform(
        [0.0, 0.02 * t, 0.3 * t], [2.0 * np.sin(0.3 * t) / 0.3, 2.0 * (1 - np.cos(0.3 * t)) / 0.3, 0.1 * t]
    )


def _sensor_and_base(t):
    """odom_T_sensor (what the odometry yields) and inv(w_b0) w_b(t) (odom = the base at the first
    scan), with entrywise error bounds against exact arithmetic on the same W(0), W(t), E."""
    zero = np.zeros((4, 4))
    w_b0, w_bt = _world_T_base(0.0), _world_T_base(t)
    w_s0 = _mul((w_b0, zero), (E, zero))
    sensor = _mul(_inv(*w_s0), (w_bt, zero), (E, zero))
    return sensor, _mul(_inv(w_b0, zero), (w_bt, zero))


@pytest.mark.numerics
def test_base_pose_from_sensor_odometry():
    zero = np.zeros((4, 4))
    for t in (0.0, 0.5, 3.0, 7.5):
        (odom_T_sensor, e_sensor), (expected, e_expected) = _sensor_and_base(t)
        # base_pose = E S inverse_transform(E): equal to the expected pose in exact arithmetic
        _, e_base = _mul((E, zero), (odom_T_sensor, e_sensor), _rigid_inv(E, zero))
        atol = float((e_base + e_expected).max())
        np.testing.assert_allclose(frames.base_pose(odom_T_sensor, E), expected, rtol=0, atol=atol)
    # products with I (and its inverse): every term is x * 0 or x * 1, exact
    np.testing.assert_array_equal(frames.base_pose(odom_T_sensor, np.eye(4)), odom_T_sensor)


@pytest.mark.numerics
def test_base_twist_matches_finite_differences_of_base_poses():
    dt, t = 1e-4, 2.0
    zero = np.zeros((4, 4))
    sensor = [_sensor_and_base(x)[0] for x in (t, t + dt)]
    base = [_mul((E, zero), S, _rigid_inv(E, zero)) for S in sensor]
    lin, ang = frames.base_twist(twist_between(sensor[0][0], sensor[1][0], dt), E)
    lin_ref, ang_ref = twist_between(base[0][0], base[1][0], dt)
    np.testing.assert_allclose(lin, lin_ref, atol=1e-3)
    # equal in exact arithmetic (rotvec(R_E R R_E^T) = R_E rotvec(R)): the relative rotations' errors
    # (small angles: rotvec ~ (R - R^T) / 2) and scipy's rounding, / dt; R_E @ a 6-term reduction
    rel = [_mul(_rigid_inv(*a), b)[1][:3, :3].max() for a, b in (sensor, base)]
    rotvec_rtol = 4 * TRIG + gamma(20, F64)
    w = float(np.abs(ang_ref).max())
    atol = (sum(rel) + 2 * rotvec_rtol * w * dt) / dt + reduction_atol(F64, 6, 3 * w)
    np.testing.assert_allclose(ang, ang_ref, rtol=0, atol=atol)
    np.testing.assert_allclose(np.linalg.norm(lin), np.hypot(2.0, 0.1), atol=1e-3)  # base speed
    assert frames.base_twist(None, E) is None


def test_base_covariance_is_the_adjoint_change():
    c = np.diag([1e-2, 2e-2, 3e-2, 1e-3, 2e-3, 3e-3])
    np.testing.assert_array_equal(frames.base_covariance(c, E), change_frame(c, E))  # the same call
    assert frames.base_covariance(None, E) is None
    # Ad(I) = I: products with 0 and 1, exact
    np.testing.assert_array_equal(frames.base_covariance(c, np.eye(4)), c)


@pytest.mark.numerics
def test_extrinsic_parameter_forms_agree():
    rpy = [0.1, -0.2, 0.3]
    q = Rotation.from_euler("xyz", rpy).as_quat()  # x, y, z, w
    a = frames.extrinsic_matrix([1.0, 2.0, 3.0] + rpy)
    b = frames.extrinsic_matrix([1.0, 2.0, 3.0] + list(2.0 * q))  # normalised
    # both from the Euler quaternion (QUAT_ATOL off), b's normalised again; scipy's as_matrix has
    # quaternion_to_rotation's form (numerics.quaternion_rotation_atol)
    rot = quaternion_rotation_atol(F64, QUAT_ATOL)
    np.testing.assert_allclose(a, b, rtol=0, atol=2 * rot)
    np.testing.assert_array_equal(a[:3, 3], [1, 2, 3])  # copied
    # fixed axes (tf2's setRPY): R = Rz(yaw) Ry(pitch) Rx(roll)
    Rz, Ry, Rx = (Rotation.from_rotvec(np.eye(3)[i] * rpy[i]).as_matrix() for i in (2, 1, 0))
    # each from a one-axis quaternion (sin / cos of the half angle and the scale: 2 TRIG off)
    one = np.full((3, 3), quaternion_rotation_atol(F64, 2 * TRIG))
    _, err = _mul((Rz, one), (Ry, one), (Rx, one))
    np.testing.assert_allclose(a[:3, :3], Rz @ Ry @ Rx, rtol=0, atol=rot + float(err.max()))


@pytest.mark.parametrize(
    "values,words",
    [
        ([], ""),
        ([0.0] * 6, ""),
        (
            [0.0] * 7 + [1.0],
            "8 values given, expected 6 values (x, y, z, roll, pitch, yaw (m, rad)) "
            "or 7 values (x, y, z, qx, qy, qz, qw)",
        ),
        ([0.0, 0.0, 1.0, 0.0, 0.0, float("nan")], "non-finite"),
        ([0.0] * 7, "quaternion [0.0, 0.0, 0.0, 0.0] has zero length"),
    ],
)
def test_extrinsic_problems(values, words):
    reason = extrinsic_problem(values)
    assert (reason == "") == (words == "")
    assert words in reason
