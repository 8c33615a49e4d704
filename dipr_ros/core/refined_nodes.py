"""Refined Nodes: adaptive score-weighted DBSCAN on matched points, cluster centroids, and
cluster-centric neighbourhood augmentation on the fine level."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from . import threads
from .config import RefinedNodesConfig


def dedupe_matches(points: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique matched points, each with its highest score. (L, 3), (L,) -> (U, 3), (U,)."""
    if len(points) == 0:
        return points, scores
    order = np.argsort(-scores, kind="stable")
    _, first = np.unique(points[order], axis=0, return_index=True)
    keep = np.sort(order[first])
    return points[keep], scores[keep]


def score_weights(scores: np.ndarray) -> np.ndarray:
    """Scores min-max mapped to [0.5, 1] (all equal -> 1)."""
    lo, hi = float(scores.min()), float(scores.max())
    if hi - lo < 1e-12:
        return np.ones_like(scores, dtype=np.float64)
    return 0.5 + 0.5 * (scores - lo) / (hi - lo)


def weighted_dbscan(
    points: np.ndarray, weights: np.ndarray, eps: float, min_pts: int, tree: cKDTree | None = None
) -> np.ndarray:
    """DBSCAN where j is a neighbour of i when ||p_i - p_j|| / w_i <= eps.

    points (U, 3), weights (U,) in (0, 1] -> labels (U,) int, -1 = noise. Deterministic.
    """
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    tree = tree if tree is not None else cKDTree(points)
    nbrs = tree.query_ball_point(points, r=eps * weights, workers=threads.workers())
    counts = np.fromiter((len(x) for x in nbrs), dtype=np.int64, count=n)  # includes the point
    core = counts >= min_pts
    rows = np.repeat(np.arange(n), counts)
    cols = np.concatenate([np.asarray(x, dtype=np.int64) for x in nbrs]) if n else np.zeros(0, int)
    labels = np.full(n, -1, dtype=np.int64)
    if not core.any():
        return labels
    cc = core[rows] & core[cols]
    graph = coo_matrix((np.ones(int(cc.sum())), (rows[cc], cols[cc])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    core_idx = np.nonzero(core)[0]
    _, relabel = np.unique(comp[core_idx], return_inverse=True)
    labels[core_idx] = relabel
    # a border point joins the cluster of the first core point (by index) whose ball holds it
    border = core[rows] & ~core[cols]
    if border.any():
        b_core, b_pts = rows[border], cols[border]
        order = np.lexsort((b_core, b_pts))
        b_core, b_pts = b_core[order], b_pts[order]
        first = np.unique(b_pts, return_index=True)[1]
        labels[b_pts[first]] = labels[b_core[first]]
    return labels


def adaptive_dbscan(
    points: np.ndarray, weights: np.ndarray, eps: float, min_pts: int, max_steps: int
) -> tuple[np.ndarray, float, int]:
    """Algorithm 1 of the paper: while the cluster count grows, eps x 1.1 and minPts + 1.

    Returns the labels with the most clusters found, and the eps / minPts that produced them.
    """
    tree = cKDTree(points) if len(points) else None
    best_labels = np.full(len(points), -1, dtype=np.int64)
    best_count, best_eps, best_min = 0, eps, min_pts
    for _ in range(max_steps + 1):
        labels = weighted_dbscan(points, weights, eps, min_pts, tree)
        count = int(labels.max()) + 1 if len(labels) else 0
        if count > best_count:
            best_labels, best_count, best_eps, best_min = labels, count, eps, min_pts
            eps, min_pts = eps * 1.1, min_pts + 1
        else:
            break
    return best_labels, best_eps, best_min


def cluster_centroids(points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Mean of each cluster (C, 3); the mean of all points when there is no cluster."""
    valid = labels >= 0
    if not valid.any():
        return points.mean(axis=0, keepdims=True)
    k = int(labels.max()) + 1
    cnt = np.bincount(labels[valid], minlength=k).astype(np.float64)
    out = np.stack(
        [np.bincount(labels[valid], weights=points[valid, d], minlength=k) for d in range(3)], axis=1
    )
    return out / cnt[:, None]


def augment(
    fine_points: np.ndarray, centroids: np.ndarray, num_nodes: int, radius: float, growth: float
) -> tuple[np.ndarray, float]:
    """Indices of the `num_nodes` fine points nearest to the centroids and the radius reached.

    Equivalent to growing the radius from `radius` by `growth` until enough points lie within it,
    then keeping the nearest ones.
    """
    num_nodes = min(num_nodes, len(fine_points))
    dist, _ = cKDTree(centroids).query(fine_points, k=1, workers=threads.workers())  # (N_f,)
    order = np.argsort(dist, kind="stable")[:num_nodes]
    reach = float(dist[order[-1]]) if num_nodes else 0.0
    steps = 0 if reach <= radius else int(np.ceil(np.log(reach / radius) / np.log(growth)))
    return np.sort(order), radius * growth**steps


@dataclass
class RefinedNodes:
    """Next stage's coarse nodes of one cloud."""

    indices: np.ndarray  # (M,) indices into the fine level
    centroids: np.ndarray  # (C, 3)
    num_clusters: int
    eps: float
    min_pts: int
    radius: float


def refine_nodes(
    matched_points: np.ndarray,
    matched_scores: np.ndarray,
    fine_points: np.ndarray,
    num_nodes: int,
    iteration: int,
    cfg: RefinedNodesConfig,
    rng: np.random.Generator,
) -> RefinedNodes:
    """Refined nodes (indices into `fine_points`) from one side's matched points and scores.

    matched_points (L, 3), matched_scores (L,), fine_points (N_f, 3); iteration is 1-based.
    """
    num_nodes = min(num_nodes, cfg.max_nodes, len(fine_points))
    if cfg.method == "random":
        idx = np.sort(rng.choice(len(fine_points), size=num_nodes, replace=False))
        return RefinedNodes(idx, np.zeros((0, 3)), 0, 0.0, 0, 0.0)
    pts, sc = dedupe_matches(matched_points, matched_scores)
    eps, min_pts = float(cfg.eps[iteration - 1]), cfg.min_pts
    if cfg.method == "average" or len(pts) == 0:
        labels = np.full(len(pts), -1, dtype=np.int64)
    else:
        labels, eps, min_pts = adaptive_dbscan(pts, score_weights(sc), eps, min_pts, cfg.max_adapt_steps)
    centroids = cluster_centroids(pts, labels) if len(pts) else fine_points.mean(0, keepdims=True)
    idx, radius = augment(fine_points, centroids, num_nodes, cfg.augment_radius, cfg.augment_growth)
    n_clusters = int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
    return RefinedNodes(idx, centroids, n_clusters, eps, min_pts, radius)
