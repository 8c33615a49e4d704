"""Point operations: voxel-grid barycentres, padded radius / k-NN neighbours, normals."""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

from . import threads
from .errors import InputError


def as_points(points, name: str = "points") -> np.ndarray:
    """`points` as a C-contiguous float64 (N, 3) array (finiteness not checked) or InputError."""
    try:
        arr = np.asarray(points)
    except Exception as exc:  # any conversion failure is a bad input
        raise InputError(f"{name}: cannot be read as an array ({exc})") from exc
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise InputError(f"{name}: expected a numeric (N, 3) array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name}: expected shape (N, 3), got {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float64)


def validate_points(points, name: str = "points", min_points: int = 1) -> np.ndarray:
    """`points` as float64 (N, 3), all finite, at least `min_points` rows, or InputError saying why."""
    arr = as_points(points, name)
    if arr.shape[0] < min_points:
        raise InputError(f"{name}: {arr.shape[0]} points, at least {min_points} needed")
    if not np.isfinite(arr).all():
        raise InputError(
            f"{name}: contains NaN or Inf coordinates; drop them first "
            f"(e.g. points[np.isfinite(points).all(1)])"
        )
    return arr


def finite_points(points: np.ndarray) -> np.ndarray:
    """Rows of an (N, 3) array whose coordinates are all finite."""
    points = np.asarray(points)
    finite = np.isfinite(points)
    if finite.all():  # the common case: one fast whole-array reduction, no copy
        return points
    return points[finite.all(axis=1)]


def voxel_grid(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One point per occupied voxel, at the barycentre of the points in it.

    points: (N, 3) -> (M, 3) float64, M <= N; output order is deterministic (sorted voxel keys).
    """
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    if len(points) == 0:
        return np.zeros((0, 3), dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    keys, volume = _voxel_keys(points, float(voxel_size))  # (N,) int64, voxels in the bounding box
    n = len(keys)
    if n <= 1 << _INDEX_BITS and volume < 1 << (62 - _INDEX_BITS):
        # key and index in one int64: a plain sort is a stable argsort, and several times faster
        packed = np.sort((keys << _INDEX_BITS) | np.arange(n, dtype=np.int64))
        order, keys = packed & ((1 << _INDEX_BITS) - 1), packed >> _INDEX_BITS
    else:
        order = np.argsort(keys, kind="stable")
        keys = keys[order]
    return _barycentres(points, order, keys)


_INDEX_BITS = 24  # points of a cloud whose voxel key and index are packed into one int64 sort key


@numba.njit(cache=True, nogil=True)
def _voxel_keys(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, int]:
    """Voxel key (N,) int64 of each point, row-major in the bounding box of the occupied voxels,
    and the number of voxels of that box."""
    n = len(points)
    ijk = np.empty((n, 3), dtype=np.int64)
    lo = np.full(3, np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full(3, np.iinfo(np.int64).min, dtype=np.int64)
    for i in range(n):
        for d in range(3):
            c = np.int64(np.floor(points[i, d] / voxel_size))
            ijk[i, d] = c
            lo[d], hi[d] = min(lo[d], c), max(hi[d], c)
    span = hi - lo + 1
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = ((ijk[i, 0] - lo[0]) * span[1] + ijk[i, 1] - lo[1]) * span[2] + ijk[i, 2] - lo[2]
    return keys, span[0] * span[1] * span[2]


@numba.njit(cache=True, nogil=True)
def _barycentres(points: np.ndarray, order: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Mean (M, 3) of the points of each run of equal sorted `keys` (N,), `order` (N,) the point
    of each sorted key; summed in input order within a voxel."""
    m = 1
    for e in range(1, len(keys)):
        m += keys[e] != keys[e - 1]
    out = np.zeros((m, 3))
    v, count = 0, 0
    for e in range(len(keys)):
        if e > 0 and keys[e] != keys[e - 1]:
            for d in range(3):
                out[v, d] /= count
            v, count = v + 1, 0
        p = order[e]
        for d in range(3):
            out[v, d] += points[p, d]
        count += 1
    for d in range(3):
        out[v, d] /= count
    return out


def radius_neighbors(tree: cKDTree, queries: np.ndarray, radius: float, limit: int) -> np.ndarray:
    """Indices of up to `limit` support points within `radius` of each query, nearest first.

    Missing neighbours are padded with the support size N (the "shadow" point).
    tree over (N, 3) support; queries: (M, 3) -> (M, limit) int64.
    """
    if limit <= 0:
        raise ValueError(f"limit must be > 0, got {limit}")
    n = tree.n
    if n == 0 or len(queries) == 0:
        return np.full((len(queries), limit), n, dtype=np.int64)
    k = min(limit, n)
    _, idx = tree.query(queries, k=k, distance_upper_bound=radius, workers=threads.workers())
    idx = np.asarray(idx, dtype=np.int64).reshape(len(queries), k)
    if k < limit:
        idx = np.concatenate([idx, np.full((len(queries), limit - k), n, dtype=np.int64)], axis=1)
    return idx


def knn(tree: cKDTree, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k nearest support points of each query: distances (M, k) and indices (M, k)."""
    k_eff = min(k, tree.n)
    dist, idx = tree.query(queries, k=k_eff, workers=threads.workers())
    return (
        np.asarray(dist, dtype=np.float64).reshape(len(queries), k_eff),
        np.asarray(idx, dtype=np.int64).reshape(len(queries), k_eff),
    )


def estimate_normals(
    support: np.ndarray,
    tree: cKDTree,
    queries: np.ndarray,
    radius: float,
    max_neighbors: int = 32,
    viewpoint=(0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """PCA normals at `queries` from support points within `radius`, oriented towards `viewpoint`.

    Returns normals (M, 3) and a validity mask (M,) (False where fewer than 3 neighbours exist;
    those normals are set to the direction to the viewpoint).
    """
    idx = radius_neighbors(tree, queries, radius, max_neighbors)  # (M, K)
    view = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    support, queries = (np.ascontiguousarray(a, dtype=np.float64) for a in (support, queries))
    return _pca_normals(support, idx, queries, view)


@numba.njit(cache=True, nogil=True)
def _pca_normals(support, idx, queries, viewpoint):
    """Normals (M, 3) and validity (M,) of the queries from their padded neighbours idx (M, K)."""
    m, k, n = idx.shape[0], idx.shape[1], len(support)
    normals = np.empty((m, 3))
    valid = np.empty(m, dtype=np.bool_)
    cov, vecs = np.empty((3, 3)), np.empty((3, 3))
    for i in range(m):
        v0, v1, v2 = viewpoint[0] - queries[i, 0], viewpoint[1] - queries[i, 1], viewpoint[2] - queries[i, 2]
        m0 = m1 = m2 = 0.0
        cnt = 0
        for e in range(k):
            j = idx[i, e]
            if j < n:
                m0, m1, m2 = m0 + support[j, 0], m1 + support[j, 1], m2 + support[j, 2]
                cnt += 1
        valid[i] = cnt >= 3
        if cnt < 3:  # too few neighbours: the direction to the viewpoint
            norm = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            if norm > 0:
                normals[i, 0], normals[i, 1], normals[i, 2] = v0 / norm, v1 / norm, v2 / norm
            else:
                normals[i, 0], normals[i, 1], normals[i, 2] = 0.0, 0.0, 1.0
            continue
        m0, m1, m2 = m0 / cnt, m1 / cnt, m2 / cnt
        c00 = c01 = c02 = c11 = c12 = c22 = 0.0
        for e in range(k):
            j = idx[i, e]
            if j < n:
                x, y, z = support[j, 0] - m0, support[j, 1] - m1, support[j, 2] - m2
                c00, c01, c02 = c00 + x * x, c01 + x * y, c02 + x * z
                c11, c12, c22 = c11 + y * y, c12 + y * z, c22 + z * z
        cov[0, 0], cov[0, 1], cov[0, 2] = c00, c01, c02
        cov[1, 0], cov[1, 1], cov[1, 2] = c01, c11, c12
        cov[2, 0], cov[2, 1], cov[2, 2] = c02, c12, c22
        s = jacobi_eigh3(cov, vecs)
        sign = -1.0 if vecs[0, s] * v0 + vecs[1, s] * v1 + vecs[2, s] * v2 < 0 else 1.0  # face the view
        normals[i, 0], normals[i, 1], normals[i, 2] = sign * vecs[0, s], sign * vecs[1, s], sign * vecs[2, s]
    return normals, valid


@numba.njit(cache=True, nogil=True)
def jacobi_eigh3(a: np.ndarray, vecs: np.ndarray) -> int:
    """Eigen-decomposition of a symmetric (3, 3) matrix by cyclic Jacobi rotations: `a` becomes
    diagonal (its eigenvalues), `vecs` (3, 3) the unit eigenvectors as columns; returns the column
    of the smallest eigenvalue."""
    vecs[:] = 0.0
    for d in range(3):
        vecs[d, d] = 1.0
    scale = 0.0
    for r in range(3):
        for c in range(3):
            scale += a[r, c] * a[r, c]
    for _ in range(32):
        off = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
        if off <= 1e-32 * scale:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if a[p, q] == 0.0:
                continue
            theta = (a[q, q] - a[p, p]) / (2.0 * a[p, q])
            t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0)) if abs(theta) < 1e150 else 0.5 / abs(theta)
            t = -t if theta < 0 else t
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            for r in range(3):  # a <- a J, vecs <- vecs J
                ap, aq = a[r, p], a[r, q]
                a[r, p], a[r, q] = c * ap - s * aq, s * ap + c * aq
                vp, vq = vecs[r, p], vecs[r, q]
                vecs[r, p], vecs[r, q] = c * vp - s * vq, s * vp + c * vq
            for r in range(3):  # a <- J^T a
                ap, aq = a[p, r], a[q, r]
                a[p, r], a[q, r] = c * ap - s * aq, s * ap + c * aq
    smallest = 0
    for d in range(1, 3):
        if a[d, d] < a[smallest, smallest]:
            smallest = d
    return smallest
