"""Typed configuration of the learned DIPR network (backbone, encoders, matching head, losses).

A checkpoint carries its NetworkConfig as a plain dict; `network_preset` gives the paper's
KITTI / 3DMatch configurations and the GeoTransformer baselines.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from ..core.config import DiprConfig, PyramidConfig, from_dict, load_config, setting
from ..core.errors import ConfigError

DEEPER_SAMPLING_LEVELS = 1  # the level Deeper Sampling adds below the encoder's first (level 0)
NETWORK_PRESETS = (
    "kitti",
    "3dmatch",
    "geotransformer-kitti",
    "geotransformer-3dmatch",
    "kitti-small",
    "geotransformer-kitti-small",
    "3dmatch-small",
    "geotransformer-3dmatch-small",
)


@dataclass
class BackboneConfig:
    """KPConv encoder / decoder over the voxel pyramid."""

    deeper_sampling: bool = setting(
        True, doc="DIPR: encoder starts on level 1 (else level 0, GeoTransformer)"
    )
    num_levels: int = setting(
        PyramidConfig.num_levels, lo=2, hi=8, doc="pyramid depth; must equal pyramid.num_levels"
    )
    voxel_size: float = setting(
        PyramidConfig.voxel_size, lo=0.0, lo_open=True, doc="level-0 voxel (m); must equal pyramid.voxel_size"
    )
    base_radius: float = setting(
        PyramidConfig.base_radius, lo=0.0, lo_open=True, doc="KPConv radius in voxels; = pyramid.base_radius"
    )
    base_sigma: float = setting(2.0, lo=0.0, lo_open=True, doc="KPConv influence extent in voxels")
    fine_level: int = setting(PyramidConfig.fine_level, lo=0, hi=7, doc="decoder output level (patch points)")
    input_dim: int = setting(1, lo=1, doc="input feature width (ones)")
    init_dim: int = setting(64, lo=1, doc="width of the first KPConv; doubles per stage")
    output_dim: int = setting(256, lo=1, doc="fine feature width")
    group_norm: int = setting(32, lo=1, doc="GroupNorm groups")

    @property
    def start_level(self) -> int:
        """Pyramid level of the first encoder stage."""
        return DEEPER_SAMPLING_LEVELS if self.deeper_sampling else 0

    @property
    def num_stages(self) -> int:
        return self.num_levels - self.start_level

    @property
    def stage_dims(self) -> list[int]:
        """Output width of each encoder stage (init_dim x 2, x 4, ...)."""
        return [self.init_dim * 2 ** (s + 1) for s in range(self.num_stages)]

    @property
    def coarse_dim(self) -> int:
        """Width of the coarse node features (last level)."""
        return self.stage_dims[-1]

    @property
    def fine_stage(self) -> int:
        return self.fine_level - self.start_level


@dataclass
class EncoderConfig:
    """Geometric Transformer encoders (global stage and local stages)."""

    hidden_dim: int = setting(128, lo=1, doc="transformer width (KITTI 128, 3DMatch 256)")
    output_dim: int = setting(256, lo=1, doc="node descriptor width")
    num_heads: int = setting(4, lo=1, doc="attention heads")
    blocks: list = setting(["self", "cross"] * 3, doc="attention block sequence")
    sigma_d: float = setting(4.8, lo=0.0, lo_open=True, doc="distance scale of the global encoder (m)")
    local_sigma_d: float = setting(
        4.8, lo=0.0, lo_open=True, doc="distance scale of the local encoder (m); unused with shared_encoder"
    )
    sigma_a: float = setting(15.0, lo=0.0, lo_open=True, doc="angle scale (degrees)")
    angle_k: int = setting(3, lo=1, doc="nearest nodes of the triplet angles")
    dropout: float = setting(0.0, lo=0.0, hi=1.0, doc="attention / FFN dropout")
    shared_encoder: bool = setting(False, doc="ablation: local stages reuse the global transformer")
    local_stages: bool = setting(True, doc="build the local encoder (False: GeoTransformer, global only)")


@dataclass
class HeadConfig:
    """Point matching head."""

    sinkhorn_iterations: int = setting(100, lo=1, hi=1000, doc="log-domain Sinkhorn iterations")


@dataclass
class LossConfig:
    """Training losses: overlap-aware circle loss (nodes) + point matching NLL (patches)."""

    positive_overlap: float = setting(0.1, lo=0.0, hi=1.0, doc="patch pairs above this overlap are positive")
    pos_margin: float = setting(0.1, lo=0.0, doc="positive margin Delta_p")
    neg_margin: float = setting(1.4, lo=0.0, doc="negative margin Delta_n")
    pos_optimal: float = setting(0.1, lo=0.0, doc="positive optimum of the circle weights")
    neg_optimal: float = setting(1.4, lo=0.0, doc="negative optimum of the circle weights")
    log_scale: float = setting(40.0, lo=0.0, lo_open=True, doc="circle loss scale (KITTI 40, 3DMatch 24)")
    positive_radius: float = setting(0.6, lo=0.0, lo_open=True, doc="point match / patch overlap radius (m)")
    num_node_samples: int = setting(128, lo=1, doc="GT node pairs sampled for the point loss")
    fine_weight: float = setting(1.0, lo=0.0, doc="lambda of L_coarse + lambda L_fine")


@dataclass
class NetworkConfig:
    """The whole learned network."""

    name: str = setting("kitti", doc="preset this configuration came from")
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def to_dict(self) -> dict:
        """Plain nested dict (checkpoint / YAML / JSON)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "NetworkConfig":
        """Validated config from a nested dict; unknown keys and bad values raise ConfigError."""
        return from_dict(cls, data).validate()

    def validate(self) -> "NetworkConfig":
        """Cross-field checks; returns self or raises ConfigError naming the key."""
        b, e = self.backbone, self.encoder
        if b.num_stages < 2:
            raise ConfigError(
                f"backbone.num_levels = {b.num_levels}: the encoder needs at least 2 "
                f"stages from level {b.start_level}"
            )
        if not b.start_level <= b.fine_level < b.num_levels - 1:
            raise ConfigError(
                f"backbone.fine_level = {b.fine_level}: must be in "
                f"[{b.start_level}, {b.num_levels - 2}] (encoder start .. last level - 1)"
            )
        g = b.group_norm
        widths = {b.init_dim} | set(b.stage_dims) | {d // 4 for d in b.stage_dims}
        bad = sorted(w for w in widths if w % g or w < g)
        if bad:
            raise ConfigError(
                f"backbone.group_norm = {g}: does not divide the widths {bad} "
                f"(init_dim {b.init_dim}, stage widths {b.stage_dims} and their quarters)"
            )
        if e.hidden_dim % e.num_heads:
            raise ConfigError(
                f"encoder.hidden_dim = {e.hidden_dim} is not divisible by encoder.num_heads = {e.num_heads}"
            )
        if e.hidden_dim % 2:
            raise ConfigError(f"encoder.hidden_dim = {e.hidden_dim}: must be even (sinusoidal embedding)")
        if not e.blocks or any(x not in ("self", "cross") for x in e.blocks):
            raise ConfigError(f"encoder.blocks = {e.blocks}: expected a non-empty list of 'self' / 'cross'")
        return self


def network_preset(name: str) -> NetworkConfig:
    """The paper's network for `name` (kitti, 3dmatch) or the GeoTransformer baseline.

    '-small' variants keep the architecture and the pyramid but use 1/4 of the widths (init_dim 16,
    transformer 64, descriptors 128, fine features 64) and 20 Sinkhorn iterations (100 took half of
    a CPU training step): the size that trains on a CPU here.
    """
    if name not in NETWORK_PRESETS:
        raise ConfigError(f"unknown network preset '{name}'; expected one of {list(NETWORK_PRESETS)}")
    small = name.endswith("-small")
    if small:
        net = network_preset(name[: -len("-small")])
        b, e = net.backbone, net.encoder
        b.init_dim, b.output_dim, b.group_norm = 16, 64, 8
        e.hidden_dim, e.output_dim = 64, 128
        net.head.sinkhorn_iterations = 20
        net.name = name
        return net.validate()
    outdoor = name.endswith("kitti")
    deeper = not name.startswith("geotransformer")
    backbone = preset_backbone("kitti" if outdoor else "3dmatch", deeper)
    if outdoor:
        encoder = EncoderConfig(hidden_dim=128, sigma_d=4.8, local_sigma_d=4.8, local_stages=deeper)
        loss = LossConfig(log_scale=40.0, positive_radius=0.6)
    else:
        encoder = EncoderConfig(hidden_dim=256, sigma_d=0.2, local_sigma_d=0.2, local_stages=deeper)
        loss = LossConfig(log_scale=24.0, positive_radius=0.05)
    return NetworkConfig(
        name=name, backbone=backbone, encoder=encoder, head=HeadConfig(), loss=loss
    ).validate()


def preset_backbone(preset: str, deeper_sampling: bool = True) -> BackboneConfig:
    """The backbone over pipeline preset `preset`'s pyramid; without Deeper Sampling (the
    GeoTransformer layout) the pyramid lacks the Deeper Sampling level: one level fewer, the
    patches one level lower."""
    p = load_config(preset).pyramid
    dropped = 0 if deeper_sampling else DEEPER_SAMPLING_LEVELS
    return BackboneConfig(
        deeper_sampling=deeper_sampling,
        num_levels=p.num_levels - dropped,
        voxel_size=p.voxel_size,
        base_radius=p.base_radius,
        fine_level=p.fine_level - dropped,
    )


def check_compatible(net: NetworkConfig, cfg: DiprConfig) -> None:
    """Raise ConfigError when the pipeline's pyramid differs from the one the network was built on."""
    p, b = cfg.pyramid, net.backbone
    problems = []
    if p.num_levels != b.num_levels:
        problems.append(f"pyramid.num_levels {p.num_levels} != network {b.num_levels}")
    if not math.isclose(p.voxel_size, b.voxel_size, rel_tol=1e-6):
        problems.append(f"pyramid.voxel_size {p.voxel_size} != network {b.voxel_size}")
    if not math.isclose(p.base_radius, b.base_radius, rel_tol=1e-6):
        problems.append(f"pyramid.base_radius {p.base_radius} != network {b.base_radius}")
    if p.fine_level != b.fine_level:
        problems.append(f"pyramid.fine_level {p.fine_level} != network {b.fine_level}")
    if problems:
        raise ConfigError(
            f"the network (preset '{net.name}') was built for another pyramid than "
            f"config '{cfg.name}': " + "; ".join(problems)
        )


def pipeline_overrides(net: NetworkConfig, cfg: DiprConfig) -> dict:
    """Dotted pipeline overrides that make `cfg` fit the network: pyramid depth / fine level (the
    GeoTransformer layouts have one level fewer) and no local stages without a local encoder."""
    b, p = net.backbone, cfg.pyramid
    ov = {
        "pyramid.voxel_size": b.voxel_size,
        "pyramid.num_levels": b.num_levels,
        "pyramid.base_radius": b.base_radius,
        "pyramid.fine_level": b.fine_level,
    }
    limits = list(p.neighbor_limits)
    if len(limits) != b.num_levels:
        ov["pyramid.neighbor_limits"] = (limits + [limits[-1]] * b.num_levels)[: b.num_levels]
    if not net.encoder.local_stages:
        ov["pipeline.max_local_iterations"] = 0
    return ov
