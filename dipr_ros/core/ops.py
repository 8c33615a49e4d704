"""Point operations: voxel-grid barycentres, padded radius / k-NN neighbours, normals."""

from __future__ import annotations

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
    order, keys = _sorted_voxels(points, voxel_size)  # (N,), (N,) points by voxel, input order kept
    first = np.empty(len(keys), dtype=bool)  # (N,) the first point of each voxel, in sorted order
    first[0] = True
    np.not_equal(keys[1:], keys[:-1], out=first[1:])
    inverse = np.empty(len(keys), dtype=np.int64)  # (N,) voxel of each point
    inverse[order] = np.cumsum(first) - 1
    m = int(inverse[order[-1]]) + 1
    counts = np.bincount(inverse, minlength=m)  # (M,)
    out = np.empty((m, 3), dtype=np.float64)
    for d in range(3):  # summed in input order within a voxel
        out[:, d] = np.bincount(inverse, weights=points[:, d], minlength=m)
    out /= counts[:, None]
    return out


_INDEX_BITS = 24  # points of a cloud whose voxel key and index are packed into one int64 sort key


def _sorted_voxels(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """The point order (N,) that sorts the points by voxel key (ties in input order) and the sorted
    keys (N,) int64."""
    # per column: reductions along axis 0 of an (N, 3) array are several times slower
    cols = [np.floor(points[:, d] / voxel_size).astype(np.int64) for d in range(3)]  # 3 x (N,)
    cols = [c - c.min() for c in cols]
    span = [int(c.max()) + 1 for c in cols]
    keys = (cols[0] * span[1] + cols[1]) * span[2] + cols[2]  # (N,)
    n = len(keys)
    if n <= 1 << _INDEX_BITS and span[0] * span[1] * span[2] < 1 << (62 - _INDEX_BITS):
        # key and index in one int64: a plain sort is a stable argsort, and several times faster
        packed = np.sort((keys << _INDEX_BITS) | np.arange(n, dtype=np.int64))
        return packed & ((1 << _INDEX_BITS) - 1), packed >> _INDEX_BITS
    order = np.argsort(keys, kind="stable")
    return order, keys[order]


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
    mask = idx < len(support)  # (M, K)
    cnt = mask.sum(axis=1)  # (M,)
    cov = neighbourhood_covariances(support, idx, mask, cnt)  # (M, 3, 3)
    _, vecs = np.linalg.eigh(cov)
    normals = np.ascontiguousarray(vecs[:, :, 0])  # eigenvector of the smallest eigenvalue, (M, 3)
    to_view = np.asarray(viewpoint, dtype=np.float64)[None, :] - queries  # (M, 3)
    flip = (normals * to_view).sum(axis=1) < 0
    normals[flip] *= -1.0
    valid = cnt >= 3
    if not valid.all():
        fallback = to_view[~valid]
        norm = np.linalg.norm(fallback, axis=1, keepdims=True)
        normals[~valid] = np.where(norm > 0, fallback / np.maximum(norm, 1e-12), [0.0, 0.0, 1.0])
    return normals, valid


def neighbourhood_covariances(
    support: np.ndarray, idx: np.ndarray, mask: np.ndarray, cnt: np.ndarray
) -> np.ndarray:
    """Covariance (M, 3, 3) of each query's neighbours: support (N, 3), padded idx / mask (M, K)."""
    safe = np.maximum(cnt, 1).astype(np.float64)  # (M,)
    weight = mask.astype(np.float64)  # (M, K) 1 / 0: a product, not np.where (slow on a mask)
    coords = [np.append(support[:, d], 0.0)[idx] for d in range(3)]  # 3 x (M, K), padding at 0
    means = [c.sum(axis=1) / safe for c in coords]  # 3 x (M,)
    centred = [(c - m[:, None]) * weight for c, m in zip(coords, means)]  # 3 x (M, K)
    cov = np.empty((len(idx), 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = (centred[a] * centred[b]).sum(axis=1) / safe
    return cov
