"""Fast Point Feature Histograms (Rusu et al., ICRA 2009) of a cloud's points over itself.

Queries may differ from the search surface (like PCL's setSearchSurface): the SPFH of a query is
the histogram of its pair features with its surface neighbours, and its FPFH adds the
distance-weighted SPFH of those neighbours. Pair features use the Darboux frame of PCL's
`computePairFeatures`. Computed on the sparse list of neighbour pairs (no padding), coordinates as
separate float32 columns, histograms by bincount, the weighted sum as a sparse product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree


NUM_BINS = 11
DIM = 3 * NUM_BINS  # 33


def _soa(a: np.ndarray) -> list[np.ndarray]:
    """(N, 3) -> three contiguous float32 (N,) columns."""
    return [np.ascontiguousarray(a[:, d], dtype=np.float32) for d in range(3)]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def neighbour_pairs(
    tree: cKDTree, queries: np.ndarray, radius: float, max_neighbors: int
) -> tuple[np.ndarray, np.ndarray]:
    """(query, surface point) index pairs (E,), (E,): the `max_neighbors` nearest surface points
    within `radius` of each query (the query itself included when it is one), grouped by query,
    nearest first."""
    found = cKDTree(queries).sparse_distance_matrix(tree, radius, output_type="ndarray")
    rows, cols, dist = found["i"], found["j"], found["v"]  # (E',) unordered, within radius
    order = np.argsort(rows + dist / (radius * (1.0 + 1e-9)))  # by query, then by distance
    rows, cols = rows[order], cols[order]
    counts = np.bincount(rows, minlength=len(queries))  # (M,)
    if len(counts) and counts.max() > max_neighbors:
        rank = np.arange(len(rows)) - (np.cumsum(counts) - counts)[rows]  # 0 = nearest
        keep = rank < max_neighbors
        rows, cols = rows[keep], cols[keep]
    return rows, cols


def pair_features(ps, ns, pt, nt):
    """Pair features of E point pairs, each side given as three float32 (E,) columns.

    Returns f1 in [-pi, pi], f2, f3 in [-1, 1] and the distance, each (E,) float32.
    """
    d = [b - a for a, b in zip(ps, pt)]  # 3 x (E,)
    dist = np.sqrt(_dot(d, d))
    inv = 1.0 / np.maximum(dist, np.float32(1e-12))
    d = [c * inv for c in d]
    a1, a2 = _dot(ns, d), _dot(nt, d)
    # the point whose normal makes the smaller angle with the connecting line is the source
    # selected by arithmetic (x * 1 + y * 0 is exact): np.where on a random mask is ~10x slower
    swap = (np.abs(a1) < np.abs(a2)).astype(np.float32)  # (E,) 1 where swapped
    keep = np.float32(1.0) - swap
    u = [a * keep + b * swap for a, b in zip(ns, nt)]
    t = [b * keep + a * swap for a, b in zip(ns, nt)]
    sign = keep - swap  # +-1
    d = [c * sign for c in d]
    f3 = a1 * keep - a2 * swap
    v = _cross(d, u)
    inv_v = 1.0 / np.maximum(np.sqrt(_dot(v, v)), np.float32(1e-12))
    v = [c * inv_v for c in v]
    w = _cross(u, v)
    f2 = _dot(v, t)
    f1 = np.arctan2(_dot(w, t), _dot(u, t))
    return f1, f2, f3, dist


def _bins(f1, f2, f3) -> list[np.ndarray]:
    b1 = ((f1 + np.float32(np.pi)) * np.float32(NUM_BINS / (2 * np.pi))).astype(np.int64)
    b2 = ((f2 + np.float32(1.0)) * np.float32(0.5 * NUM_BINS)).astype(np.int64)
    b3 = ((f3 + np.float32(1.0)) * np.float32(0.5 * NUM_BINS)).astype(np.int64)
    return [np.clip(b, 0, NUM_BINS - 1) for b in (b1, b2, b3)]


@dataclass
class SPFH:
    """Simplified point feature histograms of M queries and the pairs they came from."""

    hist: np.ndarray  # (M, 33) float32, each 11-bin histogram in percent
    query: np.ndarray  # (E,) query index of each pair
    surface: np.ndarray  # (E,) surface index of each pair
    dist: np.ndarray  # (E,) float32 pair distance
    counts: np.ndarray  # (M,) pairs per query


QUERY_CHUNK = 32768  # queries whose pair features are computed at once (bounds the peak memory)


def spfh(
    queries: np.ndarray,
    query_normals: np.ndarray,
    surface: list,
    surface_normals: list,
    tree: cKDTree,
    radius: float,
    max_neighbors: int,
) -> SPFH:
    """SPFH of `queries` (M, 3) against float32 surface columns (3 x (N,)) within `radius`."""
    parts = [
        _spfh_block(
            queries[a : a + QUERY_CHUNK],
            query_normals[a : a + QUERY_CHUNK],
            surface,
            surface_normals,
            tree,
            radius,
            max_neighbors,
            a,
        )
        for a in range(0, len(queries), QUERY_CHUNK)
    ] or [_empty_block()]
    return SPFH(*(np.concatenate(x) for x in zip(*parts)))


def _empty_block():
    return (
        np.zeros((0, DIM), np.float32),
        np.zeros(0, np.int64),
        np.zeros(0, np.int64),
        np.zeros(0, np.float32),
        np.zeros(0, np.int64),
    )


def _spfh_block(queries, query_normals, surface, surface_normals, tree, radius, max_neighbors, start):
    """SPFH fields of one block of queries; query indices offset by `start`."""
    m = len(queries)
    q, j = neighbour_pairs(tree, queries, radius, max_neighbors)
    qp, qn = _soa(queries), _soa(query_normals)
    f1, f2, f3, dist = pair_features(
        [c[q] for c in qp], [c[q] for c in qn], [c[j] for c in surface], [c[j] for c in surface_normals]
    )
    keep = dist > 1e-6  # the point itself (and duplicates) carry no pair
    q, j, dist = q[keep], j[keep], dist[keep]
    counts = np.bincount(q, minlength=m)
    hist = np.zeros(m * DIM, dtype=np.float64)
    for offset, b in zip((0, NUM_BINS, 2 * NUM_BINS), _bins(f1[keep], f2[keep], f3[keep])):
        hist += np.bincount(q * DIM + offset + b, minlength=m * DIM)
    hist = hist.reshape(m, DIM).astype(np.float32)
    hist *= (np.float32(100.0) / np.maximum(counts, 1).astype(np.float32))[:, None]
    return hist, q + start, j, dist, counts


def fpfh(
    queries: np.ndarray,
    query_normals: np.ndarray,
    surface: np.ndarray,
    surface_normals: np.ndarray,
    radius: float,
    max_neighbors: int = 64,
    surface_tree: cKDTree | None = None,
    queries_are_surface: bool = False,
) -> np.ndarray:
    """FPFH descriptors (M, 33) float32 of `queries` over a search `surface` within `radius`.

    queries (M, 3), query_normals (M, 3), surface (N, 3), surface_normals (N, 3). Each of the three
    histograms sums to 100. `queries_are_surface` reuses the queries' SPFH for the surface.
    """
    tree = surface_tree if surface_tree is not None else cKDTree(surface)
    sp, sn = _soa(surface), _soa(surface_normals)
    own = spfh(queries, query_normals, sp, sn, tree, radius, max_neighbors)
    if queries_are_surface:
        neighbours, columns = own.hist, own.surface
    else:  # the SPFH of every surface point that is some query's neighbour
        needed = np.unique(own.surface)
        neighbours = spfh(surface[needed], surface_normals[needed], sp, sn, tree, radius, max_neighbors).hist
        columns = np.searchsorted(needed, own.surface)
    weights = (
        1.0 / np.maximum(own.dist, np.float32(1e-6)) / np.maximum(own.counts, 1)[own.query].astype(np.float32)
    )  # (E,)
    indptr = np.concatenate([[0], np.cumsum(own.counts)])  # pairs are grouped by query
    spread = csr_matrix((weights, columns, indptr), shape=(len(queries), len(neighbours)))
    out = (own.hist + spread @ neighbours).reshape(-1, 3, NUM_BINS)
    out *= np.float32(100.0) / np.maximum(out.sum(axis=2, keepdims=True), np.float32(1e-12))
    return out.reshape(-1, DIM)
