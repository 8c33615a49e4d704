"""Training-free matcher: FPFH at fine points, patch-pooled FPFH at nodes, dual-softmax point scores."""

from __future__ import annotations

import numpy as np
import torch

from ..config import DiprConfig
from ..matching import dual_softmax_scores
from ..ops import estimate_normals
from ..pyramid import Pyramid
from .base import CloudFeatures, Matcher, Nodes
from .fpfh import fpfh


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def hellinger(hist: np.ndarray) -> np.ndarray:
    """Unit Hellinger embedding (N, D) float32 of non-negative histograms: sqrt, then L2-normalise.

    NumPy's correctly rounded sqrt: the same bits in every process and with any thread count.
    """
    h = np.sqrt(np.maximum(np.asarray(hist, dtype=np.float32), np.float32(0.0)))
    norm = np.sqrt((h * h).sum(axis=1, keepdims=True))
    return h / np.maximum(norm, np.float32(1e-12))


class FPFHMatcher(Matcher):
    """Hand-crafted descriptors behind the learned matcher's interface."""

    name = "fpfh"

    def __init__(self, cfg: DiprConfig, device: torch.device):
        self.cfg = cfg
        self.fcfg = cfg.matcher.fpfh
        self.device = device

    def describe(self, pyramid: Pyramid) -> CloudFeatures:
        fine_level = self.cfg.pyramid.fine_level
        normal_level = self.fcfg.normal_level
        support = pyramid.points[normal_level]
        fine = pyramid.points[fine_level]
        n_tree = pyramid.tree(normal_level)
        fine_normals, _ = estimate_normals(
            support, n_tree, fine, self.fcfg.normal_radius, viewpoint=pyramid.viewpoint
        )
        desc = fpfh(
            fine,
            fine_normals,
            fine,
            fine_normals,
            self.fcfg.feature_radius,
            self.fcfg.max_neighbors,
            pyramid.tree(fine_level),
            queries_are_surface=True,
        )
        feats = torch.from_numpy(hellinger(desc))  # (N_f, 33)
        dev = self.device
        return CloudFeatures(
            pyramid=pyramid,
            fine_points=torch.from_numpy(fine).float().to(dev),
            fine_feats=feats.to(dev),
            node_points=torch.from_numpy(pyramid.points[-1]).float().to(dev),
            extra={"fine_normals": fine_normals},
        )

    def _pooled(self, cloud: CloudFeatures, nodes: Nodes) -> torch.Tensor:
        feats = torch.cat([cloud.fine_feats, cloud.fine_feats.new_zeros(1, cloud.fine_feats.shape[1])])
        pooled = (feats[nodes.knn_indices] * nodes.knn_masks[..., None]).sum(1)  # (M, D)
        return _unit(pooled)

    def encode_nodes(self, stage, ref, src, ref_nodes, src_nodes):
        return self._pooled(ref, ref_nodes), self._pooled(src, src_nodes)

    def coarse_temperature(self, stage: int) -> float:
        return self.fcfg.coarse_temperature

    def patch_scores(self, stage, ref_patch_feats, src_patch_feats, ref_masks, src_masks):
        return dual_softmax_scores(
            ref_patch_feats, src_patch_feats, ref_masks, src_masks, self.fcfg.fine_temperature
        )
