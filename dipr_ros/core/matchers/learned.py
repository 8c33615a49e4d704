"""Learned matcher: the DIPR network (KPConv + Geometric Transformer + Sinkhorn) behind the
Matcher interface. Needs trained weights; none ship with the package yet."""

from __future__ import annotations

import os

import torch

from ..config import DiprConfig
from ..errors import ConfigError
from ..pyramid import Pyramid
from .base import CloudFeatures, Matcher, Nodes


class LearnedMatcher(Matcher):
    """Backbone features for fine points and nodes, global / local encoders, Sinkhorn patch scores.

    `weights` is a checkpoint written by dipr_ros.network.checkpoint.save_checkpoint; its pyramid
    (voxel, levels, radius, fine level) must equal the config's.
    """

    name = "learned"

    def __init__(self, cfg: DiprConfig, device: torch.device, weights: str | os.PathLike | None = None):
        if not weights:
            raise ConfigError("the learned matcher needs trained weights: pass weights=<checkpoint .pt> "
                              "written by dipr_ros.network.checkpoint.save_checkpoint. dipr_ros ships no "
                              "trained weights yet; use matcher.name = 'fpfh' (training-free) meanwhile")
        from ...network.checkpoint import load_checkpoint
        net, meta = load_checkpoint(weights, map_location=device)
        self._setup(cfg, device, net, meta)
        self.weights = str(weights)

    @classmethod
    def from_network(cls, cfg: DiprConfig, device: torch.device, network) -> "LearnedMatcher":
        """Matcher around an in-memory network (validation inside a training loop)."""
        self = cls.__new__(cls)
        self._setup(cfg, device, network.to(device), {})
        self.weights = None
        return self

    def _setup(self, cfg, device, net, meta):
        from ...network.config import check_compatible
        check_compatible(net.cfg, cfg)
        if not net.cfg.encoder.local_stages and cfg.pipeline.max_local_iterations > 0:
            raise ConfigError(f"the network (preset '{net.cfg.name}') has no local encoder; set "
                              f"pipeline.max_local_iterations = 0 (is {cfg.pipeline.max_local_iterations})")
        self.cfg, self.device, self.network, self.metadata = cfg, torch.device(device), net, meta

    def describe(self, pyramid: Pyramid) -> CloudFeatures:
        self.network.eval()
        with torch.inference_mode():
            return self.network.cloud_features(pyramid)

    def encode_nodes(self, stage: int, ref: CloudFeatures, src: CloudFeatures, ref_nodes: Nodes,
                     src_nodes: Nodes) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.inference_mode():
            return self.network.encode_nodes(stage, ref, src, ref_nodes, src_nodes)

    def coarse_temperature(self, stage: int) -> float:
        return 1.0

    def patch_scores(self, stage, ref_patch_feats, src_patch_feats, ref_masks, src_masks) -> torch.Tensor:
        with torch.inference_mode():
            log_assign = self.network.match_patches(ref_patch_feats, src_patch_feats, ref_masks, src_masks)
        return log_assign[:, :-1, :-1].exp()  # (C, K, K), 0 where either point is padding
