"""dipr_ros.core.deskew: motion compensation by a constant twist."""

import numpy as np
import pytest

from dipr_ros.core.deskew import deskew
from dipr_ros.core.geometry import apply_transform, inverse_transform
from dipr_ros.core.motion import se3_exp

from conftest import structured_scene
from numerics import gamma, reduction_atol, unit_roundoff

F64 = np.float64


def _exp_apply_atol(pts, t, twist):
    """Largest coordinate error of one evaluation of exp(twist t) p (se3_exp then apply_transform,
    or deskew's closed form): the rotation's entries (~12 roundings of terms <= 4, times |p|_1),
    the translation's (1 - cos) / theta coefficient cancelling to 2 u / theta (times |v t|_1; V's
    entries <= 3 with ~13 roundings), the small-angle branch's dropped theta^2 terms, and the
    final sums gamma(4) (|p| + |v t|)."""
    theta = np.linalg.norm(twist[3:]) * np.abs(t)
    move = np.abs(twist[:3]).sum() * np.abs(t)
    p1 = np.abs(pts).sum(axis=1)
    cancel = np.where(theta > 0, 2 * unit_roundoff(F64) / np.where(theta > 0, theta, 1.0), 0.0)
    small = np.where(theta < 1e-9, theta**2, 0.0)  # se3_exp's branch below 1e-9: R = I + K, V = I + K / 2
    rotation = (4 * gamma(12, F64) + small) * p1
    return (rotation + (3 * gamma(13, F64) + cancel + small) * move + gamma(4, F64) * (p1 + move)).max()


@pytest.mark.numerics
def test_deskew_equals_the_exponential_per_point():
    rng = np.random.default_rng(0)
    pts, t = rng.uniform(-50, 50, (500, 3)), rng.uniform(-0.1, 0.1, 500)
    twist = np.array([10.0, 1.0, 0.2, 0.05, -0.1, 0.6])
    ref = np.stack([apply_transform(p[None], se3_exp(twist * ti))[0] for p, ti in zip(pts, t)])
    # two evaluations of the same exp(twist t) p
    np.testing.assert_allclose(deskew(pts, t, twist), ref, rtol=0, atol=2 * _exp_apply_atol(pts, t, twist))
    # no rotation: the same elementwise product and sum as deskew's (correctly rounded, exact)
    np.testing.assert_array_equal(deskew(pts, t, np.r_[twist[:3], 0, 0, 0]), pts + twist[:3] * t[:, None])
    np.testing.assert_array_equal(deskew(pts, np.zeros(500), twist), pts)


@pytest.mark.numerics
def test_a_skewed_sweep_is_undone():
    """A static scene swept by a sensor turning and driving: deskewed points match the scene."""
    scene = structured_scene(seed=1, n_points=5000)
    t = np.linspace(0.0, 0.1, len(scene))  # one sweep
    twist = np.array([8.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # 8 m/s forward, 0.5 rad/s yaw
    seen = np.stack(
        [apply_transform(p[None], inverse_transform(se3_exp(twist * ti)))[0] for p, ti in zip(scene, t)]
    )  # what the moving sensor measured
    assert np.abs(seen - scene).max() > 0.5
    # there (se3_exp, inverted: R^T is the inverse to 6 times its entries' error; -R^T t and the
    # application round 3- and 4-term sums) and back (deskew)
    p1, move = np.abs(scene).sum(axis=1).max(), np.abs(twist[:3]).sum() * t.max()
    inverse = 24 * gamma(12, F64) * p1 + reduction_atol(F64, 4, p1 + 2 * move)
    np.testing.assert_allclose(
        deskew(seen, t, twist), scene, rtol=0, atol=2 * _exp_apply_atol(scene, t, twist) + inverse
    )
