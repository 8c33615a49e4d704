"""dipr_ros.core.pyramid: Deeper Sampling levels and their neighbour / sub- / up-sampling indices."""

import numpy as np
import pytest

from dipr_ros.core.config import PyramidConfig, load_config
from dipr_ros.core.ops import voxel_grid
from dipr_ros.core.pyramid import Pyramid

from conftest import structured_scene
from numerics import elementwise_rtol, reduction_atol

F64 = np.float64
# two evaluations (the tree's and np.linalg.norm's) of a 3-term Euclidean distance: differences,
# squares, sum, sqrt
DISTANCE_RTOL = elementwise_rtol(F64, 6)


@pytest.fixture(scope="module")
def pyr():
    cfg = PyramidConfig(
        voxel_size=0.25, num_levels=5, base_radius=2.5, neighbor_limits=[20, 24, 28, 30, 16], fine_level=2
    )
    return Pyramid(structured_scene(seed=2, n_points=15000), cfg)


def _dist(a, b):
    return np.linalg.norm(a[:, None] - b[None], axis=-1)


@pytest.mark.numerics
def test_levels_are_successive_grid_subsamplings(pyr):
    raw = structured_scene(seed=2, n_points=15000)
    cur = raw
    for l in range(pyr.num_levels):
        cur = voxel_grid(cur, 0.25 * 2**l)
        np.testing.assert_array_equal(pyr.points[l], cur)
    sizes = pyr.sizes()
    assert sizes == [len(p) for p in pyr.points]
    assert all(a > b for a, b in zip(sizes, sizes[1:])), sizes
    assert sizes[-1] >= 1


def test_voxel_sizes_double_and_radius(pyr):
    for l in range(pyr.num_levels):  # products with powers of two: exact
        assert pyr.voxel_size(l) == 0.25 * 2**l
        assert pyr.radius(l) == 2.5 * 0.25 * 2**l
    # one point per occupied voxel of its level
    for l in range(pyr.num_levels):
        keys = np.floor(pyr.points[l] / pyr.voxel_size(l)).astype(int)
        assert len(np.unique(keys, axis=0)) == len(keys)


def test_kitti_preset_pyramid_voxels():
    cfg = load_config("kitti").pyramid
    p = Pyramid(structured_scene(seed=0, n_points=5000), cfg)
    assert p.voxel_size(0) == cfg.voxel_size  # times 2^0: exact
    assert p.voxel_size(cfg.num_levels - 1) == cfg.voxel_size * 2 ** (cfg.num_levels - 1)
    assert len(p.points) == cfg.num_levels


@pytest.mark.numerics
@pytest.mark.parametrize("level", [0, 2, 4])
def test_neighbors_match_brute_force(pyr, level):
    pts = pyr.points[level]
    n, limit, r = len(pts), pyr.cfg.neighbor_limits[level], pyr.radius(level)
    idx = pyr.neighbors(level)
    assert idx.shape == (n, limit) and idx.dtype == np.int64
    assert idx.min() >= 0 and idx.max() <= n
    sub = np.arange(0, n, max(1, n // 300))  # brute force on a subset of the rows
    d = _dist(pts[sub], pts)
    padded = np.concatenate([pts, np.full((1, 3), np.nan)])
    for row, i, drow in zip(idx[sub], sub, d):
        inside = np.sort(drow[drow < r])[:limit]
        ok = row < n
        assert ok.sum() == len(inside) and ok[: len(inside)].all()
        got = np.linalg.norm(padded[row[ok]] - pts[i], axis=1)
        np.testing.assert_allclose(got, inside, rtol=DISTANCE_RTOL, atol=0)
        assert len(np.unique(row[ok])) == ok.sum()
    # the point itself is its own nearest neighbour
    assert (idx[:, 0] == np.arange(n)).all()


def test_neighbors_padding_convention(pyr):
    l = 3
    idx = pyr.neighbors(l)
    n = len(pyr.points[l])
    pad = idx == n
    assert pad.any(), "expected some rows with fewer neighbours than the limit"
    # padding is a suffix of each row
    assert (np.diff(pad.astype(np.int8), axis=1) >= 0).all()
    # truncation: some rows are full (limit reached) at the finest level
    assert (pyr.neighbors(0) < len(pyr.points[0])).all(axis=1).any()


@pytest.mark.numerics
@pytest.mark.parametrize("level", [0, 1, 3])
def test_subsampling_neighbours(pyr, level):
    fine, coarse = pyr.points[level], pyr.points[level + 1]
    limit, r = pyr.cfg.neighbor_limits[level], pyr.radius(level)
    idx = pyr.subsampling(level)
    assert idx.shape == (len(coarse), limit)
    n = len(fine)
    valid = idx < n
    padded = np.concatenate([fine, np.full((1, 3), np.nan)])
    d = np.linalg.norm(padded[idx] - coarse[:, None], axis=-1)
    assert (d[valid] < r).all()
    assert (valid[:, 0]).all()  # every coarse point has a fine point nearby (its own voxel)
    # nearest first, and the rows are the brute-force radius query (compared by distance:
    # a barycentre of two points is exactly equidistant from both)
    rows = np.arange(0, len(coarse), max(1, len(coarse) // 100))
    dd = _dist(coarse[rows], fine)
    for j, drow in zip(rows, dd):
        inside = np.sort(drow[drow < r])[:limit]
        got = d[j, valid[j]]
        assert len(got) == len(inside)
        np.testing.assert_allclose(got, inside, rtol=DISTANCE_RTOL, atol=0)
        assert len(np.unique(idx[j, valid[j]])) == len(got)


@pytest.mark.numerics
@pytest.mark.parametrize("level", [0, 2, 3])
def test_upsampling_is_nearest_coarser_point(pyr, level):
    fine, coarse = pyr.points[level], pyr.points[level + 1]
    up = pyr.upsampling(level)
    assert up.shape == (len(fine), 1) and up.dtype == np.int64
    rows = np.arange(0, len(fine), max(1, len(fine) // 500))
    d = _dist(fine[rows], coarse)
    # the tree's nearest is the brute-force minimum, or within its two evaluations of it (a near tie)
    np.testing.assert_allclose(d[np.arange(len(rows)), up[rows, 0]], d.min(1), rtol=DISTANCE_RTOL, atol=0)
    assert up.max() < len(coarse)


def test_index_arrays_cover_all_levels(pyr):
    assert len(pyr._neighbors) == pyr.num_levels
    assert len(pyr._subsampling) == pyr.num_levels - 1
    assert len(pyr._upsampling) == pyr.num_levels - 1
    assert pyr.tree(1) is pyr.tree(1)  # cached


@pytest.mark.numerics
def test_tiny_cloud_collapses_to_one_node():
    cfg = PyramidConfig(voxel_size=1.0, num_levels=4, base_radius=2.0, neighbor_limits=[4, 4, 4, 4])
    pts = np.random.default_rng(0).uniform(0, 0.9, size=(50, 3))
    p = Pyramid(pts, cfg)
    assert p.sizes() == [1, 1, 1, 1]
    # the voxel grid's sequential sum of 50 points against np.mean's pairwise one
    np.testing.assert_allclose(
        p.points[-1][0], pts.mean(0), rtol=0, atol=reduction_atol(F64, 50, np.abs(pts).max())
    )
    assert p.neighbors(3).tolist() == [[0, 1, 1, 1]]
    assert p.upsampling(0).tolist() == [[0]]
