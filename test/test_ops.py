"""dipr_ros.core.ops: voxel grid, padded radius / k-NN neighbours, normals, input checks."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dipr_ros.core import ops
from dipr_ros.core.errors import InputError
from dipr_ros.core.ops import (
    as_points,
    estimate_normals,
    finite_points,
    jacobi_eigh3,
    knn,
    radius_neighbors,
    validate_points,
    voxel_grid,
)

from conftest import sample_rectangle, sample_sphere, structured_scene
from numerics import eigenvector_atol, elementwise_rtol, gamma, jacobi_eigh3_atol, reduction_atol

F64 = np.float64
JACOBI_ROUNDING = jacobi_eigh3_atol(F64)
# jacobi_eigh3 stops at off <= 1e-32 ||m||_F^2: off-diagonal entries of Frobenius norm <= sqrt(2e-32) ||m||_F
JACOBI_OFF = np.sqrt(2 * 1e-32)

# ---------------------------------------------------------------------------------------------
# voxel grid


def _brute_voxel_means(points, voxel):
    """dict: integer voxel coordinate tuple -> mean of its points (pure Python grouping)."""
    groups = {}
    for p in points:
        key = tuple(int(np.floor(c / voxel)) for c in p)
        groups.setdefault(key, []).append(p)
    return {k: np.mean(v, axis=0) for k, v in groups.items()}


def _voxel_mean_atol(points, voxel):
    """Two evaluations (summation orders) of the mean of each voxel's points: the largest count
    of terms and |p| (the mean's division is one more rounding: terms + 1)."""
    _, counts = np.unique(np.floor(points / voxel).astype(np.int64), axis=0, return_counts=True)
    return reduction_atol(F64, counts.max(), np.abs(points).max())


@pytest.mark.numerics
def test_voxel_grid_equals_brute_force_means():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3.0, 2.0, size=(3000, 3))  # negative coordinates on purpose
    voxel = 0.7
    out = voxel_grid(pts, voxel)
    ref = _brute_voxel_means(pts, voxel)
    assert out.shape == (len(ref), 3)
    assert out.dtype == np.float64
    # output order = sorted voxel keys (lexicographic in x, y, z)
    keys = sorted(ref)
    np.testing.assert_allclose(
        out, np.array([ref[k] for k in keys]), rtol=0, atol=_voxel_mean_atol(pts, voxel)
    )


def test_voxel_grid_each_output_inside_its_voxel_and_counts():
    pts = structured_scene(seed=3, n_points=8000)
    voxel = 0.5
    out = voxel_grid(pts, voxel)
    occupied = {tuple(k) for k in np.floor(pts / voxel).astype(int)}
    out_keys = [tuple(k) for k in np.floor(out / voxel).astype(int)]
    # a barycentre lies in the (convex) voxel of its points
    assert set(out_keys) == occupied and len(out_keys) == len(occupied)


@pytest.mark.numerics
def test_voxel_grid_deterministic_and_order_independent():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(2000, 3)) * 4
    a = voxel_grid(pts, 0.6)
    b = voxel_grid(pts.copy(), 0.6)
    c = voxel_grid(pts[rng.permutation(len(pts))], 0.6)
    assert np.array_equal(a, b)
    np.testing.assert_allclose(a, c, rtol=0, atol=_voxel_mean_atol(pts, 0.6))  # another order of the sums


@pytest.mark.numerics
def test_voxel_grid_single_voxel_and_empty():
    pts = np.array([[0.1, 0.1, 0.1], [0.2, 0.3, 0.4], [0.9, 0.5, 0.0]])
    np.testing.assert_allclose(
        voxel_grid(pts, 1.0), pts.mean(0, keepdims=True), rtol=0, atol=_voxel_mean_atol(pts, 1.0)
    )
    assert voxel_grid(np.zeros((0, 3)), 0.5).shape == (0, 3)
    with pytest.raises(ValueError):
        voxel_grid(pts, 0.0)


@pytest.mark.numerics
def test_voxel_grid_large_offset():
    """Far-away coordinates (UTM-like) keep exact per-voxel means."""
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 10, size=(1500, 3)) + np.array([4.5e5, 5.4e6, 120.0])
    out = voxel_grid(pts, 1.0)
    ref = _brute_voxel_means(pts, 1.0)
    np.testing.assert_allclose(
        out, np.array([ref[k] for k in sorted(ref)]), rtol=0, atol=_voxel_mean_atol(pts, 1.0)
    )


@pytest.mark.numerics
def test_voxel_grid_packed_sort_and_argsort_agree(monkeypatch):
    """The packed-key sort (the fast path) and the stable argsort give the same bits, and both
    sum each voxel's points in input order (equal to a sequential scatter-add)."""
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(5000, 3)) * 7
    fast = voxel_grid(pts, 0.5)
    monkeypatch.setattr(ops, "_INDEX_BITS", 4)  # 5000 points no longer fit: the argsort path
    np.testing.assert_array_equal(voxel_grid(pts, 0.5), fast)
    keys = {tuple(np.floor(p / 0.5).astype(int)) for p in pts}
    sums = {k: [np.zeros(3), 0] for k in keys}
    for p in pts:  # sequential float64 sums in input order
        entry = sums[tuple(np.floor(p / 0.5).astype(int))]
        entry[0] += p
        entry[1] += 1
    ref = np.array([sums[k][0] / sums[k][1] for k in sorted(keys)])
    np.testing.assert_array_equal(fast, ref)


# ---------------------------------------------------------------------------------------------
# radius neighbours / knn


def _brute_radius(support, queries, radius, limit):
    n = len(support)
    d = np.linalg.norm(queries[:, None] - support[None], axis=-1)
    out = np.full((len(queries), limit), n, dtype=np.int64)
    for i, row in enumerate(d):
        inside = np.nonzero(row < radius)[0]
        inside = inside[np.argsort(row[inside], kind="stable")][:limit]
        out[i, : len(inside)] = inside
    return out


def test_radius_neighbors_matches_brute_force():
    rng = np.random.default_rng(3)
    support = rng.uniform(0, 5, size=(800, 3))
    queries = rng.uniform(-0.5, 5.5, size=(200, 3))
    idx = radius_neighbors(cKDTree(support), queries, 0.9, 12)
    assert idx.shape == (200, 12) and idx.dtype == np.int64
    assert np.array_equal(idx, _brute_radius(support, queries, 0.9, 12))
    # the property-level checks too: padding = N, nearest first, inside the radius
    n = len(support)
    pad = idx == n
    d = np.where(
        pad, np.inf, np.linalg.norm(np.concatenate([support, [[0, 0, 0]]])[idx] - queries[:, None], axis=-1)
    )
    assert (d[~pad] < 0.9).all()
    assert ((d[:, 1:] >= d[:, :-1]) | pad[:, 1:]).all()
    # padding only at the end of each row
    assert (np.diff(pad.astype(int), axis=1) >= 0).all()
    assert pad.any() and (~pad).any()


def test_radius_neighbors_limit_larger_than_support():
    support = np.array([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]])
    idx = radius_neighbors(cKDTree(support), np.array([[0.2, 0, 0]]), 2.0, 6)
    assert idx.tolist() == [[0, 1, 3, 3, 3, 3]]
    idx1 = radius_neighbors(cKDTree(support), np.array([[2.9, 0, 0], [10, 0, 0]]), 2.0, 1)
    assert idx1.tolist() == [[2], [3]]


def test_radius_neighbors_empty_inputs():
    tree = cKDTree(np.zeros((0, 3)))
    assert radius_neighbors(tree, np.zeros((4, 3)), 1.0, 3).tolist() == [[0, 0, 0]] * 4
    tree = cKDTree(np.ones((5, 3)))
    assert radius_neighbors(tree, np.zeros((0, 3)), 1.0, 3).shape == (0, 3)
    with pytest.raises(ValueError):
        radius_neighbors(tree, np.zeros((1, 3)), 1.0, 0)


@pytest.mark.numerics
def test_knn_matches_brute_force():
    rng = np.random.default_rng(4)
    support = rng.normal(size=(500, 3))
    queries = rng.normal(size=(60, 3))
    dist, idx = knn(cKDTree(support), queries, 5)
    d = np.linalg.norm(queries[:, None] - support[None], axis=-1)
    ref_idx = np.argsort(d, axis=1)[:, :5]
    assert np.array_equal(idx, ref_idx)
    # two evaluations of a 3-term Euclidean distance: differences, squares, sum, sqrt
    np.testing.assert_allclose(dist, np.take_along_axis(d, ref_idx, 1), rtol=elementwise_rtol(F64, 6), atol=0)
    d1, i1 = knn(cKDTree(support), queries, 1)
    assert d1.shape == (60, 1) and np.array_equal(i1[:, 0], ref_idx[:, 0])


def test_knn_k_larger_than_support():
    support = np.eye(3)
    dist, idx = knn(cKDTree(support), np.zeros((2, 3)), 10)
    assert idx.shape == (2, 3)
    np.testing.assert_array_equal(dist, 1.0)  # sqrt(1 + 0 + 0): exact


# ---------------------------------------------------------------------------------------------
# normals


@pytest.mark.numerics
def test_normals_on_tilted_plane_oriented_to_viewpoint():
    rng = np.random.default_rng(5)
    n_true = np.array([1.0, -2.0, 3.0]) / np.linalg.norm([1.0, -2.0, 3.0])
    u = np.cross(n_true, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n_true, u)
    origin = np.array([2.0, 1.0, -1.0])
    pts = sample_rectangle(rng, origin - 2 * u - 2 * v, 4 * u, 4 * v, 4000)
    pts += rng.normal(scale=0.002, size=pts.shape)
    q = pts[:200]
    for viewpoint, sign in ((origin + 5 * n_true, 1.0), (origin - 5 * n_true, -1.0)):
        normals, valid = estimate_normals(pts, cKDTree(pts), q, 0.3, 32, viewpoint)
        assert valid.all()
        # unit to the Jacobi rotations' rounding, then a 3-term norm
        np.testing.assert_allclose(
            np.linalg.norm(normals, axis=1), 1.0, rtol=0, atol=JACOBI_ROUNDING + gamma(4, F64)
        )
        cos = normals @ (sign * n_true)
        assert cos.min() > 0.995, cos.min()


def test_normals_on_sphere_are_radial():
    rng = np.random.default_rng(6)
    c, r = np.array([0.5, -1.0, 2.0]), 2.0
    pts = sample_sphere(rng, c, r, 20000)
    q = pts[:300]
    # viewpoint at the centre: normals point inwards
    normals, valid = estimate_normals(pts, cKDTree(pts), q, 0.3, 64, viewpoint=c)
    assert valid.all()
    radial = (q - c) / r
    cos = (normals * radial).sum(1)
    assert cos.max() < -0.99, cos.max()
    # viewpoint far outside along +x: the visible hemisphere faces outwards
    normals, _ = estimate_normals(pts, cKDTree(pts), q, 0.3, 64, viewpoint=c + [100.0, 0, 0])
    cos = (normals * radial).sum(1)
    facing = radial[:, 0] > 0.2
    assert (cos[facing] > 0.99).all()
    assert (np.abs(cos) > 0.99).all()


@pytest.mark.numerics
def test_normals_invalid_when_too_few_neighbours():
    support = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [10.0, 10, 10], [10.1, 10, 10]])
    queries = np.array([[0.2, 0.2, 0.0], [10.0, 10, 10]])
    normals, valid = estimate_normals(support, cKDTree(support), queries, 2.0, 8, viewpoint=(0, 0, 5))
    assert valid.tolist() == [True, False]
    # exact: the covariance's z row and column are zero, so no Jacobi rotation touches e_z
    np.testing.assert_array_equal(np.abs(normals[0]), [0, 0, 1])
    assert normals[0, 2] > 0
    # fallback = unit direction to the viewpoint
    to_view = np.array([0, 0, 5.0]) - queries[1]
    # two evaluations of v / |v| (3 squares, a sum, sqrt, division) of a unit vector
    np.testing.assert_allclose(
        normals[1], to_view / np.linalg.norm(to_view), rtol=0, atol=elementwise_rtol(F64, 6)
    )


# ---------------------------------------------------------------------------------------------
# input checks


def _jacobi_backward(m):
    """jacobi_eigh3's diagonal and vecs: an exact eigen-decomposition of m + E, ||E||_2 <= this."""
    return (JACOBI_ROUNDING + JACOBI_OFF) * np.linalg.norm(m)


def _reconstruction_atol(m):
    """vecs diag(a) vecs^T against m: the backward error, vecs' distance from orthonormal (twice),
    and the two products (3 terms, |terms| <= ||m||_2)."""
    norm = np.linalg.norm(m, 2)
    return _jacobi_backward(m) + 2 * JACOBI_ROUNDING * norm + reduction_atol(F64, 3, norm, depth=2)


@pytest.mark.numerics
def test_jacobi_eigh3_matches_lapack():
    rng = np.random.default_rng(4)
    vecs = np.empty((3, 3))
    for _ in range(300):
        m = rng.normal(size=(3, 3)) * rng.uniform(1e-3, 1e3)
        m = m + m.T
        w, v = np.linalg.eigh(m)
        a = m.copy()
        smallest = jacobi_eigh3(a, vecs)
        norm = np.abs(w).max()
        # Weyl: each solver's eigenvalues within its backward error (LAPACK: gamma(n^2) ||m||_2)
        np.testing.assert_allclose(
            np.sort(np.diag(a)), w, rtol=0, atol=_jacobi_backward(m) + gamma(9, F64) * norm
        )
        assert a[smallest, smallest] == np.diag(a).min()
        # both smallest eigenvectors within Davis-Kahan of the exact one: |v_j - v_l| <= delta, so
        # |v_j . v_l| >= 1 - delta^2 / 2, less their distance from unit length and the dot's rounding
        delta = eigenvector_atol(F64, 3, norm, w[1] - w[0]) + 2 * _jacobi_backward(m) / (w[1] - w[0])
        cos_atol = delta**2 / 2 + JACOBI_ROUNDING + gamma(9, F64) + gamma(3, F64)
        assert abs(abs(vecs[:, smallest] @ v[:, 0]) - 1.0) <= cos_atol
        orthonormal = 2 * JACOBI_ROUNDING + gamma(3, F64)
        np.testing.assert_allclose(vecs.T @ vecs, np.eye(3), rtol=0, atol=orthonormal)  # orthonormal columns
        np.testing.assert_allclose(
            vecs @ np.diag(np.diag(a)) @ vecs.T, m, rtol=0, atol=_reconstruction_atol(m)
        )


@pytest.mark.numerics
@pytest.mark.parametrize(
    "m", [np.diag([1.0, 1.0, 0.0]), np.diag([3.0, 1e-20, 1e-20]), np.zeros((3, 3)), np.eye(3) * 2.0]
)
def test_jacobi_eigh3_degenerate(m):
    """Repeated eigenvalues (planes, lines, single points): still an orthonormal eigenbasis."""
    vecs = np.empty((3, 3))
    a = m.copy()
    smallest = jacobi_eigh3(a, vecs)
    np.testing.assert_allclose(vecs.T @ vecs, np.eye(3), rtol=0, atol=2 * JACOBI_ROUNDING + gamma(3, F64))
    norm = np.linalg.norm(m, 2)
    eig_atol = _jacobi_backward(m) + gamma(9, F64) * norm  # Weyl, both solvers
    assert a[smallest, smallest] == pytest.approx(np.linalg.eigvalsh(m)[0], rel=0, abs=eig_atol)
    np.testing.assert_allclose(
        m @ vecs[:, smallest], a[smallest, smallest] * vecs[:, smallest], rtol=0, atol=_reconstruction_atol(m)
    )


def test_as_points_converts():
    a = as_points([[1, 2, 3], [4, 5, 6]])
    assert a.dtype == np.float64 and a.flags.c_contiguous and a.shape == (2, 3)
    f = np.asfortranarray(np.ones((4, 3), dtype=np.float32))
    assert as_points(f).flags.c_contiguous
    assert as_points(np.zeros((0, 3))).shape == (0, 3)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((5, 2)),
        np.zeros(3),
        np.zeros((2, 3, 1)),
        np.zeros((4, 4)),
        np.array([[1, 2, 3]], dtype=object),
        np.array([["a", "b", "c"]]),
        np.ones((2, 3), dtype=bool),
        np.ones((2, 3), dtype=complex),
        [[1, 2, 3], [4, 5]],
        "abc",
    ],
)
def test_as_points_rejects(bad):
    with pytest.raises(InputError):
        as_points(bad, name="cloud")


def test_input_error_names_the_cloud():
    with pytest.raises(InputError, match="source"):
        as_points(np.zeros((3, 2)), name="source")


@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_validate_points_rejects_non_finite(bad_value):
    pts = np.ones((10, 3))
    pts[4, 1] = bad_value
    with pytest.raises(InputError, match="target"):
        validate_points(pts, name="target")
    assert len(finite_points(pts)) == 9


def test_validate_points_min_points():
    with pytest.raises(InputError, match="3 points"):
        validate_points(np.ones((3, 3)), min_points=4)
    with pytest.raises(InputError):
        validate_points(np.zeros((0, 3)))
    out = validate_points(np.ones((4, 3), dtype=np.int32), min_points=4)
    assert out.dtype == np.float64
