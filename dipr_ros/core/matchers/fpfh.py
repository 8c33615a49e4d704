"""Fast Point Feature Histograms (Rusu et al., ICRA 2009), vectorised (torch, float32, CPU).

Queries may differ from the search surface (like PCL's setSearchSurface): the SPFH of a query is
computed from its surface neighbours, and its FPFH adds the distance-weighted SPFH of those
neighbours. Pair features use the Darboux frame of PCL's `computePairFeatures`.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..ops import radius_neighbors

NUM_BINS = 11
DIM = 3 * NUM_BINS  # 33


def _pair_features(ps, ns, pt, nt):
    """Pair features (f1 in [-pi, pi], f2, f3 in [-1, 1]) and distances of point pairs.

    ps, ns: (M, 1, 3) source points / normals; pt, nt: (M, K, 3) target points / normals.
    Returns four (M, K) tensors.
    """
    d = pt - ps  # (M, K, 3)
    dist = d.norm(dim=-1)  # (M, K)
    d = d / dist.clamp(min=1e-12)[..., None]
    a1 = (ns * d).sum(-1)
    a2 = (nt * d).sum(-1)
    # the point whose normal makes the smaller angle with the connecting line is the source
    swap = (a1.abs() < a2.abs())[..., None]  # (M, K, 1)
    ns_b, nt_b = ns.expand_as(nt), nt
    u = torch.where(swap, nt_b, ns_b)
    t = torch.where(swap, ns_b, nt_b)
    d = torch.where(swap, -d, d)
    f3 = torch.where(swap[..., 0], -a2, a1)
    v = torch.linalg.cross(d, u)
    v = v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    w = torch.linalg.cross(u, v)
    f2 = (v * t).sum(-1)
    f1 = torch.atan2((w * t).sum(-1), (u * t).sum(-1))
    return f1, f2, f3, dist


def _histograms(f1, f2, f3, mask) -> torch.Tensor:
    """Per-row 3 x 11-bin histograms (percent) of masked pair features (M, K) -> (M, 33)."""
    m = f1.shape[0]
    b1 = ((f1 + np.pi) * (NUM_BINS / (2 * np.pi))).long().clamp(0, NUM_BINS - 1)
    b2 = ((f2 + 1.0) * (0.5 * NUM_BINS)).long().clamp(0, NUM_BINS - 1)
    b3 = ((f3 + 1.0) * (0.5 * NUM_BINS)).long().clamp(0, NUM_BINS - 1)
    rows = torch.arange(m)[:, None] * DIM
    weights = mask.float().flatten()
    hist = torch.zeros(m * DIM)
    for offset, b in ((0, b1), (NUM_BINS, b2), (2 * NUM_BINS, b3)):
        hist += torch.bincount((rows + offset + b).flatten(), weights=weights, minlength=m * DIM)
    hist = hist.view(m, DIM)
    return hist * (100.0 / mask.sum(dim=1).clamp(min=1)[:, None])


def _spfh(points, normals, surface_p, surface_n, idx, n_surface):
    """SPFH (M, 33) of points (M, 3) against their padded surface neighbours idx (M, K)."""
    f1, f2, f3, dist = _pair_features(points[:, None], normals[:, None], surface_p[idx], surface_n[idx])
    mask = (idx < n_surface) & (dist > 1e-6)  # padding and the point itself carry no pair
    return _histograms(f1, f2, f3, mask), dist, mask


def fpfh(queries: np.ndarray, query_normals: np.ndarray, surface: np.ndarray,
         surface_normals: np.ndarray, radius: float, max_neighbors: int = 64,
         surface_tree: cKDTree | None = None, queries_are_surface: bool = False) -> np.ndarray:
    """FPFH descriptors (M, 33) float32 of `queries` over a search `surface` within `radius`.

    queries (M, 3), query_normals (M, 3), surface (N, 3), surface_normals (N, 3). Each of the three
    histograms sums to 100. `queries_are_surface` skips the second neighbour search.
    """
    tree = surface_tree if surface_tree is not None else cKDTree(surface)
    n = len(surface)
    pad = torch.zeros(1, 3)
    sp = torch.cat([torch.from_numpy(surface).float(), pad])  # (N + 1, 3)
    sn = torch.cat([torch.from_numpy(surface_normals).float(), pad])
    q_idx_np = radius_neighbors(tree, queries, radius, max_neighbors)  # (M, K)
    q_idx = torch.from_numpy(q_idx_np)
    if queries_are_surface:
        own, dist, mask = _spfh(sp[:n], sn[:n], sp, sn, q_idx, n)
        spfh_surface = torch.cat([own, torch.zeros(1, DIM)])
    else:
        qp = torch.from_numpy(queries).float()
        qn = torch.from_numpy(query_normals).float()
        own, dist, mask = _spfh(qp, qn, sp, sn, q_idx, n)
        needed = np.unique(q_idx_np[q_idx_np < n])
        s_idx = torch.from_numpy(radius_neighbors(tree, surface[needed], radius, max_neighbors))
        needed_t = torch.from_numpy(needed)
        spfh_needed, _, _ = _spfh(sp[needed_t], sn[needed_t], sp, sn, s_idx, n)
        spfh_surface = torch.zeros(n + 1, DIM)
        spfh_surface[needed_t] = spfh_needed
    w = torch.where(mask, 1.0 / dist.clamp(min=1e-6), torch.zeros_like(dist))  # (M, K)
    agg = torch.einsum("mk,mkd->md", w, spfh_surface[q_idx]) / mask.sum(1).clamp(min=1)[:, None]
    out = (own + agg).view(-1, 3, NUM_BINS)
    out = out * (100.0 / out.sum(-1, keepdim=True).clamp(min=1e-12))
    return out.view(-1, DIM).numpy()
