"""dipr_ros.core.point_map: voxel barycentres of registered scans in bounded memory."""

from __future__ import annotations

import numpy as np
import pytest

from dipr_ros.core.errors import ConfigError
from dipr_ros.core.point_map import PointMap

from conftest import random_transform
from numerics import reduction_atol


def _brute(world: np.ndarray, voxel: float) -> dict:
    """voxel cell -> (sum, count) of the points in it."""
    out: dict = {}
    for p, c in zip(world, map(tuple, np.floor(world / voxel).astype(int))):
        s, n = out.get(c, (np.zeros(3), 0))
        out[c] = (s + p, n + 1)
    return out


def _scans(rng, k=3, n=400):
    return [(rng.uniform(-5, 5, (n, 3)), random_transform(rng)) for _ in range(k)]


def test_barycentres_of_every_point_in_each_voxel():
    rng = np.random.default_rng(0)
    scans = _scans(rng)
    m = PointMap(0.5, 10**6)
    for pts, T in scans:
        m.insert(pts, T)
    world = np.concatenate([pts @ T[:3, :3].T + T[:3, 3] for pts, T in scans])
    ref = _brute(world, 0.5)
    assert len(m) == len(ref) and m.scans == 3
    got = m.points()
    want = np.array([s / n for s, n in (ref[c] for c in sorted(ref))])  # sorted cells = key order
    # a mean of <= N points (|p| <= 20 m) summed in another order, and the division
    n_max = max(n for _, n in ref.values())
    np.testing.assert_allclose(got, want, rtol=0, atol=reduction_atol(np.float64, n_max + 1, 20.0))


def test_insertion_order_does_not_change_the_voxels():
    rng = np.random.default_rng(1)
    scans = _scans(rng)
    a, b = PointMap(0.3, 10**6), PointMap(0.3, 10**6)
    for pts, T in scans:
        a.insert(pts, T)
    for pts, T in scans[::-1]:
        b.insert(pts, T)
    np.testing.assert_array_equal(a._keys, b._keys)
    np.testing.assert_array_equal(a._counts, b._counts)
    np.testing.assert_allclose(a.points(), b.points(), rtol=0, atol=reduction_atol(np.float64, 1200, 20.0))


def test_bounded_memory_coarsens_and_keeps_every_point():
    rng = np.random.default_rng(2)
    m = PointMap(0.05, 500)
    scans = _scans(rng, k=4, n=1000)
    for pts, T in scans:
        m.insert(pts, T)
        assert len(m) <= 500
    assert m.voxel_size > 0.05 and m._counts.sum() == 4000
    world = np.concatenate([pts @ T[:3, :3].T + T[:3, 3] for pts, T in scans])
    # the voxels are those of the final size, each barycentre the mean of the points in it
    ref = _brute(world, m.voxel_size)
    assert len(m) == len(ref)
    np.testing.assert_array_equal(m._counts, [ref[c][1] for c in sorted(ref)])
    np.testing.assert_allclose(
        m._sums.sum(0),
        world.sum(0),
        rtol=0,
        atol=reduction_atol(np.float64, 4000, np.abs(world).sum(0).max()),
    )


def test_bad_parameters_and_far_points():
    with pytest.raises(ConfigError, match="map voxel size 0.0: expected > 0"):
        PointMap(0.0, 10)
    with pytest.raises(ConfigError, match="map max points 0: expected >= 1"):
        PointMap(0.1, 0)
    m = PointMap(0.1, 10)
    with pytest.raises(ValueError, match="beyond"):
        m.insert(np.array([[2e5, 0.0, 0.0]]), np.eye(4))
    assert len(m) == 0 and m.scans == 0
