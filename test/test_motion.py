"""dipr_ros.core.motion: SE(3) exp / log and the constant-velocity prediction."""

import numpy as np
import pytest

from dipr_ros.core.geometry import is_rigid
from dipr_ros.core.motion import ConstantVelocity, se3_exp, se3_log

from conftest import random_transform


def test_exp_log_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        xi = np.r_[rng.normal(scale=5.0, size=3), rng.normal(scale=0.7, size=3)]
        if np.linalg.norm(xi[3:]) > 3.0:  # the log's angle lies in [0, pi)
            continue
        T = se3_exp(xi)
        assert is_rigid(T)
        np.testing.assert_allclose(se3_log(T), xi, atol=1e-8)
    for T in (np.eye(4), random_transform(rng, max_angle_deg=1e-7)):  # the small-angle branch
        np.testing.assert_allclose(se3_exp(se3_log(T)), T, atol=1e-12)


def test_exp_is_the_screw_motion():
    """A twist of pure yaw rate and forward speed traces a circle arc (not a straight line)."""
    T = se3_exp([np.pi, 0.0, 0.0, 0.0, 0.0, np.pi])  # half a turn while moving pi forward
    np.testing.assert_allclose(T[:3, 3], [0.0, 2.0, 0.0], atol=1e-12)


def test_constant_velocity_prediction():
    step = se3_exp([1.0, 0.1, 0.0, 0.0, 0.0, 0.05])
    model = ConstantVelocity()
    assert model.predict(1.0) is None
    model.update(0.0, np.eye(4))
    assert model.predict(1.0) is None  # one sample: no velocity
    model.update(0.1, step)
    np.testing.assert_allclose(model.predict(0.2), step @ step, atol=1e-12)
    np.testing.assert_allclose(model.predict(0.4), step @ step @ step @ step, atol=1e-12)  # gaps
    np.testing.assert_allclose(model.predict(0.15), step @ se3_exp(se3_log(step) / 2), atol=1e-12)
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
    np.testing.assert_allclose(twist, [2.0 / (stamps[1] - stamps[0]), 0, 0, 0, 0, 0])
    assert last == stamps[1]
