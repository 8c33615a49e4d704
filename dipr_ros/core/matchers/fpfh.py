"""Fast Point Feature Histograms (Rusu et al., ICRA 2009) of a cloud's points over itself.

Queries may differ from the search surface (like PCL's setSearchSurface): the SPFH of a query is
the histogram of its pair features with its surface neighbours, and its FPFH adds the
distance-weighted SPFH of those neighbours. Pair features use the Darboux frame of PCL's
`computePairFeatures`. The neighbour pairs come from one sparse KD-tree query; features,
histograms and the weighted sum are compiled loops over that sparse list (float64 arithmetic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

NUM_BINS = 11
DIM = 3 * NUM_BINS  # 33
MIN_PAIR_DISTANCE = 1e-6  # closer surface points (the query itself, duplicates) carry no pair


def neighbour_pairs(
    tree: cKDTree, queries: np.ndarray, radius: float, max_neighbors: int, queries_are_tree: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(query, surface point) index pairs (E,), (E,): the `max_neighbors` nearest surface points
    within `radius` of each query (the query itself included when it is one), grouped by query,
    nearest first (ties by surface index). `queries_are_tree`: the queries are the tree's points."""
    if queries_are_tree:  # each unordered pair once, then both directions and the points themselves
        found = tree.query_pairs(radius, output_type="ndarray")  # (P, 2), i < j
        own = np.arange(tree.n, dtype=np.int64)
        rows = np.concatenate([own, found[:, 0], found[:, 1]])  # (E',)
        cols = np.concatenate([own, found[:, 1], found[:, 0]])
    else:
        found = cKDTree(queries).sparse_distance_matrix(tree, radius, output_type="ndarray")
        rows, cols = np.ascontiguousarray(found["i"]), np.ascontiguousarray(found["j"])  # (E',)
    queries = np.ascontiguousarray(queries, dtype=np.float64)
    return nearest_first(rows, cols, queries, tree.data, radius, max_neighbors)


_KEY_BITS = 62  # bits of the packed (query, distance, index) sort key


def nearest_first(rows, cols, queries, surface, radius: float, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (rows, cols) (E',) of queries (M, 3) and surface points (N, 3) within `radius`,
    sorted by (query, distance, surface index), at most `limit` per query."""
    row_bits, col_bits = max(1, (len(queries) - 1).bit_length()), max(1, (len(surface) - 1).bit_length())
    dist_bits = _KEY_BITS - row_bits - col_bits
    if dist_bits >= 20:  # one int64 key per pair (distance quantised to radius / 2^dist_bits)
        keys = np.sort(_pair_keys(rows, cols, queries, surface, radius, dist_bits, col_bits))
        rows, cols = keys >> (dist_bits + col_bits), keys & ((1 << col_bits) - 1)
    else:
        dist = np.sqrt(((queries[rows] - surface[cols]) ** 2).sum(1))
        order = np.lexsort((cols, dist, rows))
        rows, cols = rows[order], cols[order]
    return _first_per_row(rows, cols, limit)


@numba.njit(cache=True, nogil=True)
def _pair_keys(rows, cols, queries, surface, radius, dist_bits, col_bits):
    """(E,) int64 sort keys: row | distance quantised to dist_bits | col."""
    top = (1 << dist_bits) - 1
    scale = (1 << dist_bits) / radius
    keys = np.empty(len(rows), dtype=np.int64)
    for e in range(len(rows)):
        i, j = rows[e], cols[e]
        d = np.sqrt(
            (queries[i, 0] - surface[j, 0]) ** 2
            + (queries[i, 1] - surface[j, 1]) ** 2
            + (queries[i, 2] - surface[j, 2]) ** 2
        )
        q = min(np.int64(d * scale), top)
        keys[e] = (rows[e] << (dist_bits + col_bits)) | (q << col_bits) | cols[e]
    return keys


@numba.njit(cache=True, nogil=True)
def _first_per_row(rows, cols, limit):
    """The first `limit` pairs of each run of equal rows."""
    keep = np.empty(len(rows), dtype=np.bool_)
    rank = 0
    for e in range(len(rows)):
        rank = rank + 1 if e > 0 and rows[e] == rows[e - 1] else 0
        keep[e] = rank < limit
    return rows[keep], cols[keep]


@numba.njit(cache=True, nogil=True, inline="always")
def _bin(x: float, lo: float, width: float) -> int:
    """The bin of x among NUM_BINS bins of `width` from `lo`, the outer ones open-ended."""
    return min(max(int((x - lo) / width), 0), NUM_BINS - 1)


# the bin edges of f1 in (0, pi), (2 k + 1) pi / 11 (bin 5 is centred on 0), as (cos, sin);
# _angle_bin is written out for these five edges of NUM_BINS = 11
_C0, _C1, _C2, _C3, _C4 = (math.cos((2 * k + 1) * math.pi / NUM_BINS) for k in range(5))
_S0, _S1, _S2, _S3, _S4 = (math.sin((2 * k + 1) * math.pi / NUM_BINS) for k in range(5))


@numba.njit(cache=True, nogil=True, inline="always")
def _angle_bin(y: float, x: float) -> int:
    """The bin of atan2(y, x) in 11 equal bins over [-pi, pi], without the atan2: the number
    of edges the direction (x, |y|) has passed (the sign of a cross product each)."""
    ay = abs(y)
    c0, c1, c2 = _C0 * ay - _S0 * x, _C1 * ay - _S1 * x, _C2 * ay - _S2 * x
    c3, c4 = _C3 * ay - _S3 * x, _C4 * ay - _S4 * x  # >= 0: at or past the edge
    if math.copysign(1.0, y) > 0.0:  # atan2's upper half, +0 included (-0 is at -pi)
        return 5 + (c0 >= 0.0) + (c1 >= 0.0) + (c2 >= 0.0) + (c3 >= 0.0) + (c4 >= 0.0)
    return 5 - (c0 > 0.0) - (c1 > 0.0) - (c2 > 0.0) - (c3 > 0.0) - (c4 > 0.0)


@numba.njit(cache=True, nogil=True)
def _spfh_pairs(queries, query_normals, surface, surface_normals, rows, cols):
    """Histograms (M, 33) float32 in percent of M queries from their (E,) pairs grouped by query,
    and the pairs kept (query, surface, float32 distance, each (E',)) with their counts (M,).

    Pair features of PCL's computePairFeatures: in the Darboux frame (u, v, w) of the point whose
    normal makes the smaller angle with the connecting line d, f1 = atan2(w.t, u.t) in
    [-pi, pi], f2 = v.t and f3 = u.d in [-1, 1].
    """
    m = len(queries)
    hist = np.zeros((m, DIM), dtype=np.float32)
    counts = np.zeros(m, dtype=np.int64)
    keep_q = np.empty(len(rows), dtype=np.int64)
    keep_j = np.empty(len(rows), dtype=np.int64)
    keep_d = np.empty(len(rows), dtype=np.float32)
    unit_bin = 2.0 / NUM_BINS
    n = 0
    for e in range(len(rows)):
        i, j = rows[e], cols[e]
        d0, d1 = surface[j, 0] - queries[i, 0], surface[j, 1] - queries[i, 1]
        d2 = surface[j, 2] - queries[i, 2]
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if dist <= MIN_PAIR_DISTANCE:
            continue
        inv = 1.0 / dist
        d0, d1, d2 = d0 * inv, d1 * inv, d2 * inv
        s0, s1, s2 = query_normals[i, 0], query_normals[i, 1], query_normals[i, 2]
        t0, t1, t2 = surface_normals[j, 0], surface_normals[j, 1], surface_normals[j, 2]
        a1, a2 = s0 * d0 + s1 * d1 + s2 * d2, t0 * d0 + t1 * d1 + t2 * d2
        if abs(a1) < abs(a2):  # the target is the source: swap and reverse the line
            s0, s1, s2, t0, t1, t2 = t0, t1, t2, s0, s1, s2
            d0, d1, d2, f3 = -d0, -d1, -d2, -a2
        else:
            f3 = a1
        v0, v1, v2 = d1 * s2 - d2 * s1, d2 * s0 - d0 * s2, d0 * s1 - d1 * s0  # v = d x u
        inv = 1.0 / max(math.sqrt(v0 * v0 + v1 * v1 + v2 * v2), 1e-12)
        v0, v1, v2 = v0 * inv, v1 * inv, v2 * inv
        w0, w1, w2 = s1 * v2 - s2 * v1, s2 * v0 - s0 * v2, s0 * v1 - s1 * v0  # w = u x v
        f2 = v0 * t0 + v1 * t1 + v2 * t2
        hist[i, _angle_bin(w0 * t0 + w1 * t1 + w2 * t2, s0 * t0 + s1 * t1 + s2 * t2)] += 1.0  # f1
        hist[i, NUM_BINS + _bin(f2, -1.0, unit_bin)] += 1.0
        hist[i, 2 * NUM_BINS + _bin(f3, -1.0, unit_bin)] += 1.0
        counts[i] += 1
        keep_q[n], keep_j[n], keep_d[n] = i, j, dist
        n += 1
    for i in range(m):
        scale = np.float32(100.0 / max(counts[i], 1))
        for k in range(DIM):
            hist[i, k] *= scale
    return hist, keep_q[:n], keep_j[:n], keep_d[:n], counts


@numba.njit(cache=True, nogil=True)
def _weighted_sum(own, query, columns, dist, counts, neighbours):
    """FPFH (M, 33) float32: own SPFH (M, 33) plus the neighbours' SPFH rows `columns` (E,)
    weighted by 1 / (distance * pairs of the query), each histogram normalised to 100."""
    m = own.shape[0]
    out = np.empty((m, DIM), dtype=np.float64)
    for i in range(m):
        for k in range(DIM):
            out[i, k] = own[i, k]
    for e in range(len(query)):
        i = query[e]
        w = 1.0 / max(np.float64(dist[e]), MIN_PAIR_DISTANCE) / max(counts[i], 1)
        nb = neighbours[columns[e]]
        for k in range(DIM):
            out[i, k] += w * nb[k]
    res = np.empty((m, DIM), dtype=np.float32)
    for i in range(m):
        for h in range(3):
            total = 0.0
            for k in range(h * NUM_BINS, (h + 1) * NUM_BINS):
                total += out[i, k]
            scale = 100.0 / max(total, 1e-12)
            for k in range(h * NUM_BINS, (h + 1) * NUM_BINS):
                res[i, k] = out[i, k] * scale
    return res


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
    surface: np.ndarray,
    surface_normals: np.ndarray,
    tree: cKDTree,
    radius: float,
    max_neighbors: int,
    queries_are_tree: bool = False,
) -> SPFH:
    """SPFH of `queries` (M, 3) with their normals against a `surface` (N, 3) within `radius`;
    `queries_are_tree`: the queries are the points of `tree` (the surface)."""
    whole = queries_are_tree and len(queries) <= QUERY_CHUNK  # one block: pairs of the tree itself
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
            whole,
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


def _spfh_block(queries, query_normals, surface, surface_normals, tree, radius, max_neighbors, start, whole):
    """SPFH fields of one block of queries; query indices offset by `start`; `whole`: the block
    is the tree's points."""
    q, j = neighbour_pairs(tree, queries, radius, max_neighbors, queries_are_tree=whole)
    hist, q, j, dist, counts = _spfh_pairs(queries, query_normals, surface, surface_normals, q, j)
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
    queries, query_normals, surface, surface_normals = (
        np.ascontiguousarray(a, dtype=np.float64) for a in (queries, query_normals, surface, surface_normals)
    )
    own = spfh(
        queries, query_normals, surface, surface_normals, tree, radius, max_neighbors, queries_are_surface
    )
    if queries_are_surface:
        neighbours, columns = own.hist, own.surface
    else:  # the SPFH of every surface point that is some query's neighbour
        needed = np.unique(own.surface)
        neighbours = spfh(
            surface[needed], surface_normals[needed], surface, surface_normals, tree, radius, max_neighbors
        ).hist
        columns = np.searchsorted(needed, own.surface)
    return _weighted_sum(own.hist, own.query, columns, own.dist, own.counts, neighbours)
