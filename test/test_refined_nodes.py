"""dipr_ros.core.refined_nodes: weighted / adaptive DBSCAN, centroids, augmentation, refine_nodes."""

import numpy as np
import pytest

from dipr_ros.core.config import RefinedNodesConfig
from dipr_ros.core.ops import voxel_grid
from dipr_ros.core.refined_nodes import (
    adaptive_dbscan,
    augment,
    cluster_centroids,
    dedupe_matches,
    refine_nodes,
    score_weights,
    weighted_dbscan,
)

from conftest import structured_scene
from numerics import elementwise_rtol, reduction_atol, unit_roundoff

F64 = np.float64

# ---------------------------------------------------------------------------------------------
# a tiny brute-force DBSCAN for the weighted distance D[i, j] = ||p_i - p_j|| / w_i


def ref_dbscan(points, weights, eps, min_pts):
    """Brute-force DBSCAN (Ester et al.) on the asymmetric distance D[i, j] = ||p_i - p_j|| / w_i.

    N(i) = {j : D[i, j] <= eps} (i included); core: |N(i)| >= min_pts. Core points i, j are in
    one cluster when linked by a chain of core points each in the previous one's neighbourhood
    (either direction: the weighting makes the relation asymmetric; the chain is taken
    undirected so that the result does not depend on the point order). A non-core point b is a
    border point of every cluster with a core c such that b is in N(c) (c reaches b); it takes
    the cluster of the lowest-index such c. Everything else is noise (-1). Clusters are
    numbered by their lowest core index.
    """
    n = len(points)
    D = np.linalg.norm(points[:, None] - points[None], axis=-1) / weights[:, None]
    N = D <= eps
    core = N.sum(1) >= min_pts
    labels = np.full(n, -1)
    cur = 0
    for s in range(n):
        if not core[s] or labels[s] >= 0:
            continue
        stack, labels[s] = [s], cur
        while stack:
            i = stack.pop()
            for j in range(n):
                if core[j] and labels[j] < 0 and (N[i, j] or N[j, i]):
                    labels[j] = cur
                    stack.append(j)
        cur += 1
    for b in range(n):
        if core[b]:
            continue
        reaching = [c for c in range(n) if core[c] and N[c, b]]
        if reaching:
            labels[b] = labels[min(reaching)]
    return labels


def _blobs(seed, centers, n_per, spread, n_noise=0, box=10.0):
    rng = np.random.default_rng(seed)
    pts = [np.asarray(c) + rng.normal(scale=spread, size=(n_per, 3)) for c in centers]
    if n_noise:
        pts.append(rng.uniform(-box, box, size=(n_noise, 3)))
    return np.concatenate(pts)


def test_weighted_dbscan_equal_weights_matches_reference():
    pts = _blobs(0, [(0, 0, 0), (4, 0, 0), (0, 5, 1), (3, 3, 3)], 40, 0.35, n_noise=60)
    w = np.ones(len(pts))
    for eps, m in ((0.4, 4), (0.6, 5), (1.0, 8)):
        got = weighted_dbscan(pts, w, eps, m)
        exp = ref_dbscan(pts, w, eps, m)
        np.testing.assert_array_equal(got, exp)
    assert weighted_dbscan(pts, w, 0.6, 5).max() >= 3


def test_weighted_dbscan_constant_weight_scales_eps():
    """All w = 0.5 is the same as eps / 2 with unit weights."""
    pts = _blobs(1, [(0, 0, 0), (3, 0, 0)], 50, 0.3, n_noise=30)
    a = weighted_dbscan(pts, np.full(len(pts), 0.5), 1.0, 5)
    b = weighted_dbscan(pts, np.ones(len(pts)), 0.5, 5)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, ref_dbscan(pts, np.full(len(pts), 0.5), 1.0, 5))


def test_weighted_dbscan_core_points_match_reference_with_weights():
    """With weights in [0.5, 1] the core points and their clusters agree with the reference."""
    rng = np.random.default_rng(2)
    pts = _blobs(2, [(0, 0, 0), (4, 0, 0), (0, 4, 0)], 40, 0.4, n_noise=40)
    w = rng.uniform(0.5, 1.0, size=len(pts))
    got = weighted_dbscan(pts, w, 0.6, 5)
    exp = ref_dbscan(pts, w, 0.6, 5)
    D = np.linalg.norm(pts[:, None] - pts[None], axis=-1) / w[:, None]
    core = (D <= 0.6).sum(1) >= 5
    np.testing.assert_array_equal(got[core], exp[core])


def test_weighted_dbscan_border_points_with_weights_match_reference():
    rng = np.random.default_rng(2)
    pts = _blobs(2, [(0, 0, 0), (4, 0, 0), (0, 4, 0)], 40, 0.4, n_noise=40)
    w = rng.uniform(0.5, 1.0, size=len(pts))
    np.testing.assert_array_equal(weighted_dbscan(pts, w, 0.6, 5), ref_dbscan(pts, w, 0.6, 5))


def test_weighted_dbscan_border_rule_minimal():
    # five confident core points at x = 0, 0.01, ..., 0.04 (w = 1), eps = 1, minPts = 5
    core = np.c_[np.arange(5) * 0.01, np.zeros(5), np.zeros(5)]
    # b1 at 0.9 from the cores' end with w = 0.5: inside the cores' unit balls -> border point
    # of the cluster (D[c, b1] = 0.9 / 1 <= 1); its own ball (0.45) contains no core
    pts = np.vstack([core, [[0.04 + 0.9, 0, 0]]])
    w = np.r_[np.ones(5), 0.5]
    assert ref_dbscan(pts, w, 1.0, 5).tolist() == [0, 0, 0, 0, 0, 0]
    assert weighted_dbscan(pts, w, 1.0, 5).tolist() == [0, 0, 0, 0, 0, 0]


def test_weighted_dbscan_edge_cases():
    assert weighted_dbscan(np.zeros((0, 3)), np.zeros(0), 1.0, 3).shape == (0,)
    pts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    assert weighted_dbscan(pts, np.ones(2), 1.0, 2).tolist() == [-1, -1]
    assert weighted_dbscan(pts, np.ones(2), 1.0, 1).tolist() == [0, 1]  # minPts 1: all core


@pytest.mark.numerics
def test_score_weights():
    w = score_weights(np.array([0.2, 0.6, 1.0, 0.4]))
    # the map's 4 roundings; each input within u of its decimal moves it by 0.5 / (1.0 - 0.2) u
    atol = elementwise_rtol(F64, 4) + 3 * 0.5 / 0.8 * unit_roundoff(F64)
    np.testing.assert_allclose(w, [0.5, 0.75, 1.0, 0.625], rtol=0, atol=atol)
    np.testing.assert_array_equal(score_weights(np.full(4, 0.3)), np.ones(4))


# ---------------------------------------------------------------------------------------------
# adaptive DBSCAN


def _count(labels):
    return int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0


def _grid_blob(origin, spacing, n=4):
    g = np.arange(n) * spacing
    return np.asarray(origin) + np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def test_adaptive_dbscan_grows_while_clusters_increase():
    """Cubic grids of spacing s: interior points have 7 points within eps in [s, s*sqrt(2)).

    eps / minPts go 0.25/4, 0.275/5, 0.3025/6, 0.33275/7, 0.366/8: blob A (s = 0.2) is a
    cluster throughout, B (0.265) from step 1, C (0.29) from step 2, D (0.32) from step 3 ->
    counts 1, 2, 3, 4; at step 4 minPts 8 > 7 kills B, C and D -> 1: stop, keep step 3.
    """
    pts = np.concatenate(
        [
            _grid_blob((0, 0, 0), 0.2),
            _grid_blob((10, 0, 0), 0.265),
            _grid_blob((0, 10, 0), 0.29),
            _grid_blob((0, 0, 10), 0.32),
        ]
    )
    w = np.ones(len(pts))
    eps0, m0 = 0.25, 4
    counts = [_count(weighted_dbscan(pts, w, eps0 * 1.1**s, m0 + s)) for s in range(5)]
    assert counts == [1, 2, 3, 4, 1]
    labels, eps, min_pts = adaptive_dbscan(pts, w, eps0, m0, max_steps=10)
    assert eps == pytest.approx(eps0 * 1.1**3, rel=elementwise_rtol(F64, 3))  # x 1.1 thrice, or 1.1^3 once
    assert min_pts == m0 + 3
    assert _count(labels) == 4
    # each blob is one cluster (grid corners may be noise)
    blob = np.repeat(np.arange(4), 64)
    per_blob = [set(labels[(blob == b) & (labels >= 0)].tolist()) for b in range(4)]
    assert all(len(x) == 1 for x in per_blob) and len(set.union(*per_blob)) == 4
    np.testing.assert_array_equal(labels, weighted_dbscan(pts, w, eps, min_pts))
    # a step budget below the optimum stops early with the best seen so far
    labels2, eps2, m2 = adaptive_dbscan(pts, w, eps0, m0, max_steps=1)
    assert _count(labels2) == 2 and m2 == m0 + 1


def test_adaptive_dbscan_max_steps_and_no_clusters():
    pts = _blobs(4, [(0, 0, 0), (5, 0, 0)], 30, 0.2)
    w = np.ones(len(pts))
    labels, eps, m = adaptive_dbscan(pts, w, 0.5, 4, max_steps=0)
    assert eps == 0.5 and m == 4
    np.testing.assert_array_equal(labels, weighted_dbscan(pts, w, 0.5, 4))
    # nothing dense enough: all noise, the initial parameters
    labels, eps, m = adaptive_dbscan(pts, w, 1e-4, 3, max_steps=5)
    assert (labels == -1).all() and eps == 1e-4 and m == 3
    labels, eps, m = adaptive_dbscan(np.zeros((0, 3)), np.zeros(0), 0.5, 3, 5)
    assert labels.shape == (0,)


# ---------------------------------------------------------------------------------------------
# centroids, augmentation, dedupe


@pytest.mark.numerics
def test_cluster_centroids():
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(50, 3))
    labels = rng.integers(-1, 4, size=50)
    c = cluster_centroids(pts, labels)
    assert c.shape == (4, 3)
    for k in range(4):
        # bincount's sequential sums against np.mean's pairwise ones
        atol = reduction_atol(F64, int((labels == k).sum()), np.abs(pts).max())
        np.testing.assert_allclose(c[k], pts[labels == k].mean(0), rtol=0, atol=atol)
    # no cluster: the same np.mean call
    np.testing.assert_array_equal(cluster_centroids(pts, np.full(50, -1)), pts.mean(0, keepdims=True))


def _steps_atol(ratio):
    """Absolute error of log(ratio) / log(1.1), the ratio within 4 roundings: log's 4 ulp of
    |log ratio| and the ratio's error, over log(1.1) (itself within 4 ulp), and the division."""
    L = abs(np.log(ratio))
    return elementwise_rtol(F64, 4) * (1 + L) / np.log(1.1) + elementwise_rtol(F64, 6) * L / np.log(1.1)


@pytest.mark.numerics
def test_augment_nearest_to_centroids():
    fine = voxel_grid(structured_scene(seed=6, n_points=10000), 0.5)
    centroids = np.array([[2.0, 1.0, 0.5], [-4.0, -3.0, 1.0], [6.0, -6.0, 0.2]])
    idx, radius = augment(fine, centroids, 100, 0.25, 1.1)
    assert len(idx) == 100 and len(np.unique(idx)) == 100
    assert (np.diff(idx) > 0).all()  # sorted
    d = np.linalg.norm(fine[:, None] - centroids[None], axis=-1).min(1)
    expect = np.argsort(d)[:100]
    np.testing.assert_array_equal(idx, np.sort(expect))
    reach = np.sort(d)[99]
    # the radius reached is the first 0.25 * 1.1^s that covers them: up to the step count's
    # rounding (a ceil of log(reach / 0.25) / log(1.1)), radius's power and product, and the two
    # evaluations of the distance (the tree's and np.linalg.norm's)
    rel = np.log(1.1) * _steps_atol(reach / 0.25) + elementwise_rtol(F64, 4) + elementwise_rtol(F64, 6)
    assert radius >= reach * (1 - rel)
    assert radius / 1.1 < reach * (1 + rel)
    s = np.log(radius / 0.25) / np.log(1.1)
    assert abs(s - round(s)) <= _steps_atol(radius / 0.25)


def test_augment_small_requests():
    fine = np.array([[0.0, 0, 0], [0.1, 0, 0], [5.0, 0, 0]])
    idx, radius = augment(fine, np.zeros((1, 3)), 2, 0.25, 1.1)
    assert idx.tolist() == [0, 1] and radius == 0.25  # already inside the initial radius
    idx, _ = augment(fine, np.zeros((1, 3)), 10, 0.25, 1.1)
    assert idx.tolist() == [0, 1, 2]  # capped at the number of fine points


def test_dedupe_keeps_highest_score():
    rng = np.random.default_rng(7)
    base = rng.normal(size=(20, 3))
    picks = rng.integers(0, 20, size=60)
    pts = base[picks]
    scores = rng.uniform(size=60)
    up, us = dedupe_matches(pts, scores)
    best = {}
    for p, s in zip(map(tuple, pts), scores):
        best[p] = max(best.get(p, -1), s)
    assert len(up) == len(best) == len(np.unique(picks))
    for p, s in zip(map(tuple, up), us):
        assert best[p] == s
    # kept in original order of the chosen rows
    order = [int(np.nonzero((pts == p).all(1) & (scores == s))[0][0]) for p, s in zip(up, us)]
    assert order == sorted(order)
    e, es = dedupe_matches(np.zeros((0, 3)), np.zeros(0))
    assert len(e) == len(es) == 0


# ---------------------------------------------------------------------------------------------
# refine_nodes


@pytest.fixture(scope="module")
def fine():
    return voxel_grid(structured_scene(seed=8, n_points=15000), 0.5)


def _matched(fine, seed=9):
    """Matched points: two dense clusters of fine points (duplicated) + scattered noise."""
    rng = np.random.default_rng(seed)
    out = []
    for c in ((3.0, 3.0, 0.0), (-5.0, 2.0, 0.0)):
        d = np.linalg.norm(fine - c, axis=1)
        near = np.nonzero(d < 2.0)[0]
        out.append(fine[rng.choice(near, size=40)])
    out.append(fine[rng.choice(len(fine), size=10, replace=False)])
    pts = np.concatenate(out)
    scores = np.r_[rng.uniform(0.5, 1.0, 80), rng.uniform(0.0, 0.3, 10)]
    return pts, scores


def test_refine_nodes_dbscan(fine):
    pts, scores = _matched(fine)
    cfg = RefinedNodesConfig(method="dbscan", eps=[1.0], min_pts=3, max_nodes=256)
    rn = refine_nodes(pts, scores, fine, 60, 1, cfg, np.random.default_rng(0))
    assert len(rn.indices) == 60 and len(np.unique(rn.indices)) == 60
    assert rn.num_clusters >= 2 and rn.centroids.shape == (rn.num_clusters, 3)
    # two clusters near the planted centres
    for c in ((3.0, 3.0, 0.0), (-5.0, 2.0, 0.0)):
        assert np.linalg.norm(rn.centroids - c, axis=1).min() < 1.5
    # the chosen nodes are the fine points nearest to the centroids
    d = np.linalg.norm(fine[:, None] - rn.centroids[None], axis=-1).min(1)
    np.testing.assert_array_equal(rn.indices, np.sort(np.argsort(d)[:60]))
    # what the adaptive DBSCAN found is reported
    up, us = dedupe_matches(pts, scores)
    labels, eps, m = adaptive_dbscan(up, score_weights(us), 1.0, 3, cfg.max_adapt_steps)
    assert (rn.eps, rn.min_pts) == (eps, m)
    # the same calls on the same arrays
    np.testing.assert_array_equal(rn.centroids, cluster_centroids(up, labels))


def test_refine_nodes_average(fine):
    pts, scores = _matched(fine)
    cfg = RefinedNodesConfig(method="average", eps=[1.0])
    rn = refine_nodes(pts, scores, fine, 50, 1, cfg, np.random.default_rng(0))
    up, _ = dedupe_matches(pts, scores)
    # duplicates removed; the same np.mean call
    np.testing.assert_array_equal(rn.centroids, up.mean(0, keepdims=True))
    assert rn.num_clusters == 0 and len(rn.indices) == 50
    d = np.linalg.norm(fine - rn.centroids[0], axis=1)
    np.testing.assert_array_equal(rn.indices, np.sort(np.argsort(d)[:50]))


def test_refine_nodes_random(fine):
    pts, scores = _matched(fine)
    cfg = RefinedNodesConfig(method="random", eps=[1.0])
    a = refine_nodes(pts, scores, fine, 70, 1, cfg, np.random.default_rng(5))
    b = refine_nodes(pts, scores, fine, 70, 1, cfg, np.random.default_rng(5))
    c = refine_nodes(pts, scores, fine, 70, 1, cfg, np.random.default_rng(6))
    assert len(a.indices) == 70 and len(np.unique(a.indices)) == 70
    assert (np.diff(a.indices) > 0).all() and a.indices.max() < len(fine)
    np.testing.assert_array_equal(a.indices, b.indices)
    assert not np.array_equal(a.indices, c.indices)


def test_refine_nodes_caps_and_iteration_eps(fine):
    pts, scores = _matched(fine)
    cfg = RefinedNodesConfig(method="dbscan", eps=[0.01, 1.0], min_pts=3, max_nodes=20)
    rn = refine_nodes(pts, scores, fine, 500, 2, cfg, np.random.default_rng(0))
    assert len(rn.indices) == 20  # max_nodes
    assert rn.eps >= 1.0  # the iteration-2 eps was used
    rn1 = refine_nodes(pts, scores, fine, 500, 1, cfg, np.random.default_rng(0))
    assert rn1.num_clusters == 0  # eps 0.01: nothing dense, fall back to the mean
    up, _ = dedupe_matches(pts, scores)
    np.testing.assert_array_equal(rn1.centroids, up.mean(0, keepdims=True))  # the same np.mean
    small = refine_nodes(pts, scores, fine[:7], 500, 2, cfg, np.random.default_rng(0))
    assert sorted(small.indices.tolist()) == list(range(7))


def test_refine_nodes_without_matches(fine):
    cfg = RefinedNodesConfig(method="dbscan", eps=[1.0])
    rn = refine_nodes(np.zeros((0, 3)), np.zeros(0), fine, 30, 1, cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(rn.centroids, fine.mean(0, keepdims=True))  # the same np.mean
    assert len(rn.indices) == 30 and rn.num_clusters == 0
