"""dipr_ros.core.matchers.fpfh: FPFH descriptors (Rusu et al. 2009, PCL pair features)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dipr_ros.core.matchers import fpfh as fpfh_module
from dipr_ros.core.matchers.fpfh import DIM, NUM_BINS, _angle_bin, fpfh, nearest_first, neighbour_pairs
from dipr_ros.core.ops import estimate_normals, radius_neighbors, voxel_grid

from conftest import random_transform, sample_rectangle, sample_sphere, structured_scene, transform_points
from numerics import elementwise_rtol, gamma, jacobi_eigh3_atol, quaternion_rotation_atol, unit_roundoff

RADIUS = 2.0
MAX_NB = 48
F64 = np.float64
U32 = unit_roundoff(np.float32)


@pytest.fixture(scope="module")
def cloud():
    """Voxelised structured scene with normals oriented to a viewpoint above the scene."""
    pts = voxel_grid(structured_scene(seed=0, n_points=10000), 0.5)
    vp = np.array([0.0, 0.0, 10.0])
    normals, _ = estimate_normals(pts, cKDTree(pts), pts, 1.0, 32, vp)
    desc = fpfh(pts, normals, pts, normals, RADIUS, MAX_NB, queries_are_surface=True)
    return pts, normals, vp, desc


# ---------------------------------------------------------------------------------------------
# independent reference (float64, per pair, PCL's computePairFeatures)


def _pair(p1, n1, p2, n2):
    d = p2 - p1
    f4 = np.linalg.norm(d)
    d = d / f4
    a1, a2 = n1 @ d, n2 @ d
    if np.arccos(min(abs(a1), 1.0)) > np.arccos(min(abs(a2), 1.0)):
        n1, n2, d, f3 = n2, n1, -d, -a2
    else:
        f3 = a1
    v = np.cross(d, n1)
    v /= np.linalg.norm(v)
    w = np.cross(n1, v)
    f2 = v @ n2
    f1 = np.arctan2(w @ n2, n1 @ n2)
    return f1, f2, f3


def _bins(f1, f2, f3):
    b1 = min(int(np.floor(NUM_BINS * (f1 + np.pi) / (2 * np.pi))), NUM_BINS - 1)
    b2 = min(int(np.floor(NUM_BINS * (f2 + 1) * 0.5)), NUM_BINS - 1)
    b3 = min(int(np.floor(NUM_BINS * (f3 + 1) * 0.5)), NUM_BINS - 1)
    return max(b1, 0), max(b2, 0), max(b3, 0)


def _neighbours(surface, p, radius, limit):
    d = np.linalg.norm(surface - p, axis=1)
    inside = np.nonzero(d < radius)[0]
    inside = inside[np.argsort(d[inside], kind="stable")][:limit]
    keep = d[inside] > fpfh_module.MIN_PAIR_DISTANCE
    return inside[keep], d[inside][keep]


def _spfh_ref(p, n, surface, normals, radius, limit):
    idx, dist = _neighbours(surface, p, radius, limit)
    h = np.zeros(DIM)
    for j in idx:
        b1, b2, b3 = _bins(*_pair(p, n, surface[j], normals[j]))
        h[b1] += 1
        h[NUM_BINS + b2] += 1
        h[2 * NUM_BINS + b3] += 1
    return h * (100.0 / max(len(idx), 1)), idx, dist


def _fpfh_ref(q, nq, surface, normals, radius, limit):
    own, idx, dist = _spfh_ref(q, nq, surface, normals, radius, limit)
    agg = np.zeros(DIM)
    for j, dj in zip(idx, dist):
        s, _, _ = _spfh_ref(surface[j], normals[j], surface, normals, radius, limit)
        agg += s / dj
    out = (own + agg / max(len(idx), 1)).reshape(3, NUM_BINS)
    out *= 100.0 / out.sum(1, keepdims=True)
    return out.reshape(-1)


# ---------------------------------------------------------------------------------------------


@pytest.mark.numerics
def test_shape_and_three_histograms_of_100(cloud):
    pts, normals, _, d = cloud
    assert d.shape == (len(pts), 33) and d.dtype == np.float32
    assert (d >= 0).all()
    # the float64 normalisation (an 11-term sum, a division, a product), each entry cast to
    # float32 (u32 of it), and this float32 11-term sum
    atol = 100 * (gamma(13, F64) + U32 + gamma(10, np.float32))
    np.testing.assert_allclose(d.reshape(-1, 3, 11).sum(-1), 100.0, rtol=0, atol=atol)


@pytest.mark.numerics
def test_matches_independent_reference(cloud):
    pts, normals, _, _ = cloud
    rng = np.random.default_rng(0)
    q = rng.choice(len(pts), size=5, replace=False)
    d = fpfh(pts[q], normals[q], pts, normals, RADIUS, MAX_NB)
    ref = np.stack([_fpfh_ref(pts[i], normals[i], pts, normals, RADIUS, MAX_NB) for i in q])
    l1 = np.abs(d - ref).sum(1)
    # float32 vs float64 may flip a pair across a bin edge now and then; nothing more. Without a
    # flip a row's L1 is the float32 cast of entries summing to 300 (u32 each) and the two float64
    # evaluations' rounding (the neighbours' weighted sum and the normalisations: <= 4 MAX_NB
    # operations on each entry)
    no_flip = 300 * (U32 + 2 * gamma(4 * MAX_NB, F64))
    assert np.median(l1) <= no_flip, l1
    assert l1.max() < 5.0, l1


@pytest.mark.numerics
def test_plane_puts_all_mass_in_the_middle_bins():
    """Coplanar points with equal normals: f1 = f2 = f3 = 0 for every pair -> bin 5 of each."""
    rng = np.random.default_rng(1)
    pts = sample_rectangle(rng, (-3, -3, 0), (6, 0, 0), (0, 6, 0), 3000)
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    q = np.nonzero(np.linalg.norm(pts[:, :2], axis=1) < 1.0)[0][:20]
    d = fpfh(pts[q], normals[q], pts, normals, 1.0, 64)
    expected = np.zeros(33)
    expected[[5, 16, 27]] = 100.0
    # exact: z = 0 and n = e_z make f2 = f3 = 0 and atan2(0, 1) = 0 exactly; a one-bin histogram
    # normalises to 100 (1 +- 2 u64), which float32 rounds to 100
    np.testing.assert_array_equal(d, np.tile(expected, (len(q), 1)))


def _rotated_normal_atol(pts, T, radius, limit):
    """Per point, how far the PCA normal of the rotated cloud may be from the rotated normal (the
    same neighbours): each covariance C = sum x x^T (K centred neighbours) is off by 3 gamma(K + 3)
    tr(C) in Frobenius norm (its rounding; the centroid's error cancels to first order), the
    rotated one also by 12 K dp max|x| (transform_points' rounding and R's distance from a rotation,
    dp per coordinate); the Jacobi solver's backward error in each; Davis-Kahan over the gap of the
    two smallest eigenvalues; and the 3-term rotation of the normal (R within its bound)."""
    R_atol = quaternion_rotation_atol(F64)
    dp = gamma(4, F64) * (np.abs(pts).max() + np.abs(T[:3, 3]).max()) + 3 * R_atol * np.abs(pts).max()
    idx = radius_neighbors(cKDTree(pts), pts, radius, limit)
    out = np.empty(len(pts))
    for i, row in enumerate(idx):
        x = pts[row[row < len(pts)]]
        x = x - x.mean(0)
        w = np.linalg.eigvalsh(x.T @ x)
        k, tr = len(x), w.sum()
        E = 2 * 3 * gamma(k + 3, F64) * tr + 12 * k * dp * np.abs(x).max() + 2 * jacobi_eigh3_atol(F64) * tr
        out[i] = 2 * E / (w[1] - w[0])
    return out + gamma(3, F64) + 6 * R_atol


@pytest.mark.numerics
def test_rigid_invariance(cloud):
    pts, normals, vp, d = cloud
    rng = np.random.default_rng(2)
    T = random_transform(rng, max_translation=10.0)
    p2, vp2 = transform_points(pts, T), transform_points(vp[None], T)[0]
    n2, _ = estimate_normals(p2, cKDTree(p2), p2, 1.0, 32, vp2)
    assert np.array_equal(
        np.sort(radius_neighbors(cKDTree(p2), p2, 1.0, 32), 1),
        np.sort(radius_neighbors(cKDTree(pts), pts, 1.0, 32), 1),
    )
    atol = _rotated_normal_atol(pts, T, 1.0, 32)
    assert (np.abs(n2 - normals @ T[:3, :3].T) <= atol[:, None]).all()
    d2 = fpfh(p2, n2, p2, n2, RADIUS, MAX_NB, queries_are_surface=True)
    l1 = np.abs(d - d2).sum(1)
    other = np.abs(d - d[rng.permutation(len(d))]).sum(1)
    assert l1.mean() < 0.5, l1.mean()
    assert np.quantile(l1, 0.99) < 2.0
    assert other.mean() > 50 * max(l1.mean(), 1e-3)


def test_flipped_normals_change_the_descriptor(cloud):
    """The descriptor depends on normal orientation (so the invariance test can fail)."""
    pts, normals, _, d = cloud
    rng = np.random.default_rng(3)
    flip = np.where(rng.uniform(size=len(pts)) < 0.5, -1.0, 1.0)[:, None]
    d2 = fpfh(pts, normals * flip, pts, normals * flip, RADIUS, MAX_NB, queries_are_surface=True)
    assert np.abs(d - d2).sum(1).mean() > 20


@pytest.mark.numerics
def test_queries_are_surface_matches_general_path(cloud):
    """The same bits: each row's pairs (the same, nearest first, ties by index:
    test_neighbour_pairs_nearest_first_ties_by_index) go through the same compiled loops in the
    same order, whichever queries are computed with it."""
    pts, normals, _, _ = cloud
    part = pts[:, 0] < -4.0  # a smaller cloud of its own: one corner of the scene
    p, n = pts[part], normals[part]
    a = fpfh(p, n, p, n, RADIUS, MAX_NB, queries_are_surface=True)
    b = fpfh(p, n, p, n, RADIUS, MAX_NB, queries_are_surface=False)
    np.testing.assert_array_equal(a, b)
    # a given tree and a subset of the queries give the same rows
    sub = np.arange(0, len(p), 5)
    c = fpfh(p[sub], n[sub], p, n, RADIUS, MAX_NB, surface_tree=cKDTree(p))
    np.testing.assert_array_equal(a[sub], c)


@pytest.mark.numerics
def test_queries_off_the_surface_use_surface_neighbours(cloud):
    """A subset of queries gets exactly the rows of the full computation (the same pairs through
    the same loops)."""
    pts, normals, _, full = cloud
    sub = np.arange(0, len(pts), 7)
    part = fpfh(pts[sub], normals[sub], pts, normals, RADIUS, MAX_NB)
    np.testing.assert_array_equal(part, full[sub])


def _corner(rng, n, size=3.0):
    """Three orthogonal faces meeting at the origin; the query lies on the floor near the corner."""
    a = sample_rectangle(rng, (0, 0, 0), (size, 0, 0), (0, size, 0), n)
    b = sample_rectangle(rng, (0, 0, 0), (size, 0, 0), (0, 0, size), n)
    c = sample_rectangle(rng, (0, 0, 0), (0, size, 0), (0, 0, size), n)
    pts = np.concatenate([a, b, c])
    nrm = np.concatenate(
        [np.tile([0, 0, 1.0], (n, 1)), np.tile([0, 1.0, 0], (n, 1)), np.tile([1.0, 0, 0], (n, 1))]
    )
    return pts, nrm, np.array([0.3, 0.3, 0.0]), np.array([0, 0, 1.0])


def _plane(rng, n):
    pts = sample_rectangle(rng, (-3, -3, 0), (6, 0, 0), (0, 6, 0), n)
    return pts, np.tile([0, 0, 1.0], (n, 1)), np.zeros(3), np.array([0, 0, 1.0])


def _sphere(rng, n, r=1.0):
    pts = sample_sphere(rng, (0, 0, 0), r, n)
    return pts, pts / r, np.array([0.0, 0.0, r]), np.array([0, 0, 1.0])


def _desc_at(pts, nrm, q, nq, noise_rng):
    """FPFH at the query q (normal nq) over the noisy surface with its true normals."""
    pts = pts + noise_rng.normal(scale=0.005, size=pts.shape)
    return fpfh(q[None], nq[None], pts, nrm, 0.8, 128)[0]


def test_distinct_geometry_is_distinguishable():
    descs = {}
    # about 50 points / m^2, so that the whole 0.8 m support is used (no neighbour truncation)
    for kind, make, n in (("plane", _plane, 1800), ("corner", _corner, 450), ("sphere", _sphere, 630)):
        descs[kind] = [
            _desc_at(*make(np.random.default_rng(s), n), np.random.default_rng(100 + s)) for s in range(2)
        ]
    within = max(np.abs(v[0] - v[1]).sum() for v in descs.values())
    kinds = list(descs)
    between = min(
        np.abs(descs[a][i] - descs[b][j]).sum()
        for ai, a in enumerate(kinds)
        for b in kinds[ai + 1 :]
        for i in range(2)
        for j in range(2)
    )
    assert between > 3 * within, (between, within)
    assert between > 40.0


def test_isolated_query_gives_finite_descriptor():
    pts = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0.01]])
    nrm = np.tile([0, 0, 1.0], (4, 1))
    d = fpfh(np.array([[50.0, 50, 50]]), np.array([[0, 0, 1.0]]), pts, nrm, 0.5, 8)
    assert d.shape == (1, 33) and np.isfinite(d).all()


@pytest.mark.numerics
def test_blocks_of_queries_give_the_same_descriptors(cloud, monkeypatch):
    import dipr_ros.core.matchers.fpfh as mod

    pts, normals, _, desc = cloud
    monkeypatch.setattr(mod, "QUERY_CHUNK", 97)  # many blocks, the last one partial
    np.testing.assert_array_equal(
        fpfh(pts, normals, pts, normals, RADIUS, MAX_NB, queries_are_surface=True), desc
    )
    sub = np.arange(0, len(pts), 3)
    monkeypatch.setattr(mod, "QUERY_CHUNK", 1 << 15)
    whole = fpfh(pts[sub], normals[sub], pts, normals, RADIUS, MAX_NB)
    monkeypatch.setattr(mod, "QUERY_CHUNK", 50)
    np.testing.assert_array_equal(fpfh(pts[sub], normals[sub], pts, normals, RADIUS, MAX_NB), whole)


@pytest.mark.numerics
def test_angle_bin_equals_the_binned_atan2():
    """f1's bin by edge tests is the bin of atan2 (away from the edges, where rounding decides)."""
    # within this many bins of an edge the two may disagree: atan2 (4 ulp of <= pi), + pi and the
    # division (in bins: x 11 / 2 pi, and 2 roundings of <= 11), against the edge tests' sign of
    # C |y| - S x (two products and a difference, the edges' cos / sin rounded: <= gamma(6) rad)
    margin = (6 * unit_roundoff(F64) * np.pi + gamma(6, F64)) * NUM_BINS / (2 * np.pi)
    margin += elementwise_rtol(F64, 2) * NUM_BINS
    rng = np.random.default_rng(5)
    for y, x in rng.normal(size=(20000, 2)):
        f1 = np.arctan2(y, x)
        edge = (f1 + np.pi) / (2 * np.pi / NUM_BINS)
        if abs(edge - round(edge)) <= margin:
            continue
        assert _angle_bin(y, x) == min(int(edge), NUM_BINS - 1)
    assert _angle_bin(0.0, -1.0) == NUM_BINS - 1 and _angle_bin(-0.0, -1.0) == 0  # +-pi
    assert _angle_bin(0.0, 1.0) == NUM_BINS // 2


def test_neighbour_pairs_nearest_first_ties_by_index(monkeypatch):
    """Pairs grouped by query, nearest first, equal distances by surface index, capped; the same
    from the tree's own pairs, a separate query and the lexsort fallback."""
    grid = np.stack(np.meshgrid(*[np.arange(6.0)] * 3, indexing="ij"), -1).reshape(-1, 3)  # ties
    tree = cKDTree(grid)
    own = neighbour_pairs(tree, grid, 1.5, 10, queries_are_tree=True)
    other = neighbour_pairs(tree, grid, 1.5, 10)
    monkeypatch.setattr(fpfh_module, "_KEY_BITS", 30)  # no room for a packed key: lexsort
    fallback = neighbour_pairs(tree, grid, 1.5, 10)
    for rows, cols in (other, fallback):
        np.testing.assert_array_equal(rows, own[0])
        np.testing.assert_array_equal(cols, own[1])
    rows, cols = own
    for q in (0, 43, len(grid) - 1):
        d = np.linalg.norm(grid - grid[q], axis=1)
        inside = np.nonzero(d <= 1.5)[0]
        expect = inside[np.lexsort((inside, d[inside]))][:10]
        np.testing.assert_array_equal(cols[rows == q], expect)


def test_nearest_first_caps_each_query():
    rows = np.array([0, 0, 0, 1, 1], dtype=np.int64)
    cols = np.array([2, 1, 0, 0, 2], dtype=np.int64)
    queries = np.zeros((2, 3))
    surface = np.array([[3.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    r, c = nearest_first(rows, cols, queries, surface, 5.0, 2)
    np.testing.assert_array_equal(r, [0, 0, 1, 1])
    np.testing.assert_array_equal(c, [1, 2, 2, 0])
