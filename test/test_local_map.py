"""dipr_ros.core.local_map: a bounded keyframe map and a checked point-to-plane refinement."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dipr_ros.core.config import LocalMapConfig
from dipr_ros.core.geometry import (
    make_transform,
    relative_rotation_error,
    relative_translation_error,
    rotation_about_z,
)
from dipr_ros.core.local_map import LocalMap, voxel_keys
from dipr_ros.core.ops import estimate_normals, voxel_grid

from conftest import perturbation, structured_scene
from numerics import elementwise_rtol, gamma, jacobi_eigh3_atol

F64 = np.float64


@pytest.fixture(scope="module")
def scene():
    """A 40 m scene sampled twice (independent point positions), voxelised at 0.3 m."""
    a = voxel_grid(structured_scene(seed=2, n_points=40000, extent=40.0, sample_seed=1), 0.3)
    b = voxel_grid(structured_scene(seed=2, n_points=40000, extent=40.0, sample_seed=2), 0.3)
    return a, b


def _with_normals(points):
    normals, valid = estimate_normals(points, cKDTree(points), points, 1.0)
    return points[valid], normals[valid]


def _pose(x, yaw_deg=0.0):
    return make_transform(rotation_about_z(np.radians(yaw_deg)), [x, 0.5 * x, 0.0])


def test_voxel_keys_are_exact():
    pts = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [-0.1, 0.1, 0.1], [1e5, -1e5, 3.0]])
    k = voxel_keys(pts, 0.5)
    assert k[0] == k[1] and len(set(k.tolist())) == 3


@pytest.mark.numerics
def test_map_stays_bounded_over_a_long_drive(scene):
    cfg = LocalMapConfig(voxel_size=0.5, max_range=25.0, max_keyframes=8, max_points=6000)
    m = LocalMap(cfg)
    pts, normals = _with_normals(scene[0])
    # the map's squared-distance test and this norm: two evaluations of a 3-term distance
    reach = cfg.max_range * (1 + elementwise_rtol(F64, 6))
    # normals unit to the Jacobi solver's rounding, rotated by R (4 ulp entries: 6 x that from
    # orthonormal) in 3-term sums, then a 3-term norm
    unit_atol = jacobi_eigh3_atol(F64) + 6 * elementwise_rtol(F64, 4) + gamma(3, F64) + gamma(4, F64)
    sizes = []
    for k in range(60):  # the same scene again and again, 3 m further each time
        pose = _pose(3.0 * k, 2.0 * k)
        m.insert(pts, normals, pose)
        sizes.append(len(m))
        assert len(m) <= cfg.max_points
        assert (np.linalg.norm(m.points - pose[:3, 3], axis=1) <= reach).all()
        assert (m.keyframes - m.born < cfg.max_keyframes).all()
        assert len(np.unique(m.keys)) == len(m.keys)  # one point per voxel
        np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, rtol=0, atol=unit_atol)
    assert max(sizes) == cfg.max_points and min(sizes[10:]) > 1000


@pytest.mark.numerics
def test_refinement_recovers_a_perturbed_pose_and_is_deterministic(scene):
    cfg = LocalMapConfig(voxel_size=0.3, initial_threshold=1.0, min_overlap=0.3)
    maps = [LocalMap(cfg) for _ in range(2)]
    for m in maps:
        m.insert(*_with_normals(scene[0]), np.eye(4))
    truth = _pose(0.0)
    source = voxel_grid(scene[1], 0.6)  # another sampling, coarser
    initial = truth @ perturbation(1.0, 0.3, seed=1)
    a, b = (m.refine(source, initial) for m in maps)
    assert a.accepted, a.reason
    np.testing.assert_array_equal(a.transform, b.transform)
    assert relative_translation_error(a.transform, truth) < 0.03
    assert relative_rotation_error(a.transform, truth) < 0.1
    assert a.overlap > 0.9 and a.residual < 0.05 and 1 <= a.iterations <= m.cfg.max_iterations
    assert set(a.values()) >= {
        "refine_accepted",
        "refine_residual_m",
        "refine_overlap",
        "refine_iterations",
        "time.map_refine_s",
    }


def test_a_wrong_refinement_is_rejected(scene):
    """Corrections beyond the DIPR estimate's uncertainty, or without overlap, are not used."""
    m = LocalMap(LocalMapConfig(voxel_size=0.3, initial_threshold=2.0, max_correction=0.2, min_overlap=0.3))
    m.insert(*_with_normals(scene[0]), np.eye(4))
    source = voxel_grid(scene[1], 0.6)
    initial = perturbation(3.0, 0.8, seed=2)  # ICP would move it 0.8 m: more than allowed
    r = m.refine(source, initial)
    assert not r.accepted and "moved the estimate" in r.reason
    np.testing.assert_array_equal(r.transform, initial)
    far = make_transform(np.eye(3), [200.0, 0.0, 0.0])
    r = m.refine(source, far)
    assert not r.accepted and r.transform is far or np.array_equal(r.transform, far)
    assert "overlap" in r.reason
    assert not LocalMap(LocalMapConfig(min_overlap=0.3)).refine(source, np.eye(4)).accepted  # empty map


def test_threshold_adapts_to_the_corrections_seen(scene):
    m = LocalMap(LocalMapConfig(voxel_size=0.3, initial_threshold=1.0, min_threshold=0.05, min_overlap=0.3))
    m.insert(*_with_normals(scene[0]), np.eye(4))
    assert m.threshold() == 1.0
    source = voxel_grid(scene[1], 0.6)
    for seed in range(3):
        m.refine(source, perturbation(0.05, 0.02, seed=seed))
    assert 0.05 <= m.threshold() < 0.5  # 3 sigma of small corrections


def test_a_wide_search_captures_a_prediction_the_refinement_cannot(scene):
    """A pose 1.5 m off: beyond the refinement's allowed correction, within the search's distance;
    the search converges to it without feeding the adaptive threshold, and the refinement from
    there is accepted."""
    cfg = LocalMapConfig(voxel_size=0.3, initial_threshold=0.5, max_correction=0.3, min_overlap=0.3)
    m = LocalMap(cfg)
    m.insert(*_with_normals(scene[0]), np.eye(4))
    source = voxel_grid(scene[1], 0.6)
    initial = perturbation(2.0, 1.5, seed=3)
    assert not m.refine(source, initial).accepted
    assert m.threshold() == cfg.initial_threshold
    wide = m.search(source, initial, 3.0)
    assert wide.accepted and wide.converged, wide.reason
    assert m.threshold() == cfg.initial_threshold  # the search's correction is not a deviation
    fine = m.refine(source, wide.transform, record=False)
    assert fine.accepted, fine.reason
    assert m.threshold() == cfg.initial_threshold  # nor is the refinement of its result
    assert relative_translation_error(fine.transform, np.eye(4)) < 0.05
    assert relative_rotation_error(fine.transform, np.eye(4)) < 0.2
    assert fine.information.shape == (6, 6) and np.all(np.linalg.eigvalsh(fine.information) > 0)
    lost = m.search(source, perturbation(2.0, 1.5, seed=3), 0.05)  # nothing within reach
    assert not lost.accepted and np.array_equal(lost.transform, perturbation(2.0, 1.5, seed=3))
