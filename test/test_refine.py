"""dipr_ros.core.refine: point-to-plane ICP seeded by a perturbed transform."""

import numpy as np
import pytest

from dipr_ros.core.config import ICPConfig
from dipr_ros.core.geometry import is_rigid, relative_rotation_error, relative_translation_error
from dipr_ros.core.refine import _so3_exp, point_to_plane_icp

from conftest import perturbation, random_transform, structured_scene, transform_points


@pytest.fixture(scope="module")
def pair():
    """Two independent samplings of one scene; target = T_gt(source scene)."""
    rng = np.random.default_rng(0)
    T_gt = random_transform(rng, max_angle_deg=30.0, max_translation=5.0)
    source = structured_scene(seed=0, n_points=25000, sample_seed=1)
    # an independent sampling (different point positions and noise) of the same geometry
    other = structured_scene(seed=0, n_points=25000, sample_seed=2)
    target = transform_points(other, T_gt)
    return source, target, T_gt


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_icp_recovers_from_perturbation(pair, seed):
    source, target, T_gt = pair
    T_init = T_gt @ perturbation(3.0, 0.3, seed=seed)
    assert relative_rotation_error(T_init, T_gt) == pytest.approx(3.0, abs=1e-6)
    assert relative_translation_error(T_init, T_gt) > 0.1
    T = point_to_plane_icp(source, target, T_init, ICPConfig())
    assert is_rigid(T)
    assert relative_translation_error(T, T_gt) < 0.02, relative_translation_error(T, T_gt)
    assert relative_rotation_error(T, T_gt) < 0.2, relative_rotation_error(T, T_gt)


def test_icp_at_the_optimum_stays(pair):
    source, target, T_gt = pair
    T = point_to_plane_icp(source, target, T_gt, ICPConfig())
    assert relative_translation_error(T, T_gt) < 0.02
    assert relative_rotation_error(T, T_gt) < 0.2


def test_icp_returns_init_without_pairs(pair):
    source, target, _ = pair
    far = np.eye(4)
    far[:3, 3] = [500.0, 0, 0]
    T = point_to_plane_icp(source, target, far, ICPConfig())
    np.testing.assert_array_equal(T, far)


def test_icp_iteration_budget_matters(pair):
    """One Gauss-Newton step does not converge from 3 deg / 0.3 m; thirty do."""
    source, target, T_gt = pair
    T_init = T_gt @ perturbation(3.0, 0.3, seed=4)
    one = point_to_plane_icp(source, target, T_init, ICPConfig(max_iterations=1))
    many = point_to_plane_icp(source, target, T_init, ICPConfig(max_iterations=30))
    e1 = relative_translation_error(one, T_gt)
    en = relative_translation_error(many, T_gt)
    assert en < 0.02 and e1 > 2 * en


def test_so3_exp():
    w = np.array([0.1, -0.2, 0.3])
    R = _so3_exp(w)
    theta = np.linalg.norm(w)
    # R rotates by theta about w: fixes the axis, det +1, trace 1 + 2 cos theta
    np.testing.assert_allclose(R @ w, w, atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.trace(R) == pytest.approx(1 + 2 * np.cos(theta))
    v = np.cross(w, [1.0, 0, 0])
    np.testing.assert_allclose(np.cross(w / theta, v) @ (R @ v) / (v @ v), np.sin(theta), atol=1e-12)
    np.testing.assert_allclose(_so3_exp(np.zeros(3)), np.eye(3))
