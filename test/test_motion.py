"""dipr_ros.core.motion: SE(3) exp / log and the constant-velocity prediction."""

import numpy as np
import pytest

from dipr_ros.core.geometry import is_rigid
from dipr_ros.core.motion import ConstantVelocity, se3_exp, se3_log

from conftest import random_transform
from numerics import first_order_atol, gamma, reduction_atol, unit_roundoff

F64 = np.float64
U64 = unit_roundoff(F64)


def _exp_atol(xi):
    """Entrywise bound (4, 4) of se3_exp(xi) against the exact exponential. R = I + a K + b K K:
    terms summing to <= 4, ~12 roundings (sin, cos 4 ulp each); t = V rho, V's entries <= 3 with
    ~13 roundings, and b = (1 - cos) / theta^2 off by 2 u / theta^2 times K (<= theta): 2 u / theta.
    Below theta = 1e-9 (R = I + K, V = I + K / 2) the dropped terms are <= theta^2."""
    xi = np.asarray(xi, F64)
    theta, rho = np.linalg.norm(xi[3:]), np.abs(xi[:3]).sum()
    v_coef = theta**2 if theta < 1e-9 else 2 * U64 / theta
    out = np.zeros((4, 4))
    out[:3, :3] = 4 * gamma(12, F64) + (theta**2 if theta < 1e-9 else 0.0)
    out[:3, 3] = (3 * gamma(13, F64) + v_coef) * rho
    return out


def _log_atol(T, T_atol):
    """Entrywise bound (6,) of se3_log(T) against the exact logarithm of the exact transform that
    T is within T_atol (4, 4) of: the error of T, and log's own rounding referred to T's entries
    (a perturbation of the same size), times |d log / d T| (the arccos and the 1 / theta^2
    coefficients make log ill-conditioned near 0 and pi); plus the rounding of its outputs."""
    theta = np.linalg.norm(se3_log(T)[3:])
    own = gamma(12, F64) * np.r_[np.full(3, 3.5 * np.abs(T[:3, 3]).sum()), np.full(3, theta)]
    return first_order_atol(se3_log, T, 2 * np.asarray(T_atol)) + own


def _product_atol(A, A_atol, B, B_atol):
    """Entrywise bound of fl(A @ B) (4 x 4) against the exact product of the exact matrices."""
    A, B = np.abs(A), np.abs(B)
    return A_atol @ B + A @ B_atol + reduction_atol(F64, 4, 1.0) / 2 * (A @ B)


@pytest.mark.numerics
def test_exp_log_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        xi = np.r_[rng.normal(scale=5.0, size=3), rng.normal(scale=0.7, size=3)]
        if np.linalg.norm(xi[3:]) > 3.0:  # the log's angle lies in [0, pi)
            continue
        T = se3_exp(xi)
        assert is_rigid(T)
        np.testing.assert_allclose(se3_log(T), xi, rtol=0, atol=_log_atol(T, _exp_atol(xi)).max())
    for T in (np.eye(4), random_transform(rng, max_angle_deg=1e-7)):  # the small-angle branch
        # log's small-angle branch (phi = skew / 2, V^-1 = I - K / 2) drops terms <= theta^2 (1 + |t|)
        # and rounds 3-term sums of <= 1 + 2 |t|; then exp (which may take its general branch:
        # _exp_atol's 2 u / theta)
        xi = se3_log(T)
        theta, t = np.linalg.norm(xi[3:]), np.abs(T[:3, 3]).sum()
        log_atol = theta**2 * (1 + t) + reduction_atol(F64, 3, 1 + 2 * t)
        atol = (_exp_atol(xi) + first_order_atol(se3_exp, xi, log_atol)).max()
        np.testing.assert_allclose(se3_exp(xi), T, rtol=0, atol=atol)


@pytest.mark.numerics
def test_exp_is_the_screw_motion():
    """A twist of pure yaw rate and forward speed traces a circle arc (not a straight line)."""
    T = se3_exp([np.pi, 0.0, 0.0, 0.0, 0.0, np.pi])  # half a turn while moving pi forward
    # fl(pi) is u pi from pi, which moves t by as much; then V rho (V's entries <= 3, ~13 roundings)
    np.testing.assert_allclose(
        T[:3, 3], [0.0, 2.0, 0.0], rtol=0, atol=U64 * np.pi + 3 * np.pi * gamma(13, F64)
    )


@pytest.mark.numerics
def test_constant_velocity_prediction():
    xi = np.array([1.0, 0.1, 0.0, 0.0, 0.0, 0.05])
    step = se3_exp(xi)
    model = ConstantVelocity()
    assert model.predict(1.0) is None
    model.update(0.0, np.eye(4))
    assert model.predict(1.0) is None  # one sample: no velocity
    model.update(0.1, step)
    # the prediction: step @ exp(c log(step)), c = (stamp - 0.1) / 0.1 within 3 u; both sides
    # against the exact powers of the exact exp(xi), which step is within _exp_atol(xi) of
    step_atol = _exp_atol(xi)
    log_atol = _log_atol(step, step_atol)

    def predicted(c):  # step @ exp(c log(step)) against exp(xi)^(1 + c)
        E_atol = first_order_atol(lambda z: se3_exp(c * z), xi, log_atol + 3 * U64 * np.abs(xi)) + _exp_atol(
            c * xi
        )
        return _product_atol(step, step_atol, se3_exp(c * xi), E_atol)

    powers = [step, step_atol]
    for _ in range(3):
        powers.append(step @ powers[-2])
        powers.append(_product_atol(powers[-3], powers[-2], step, step_atol))
    # powers: step^k and its bound at [2 k - 2], [2 k - 1]
    np.testing.assert_allclose(
        model.predict(0.2), step @ step, rtol=0, atol=(predicted(1.0) + powers[3]).max()
    )
    np.testing.assert_allclose(
        model.predict(0.4), step @ step @ step @ step, rtol=0, atol=(predicted(3.0) + powers[7]).max()
    )  # gaps
    np.testing.assert_allclose(
        model.predict(0.15), step @ se3_exp(se3_log(step) / 2), rtol=0, atol=2 * predicted(0.5).max()
    )
    assert model.predict(0.1) is None and model.predict(0.05) is None  # not after the last sample
    model.update(0.1, step)  # a repeated stamp: no usable velocity
    assert model.predict(0.2) is None
    model.reset()
    assert model.velocity() is None


@pytest.mark.parametrize("stamps", [(0.0, 1.0), (5.0, 5.5)])
def test_velocity_is_per_second(stamps):
    model = ConstantVelocity()
    model.update(stamps[0], np.eye(4))
    model.update(stamps[1], se3_exp([2.0, 0, 0, 0, 0, 0]))
    twist, last = model.velocity()
    # exact: a pure translation goes through exp and log unchanged (R = I, V = I), then one division
    np.testing.assert_array_equal(twist, [2.0 / (stamps[1] - stamps[0]), 0, 0, 0, 0, 0])
    assert last == stamps[1]
