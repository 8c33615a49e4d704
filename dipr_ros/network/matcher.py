"""Learned matcher: the DIPR network (KPConv + Geometric Transformer + Sinkhorn) behind the
core's Matcher interface, with the checkpoint shipped for a preset or one given by path.

Importing this module registers it with the core as matcher 'learned' (the core imports
dipr_ros.network on the first request for that name)."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..core.config import DiprConfig, load_config
from ..core.errors import ConfigError
from ..core.matchers import CloudFeatures, Matcher, Nodes, register_matcher
from ..core.pyramid import Pyramid
from .checkpoint import load_checkpoint, read_checkpoint
from .config import NetworkConfig, check_compatible, pipeline_overrides

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
# checkpoints shipped with the package, per pipeline preset (trained by the commands in weights/README.md)
SHIPPED_WEIGHTS = {
    "kitti": "kitti_small_sim.pt",
    "3dmatch": "3dmatch_small_sim.pt",
    "3dlomatch": "3dmatch_small_sim.pt",
}


def default_weights(preset: str) -> Path | None:
    """The shipped checkpoint of a preset, or None when the package has none for it."""
    name = SHIPPED_WEIGHTS.get(preset)
    path = WEIGHTS_DIR / name if name else None
    return path if path is not None and path.is_file() else None


def resolve_weights(cfg: DiprConfig) -> str:
    """cfg.matcher.weights, else the preset's shipped checkpoint; ConfigError when there is none."""
    if cfg.matcher.weights:
        return cfg.matcher.weights
    path = default_weights(cfg.name)
    if path is None:
        shipped = sorted(k for k in SHIPPED_WEIGHTS if default_weights(k))
        raise ConfigError(
            f"the learned matcher needs trained weights: preset '{cfg.name}' has no shipped "
            f"checkpoint (shipped: {shipped or 'none'}). Pass matcher.weights=<checkpoint .pt> "
            f"written by dipr_train, or use matcher.name = 'fpfh' (training-free)"
        )
    return str(path)


def adapt_config(cfg: DiprConfig, overrides: dict | None = None) -> DiprConfig:
    """For matcher 'learned': the config with the weights resolved, the settings the checkpoint
    recommends for its matcher (metadata 'pipeline_recommended', e.g. the paper's 256 node
    correspondences) under the caller's `overrides`, and the pyramid / stage count the network was
    built for (a GeoTransformer-layout network has one level fewer)."""
    if cfg.matcher.name != "learned":
        return cfg
    weights = resolve_weights(cfg)
    data = read_checkpoint(weights)
    net = NetworkConfig.from_dict(data["config"])
    recommended = dict(data.get("metadata", {}).get("pipeline_recommended", {}))
    if recommended:
        cfg = load_config(load_config(cfg, recommended), overrides)
    required = pipeline_overrides(net, cfg)
    if cfg.pipeline.max_local_iterations == 0:
        required.pop("pipeline.max_local_iterations", None)
    return load_config(cfg, {**required, "matcher.weights": weights})


class LearnedMatcher(Matcher):
    """Backbone features for fine points and nodes, global / local encoders, Sinkhorn patch scores.

    `weights` is a checkpoint written by dipr_ros.network.checkpoint.save_checkpoint; its pyramid
    (voxel, levels, radius, fine level) must equal the config's.
    """

    name = "learned"

    def __init__(self, cfg: DiprConfig, device: torch.device, weights: str | os.PathLike | None = None):
        weights = weights or resolve_weights(cfg)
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
        check_compatible(net.cfg, cfg)
        if not net.cfg.encoder.local_stages and cfg.pipeline.max_local_iterations > 0:
            raise ConfigError(
                f"the network (preset '{net.cfg.name}') has no local encoder; set "
                f"pipeline.max_local_iterations = 0 (is {cfg.pipeline.max_local_iterations})"
            )
        self.cfg, self.device, self.network, self.metadata = cfg, torch.device(device), net, meta

    def describe(self, pyramid: Pyramid) -> CloudFeatures:
        self.network.eval()
        with torch.inference_mode():
            return self.network.cloud_features(pyramid)

    def encode_nodes(
        self, stage: int, ref: CloudFeatures, src: CloudFeatures, ref_nodes: Nodes, src_nodes: Nodes
    ) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.inference_mode():
            return self.network.encode_nodes(stage, ref, src, ref_nodes, src_nodes)

    def coarse_temperature(self, stage: int) -> float:
        return 1.0

    def patch_scores(self, stage, ref_patch_feats, src_patch_feats, ref_masks, src_masks) -> torch.Tensor:
        with torch.inference_mode():
            log_assign = self.network.match_patches(ref_patch_feats, src_patch_feats, ref_masks, src_masks)
        return log_assign[:, :-1, :-1].exp()  # (C, K, K), 0 where either point is padding


def make_learned_matcher(cfg: DiprConfig, device: torch.device) -> LearnedMatcher:
    """The matcher 'learned' of a config (its matcher.weights, else the preset's shipped ones)."""
    return LearnedMatcher(cfg, device, cfg.matcher.weights)


register_matcher("learned", make_learned_matcher, adapt_config)
