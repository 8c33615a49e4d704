"""dipr_ros.core.deskew: motion compensation by a constant twist."""

import numpy as np

from dipr_ros.core.deskew import deskew
from dipr_ros.core.geometry import apply_transform, inverse_transform
from dipr_ros.core.motion import se3_exp

from conftest import structured_scene


def test_deskew_equals_the_exponential_per_point():
    rng = np.random.default_rng(0)
    pts, t = rng.uniform(-50, 50, (500, 3)), rng.uniform(-0.1, 0.1, 500)
    twist = np.array([10.0, 1.0, 0.2, 0.05, -0.1, 0.6])
    ref = np.stack([apply_transform(p[None], se3_exp(twist * ti))[0] for p, ti in zip(pts, t)])
    np.testing.assert_allclose(deskew(pts, t, twist), ref, atol=1e-10)
    np.testing.assert_allclose(deskew(pts, t, np.r_[twist[:3], 0, 0, 0]), pts + twist[:3] * t[:, None])
    np.testing.assert_array_equal(deskew(pts, np.zeros(500), twist), pts)


def test_a_skewed_sweep_is_undone():
    """A static scene swept by a sensor turning and driving: deskewed points match the scene."""
    scene = structured_scene(seed=1, n_points=5000)
    t = np.linspace(0.0, 0.1, len(scene))  # one sweep
    twist = np.array([8.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # 8 m/s forward, 0.5 rad/s yaw
    seen = np.stack(
        [apply_transform(p[None], inverse_transform(se3_exp(twist * ti)))[0] for p, ti in zip(scene, t)]
    )  # what the moving sensor measured
    assert np.abs(seen - scene).max() > 0.5
    np.testing.assert_allclose(deskew(seen, t, twist), scene, atol=1e-9)
