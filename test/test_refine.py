"""dipr_ros.core.refine: point-to-plane ICP seeded by a perturbed transform."""

import numpy as np
import pytest

from dipr_ros.core.config import ICPConfig
from dipr_ros.core.geometry import is_rigid, relative_rotation_error, relative_translation_error
from dipr_ros.core.refine import _so3_exp, point_to_plane_icp

from conftest import perturbation, random_transform, structured_scene, transform_points
from numerics import gamma, reduction_atol, rodrigues_rotation_atol, rotation_angle_atol_deg

F64 = np.float64
ROD_ATOL = rodrigues_rotation_atol(F64)  # conftest's axis_angle_rotation and _so3_exp, entrywise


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


@pytest.mark.numerics
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_icp_recovers_from_perturbation(pair, seed):
    source, target, T_gt = pair
    T_init = T_gt @ perturbation(3.0, 0.3, seed=seed)
    # R_gt R_p: a product of two Rodrigues rotations
    rre_atol = rotation_angle_atol_deg(F64, 6 * ROD_ATOL + gamma(3, F64), 3.0)
    assert relative_rotation_error(T_init, T_gt) == pytest.approx(3.0, rel=0, abs=rre_atol)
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


@pytest.mark.numerics
def test_so3_exp():
    w = np.array([0.1, -0.2, 0.3])
    R = _so3_exp(w)
    theta = np.linalg.norm(w)
    # R rotates by theta about w: fixes the axis, det +1, trace 1 + 2 cos theta (R within ROD_ATOL
    # of the exact rotation, entrywise; then the tests' own 3-term products)
    axis_atol = ROD_ATOL * np.abs(w).sum() + gamma(3, F64) * np.linalg.norm(w)
    np.testing.assert_allclose(R @ w, w, rtol=0, atol=axis_atol)
    np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=6 * ROD_ATOL + gamma(3, F64))
    # the diagonal, its 3-term sum, and 1 + 2 cos(theta)'s own rounding (cos 4 ulp)
    assert np.trace(R) == pytest.approx(
        1 + 2 * np.cos(theta), rel=0, abs=3 * ROD_ATOL + reduction_atol(F64, 3, 3.0)
    )
    v = np.cross(w, [1.0, 0, 0])
    # (a x v) . (R v) / |v|^2 = sin(theta): R's entries, and <= 12 roundings (w / theta, the
    # cross product, R v, the dots, the division) of terms <= |v|^2
    np.testing.assert_allclose(
        np.cross(w / theta, v) @ (R @ v) / (v @ v),
        np.sin(theta),
        rtol=0,
        atol=np.sqrt(3) * ROD_ATOL + gamma(12, F64),
    )
    np.testing.assert_array_equal(_so3_exp(np.zeros(3)), np.eye(3))  # I + K with K = 0: exact
