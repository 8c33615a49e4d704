"""A cloud made ready for registration once: Deeper Sampling pyramid, descriptors and coarse nodes
with their patches. `DiprPipeline.prepare` builds one; `register` accepts it as source or target, so
an odometry keyframe or a fixed target (a map) is described once, not on every call."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .config import DiprConfig, ICPConfig
from .errors import InputError
from .matchers import CloudFeatures, Matcher, Nodes
from .matching import point_to_node_partition
from .ops import as_points, finite_points, voxel_grid
from .pyramid import Pyramid
from .refine import IcpTarget, icp_target


def settings_key(cfg: DiprConfig, device: torch.device) -> tuple:
    """What a prepared cloud depends on: two pipelines with equal keys can share prepared clouds."""
    return (dataclasses.astuple(cfg.pyramid), dataclasses.astuple(cfg.matcher),
            cfg.matching.points_per_patch, cfg.pipeline.min_points, cfg.pipeline.seed, str(device))


@dataclass
class PreparedCloud:
    """One cloud ready to be registered, as source or target, any number of times."""
    points: np.ndarray  # (N, 3) float64 finite input points (after the pyramid.max_points cap)
    pyramid: Pyramid
    features: CloudFeatures  # fine points and descriptors, coarse nodes (pipeline device)
    nodes: Nodes  # the coarse nodes with their patches of fine points
    counts: dict  # input, finite, fine, nodes
    degenerate: str  # why the cloud cannot constrain a rigid transform, or ''
    timings: dict  # seconds spent preparing: pyramid, features, nodes
    key: tuple  # settings_key of the pipeline that prepared it
    _icp: dict = field(default_factory=dict, repr=False)  # ICP voxels / target per ICP setting

    def icp_points(self, cfg: ICPConfig) -> np.ndarray:
        """Level-0 points voxelised for ICP (cached per voxel size)."""
        key = ("points", cfg.voxel_size)
        if key not in self._icp:
            self._icp[key] = voxel_grid(self.pyramid.points[0], cfg.voxel_size)
        return self._icp[key]

    def icp_target(self, cfg: ICPConfig) -> IcpTarget:
        """This cloud as an ICP target: voxels, KD-tree and normals (cached per setting)."""
        key = ("target", cfg.voxel_size, cfg.normal_radius)
        if key not in self._icp:
            self._icp[key] = icp_target(self.pyramid.points[0], cfg)
        return self._icp[key]


def clean_points(points, name: str, cfg: DiprConfig, counts: dict) -> np.ndarray:
    """Finite float64 (N, 3) points, randomly capped at pyramid.max_points; InputError if none."""
    arr = as_points(points, name)
    counts["input"] = len(arr)
    arr = finite_points(arr)
    counts["finite"] = len(arr)
    if len(arr) == 0:
        raise InputError(f"{name}: no finite points (input had {counts['input']} rows)")
    cap = cfg.pyramid.max_points
    if cap and len(arr) > cap:
        rng = np.random.default_rng(cfg.pipeline.seed)
        arr = arr[np.sort(rng.choice(len(arr), size=cap, replace=False))]
    return arr


def build_pyramid(points: np.ndarray, name: str, cfg: DiprConfig, counts: dict) -> Pyramid:
    """The Deeper Sampling pyramid, or InputError when it is too small for the preset."""
    pyr = Pyramid(points, cfg.pyramid)
    fine = len(pyr.points[cfg.pyramid.fine_level])
    counts["fine"] = fine
    counts["nodes"] = len(pyr.points[-1])
    if fine < cfg.pipeline.min_points:
        raise InputError(f"{name}: {fine} points at pyramid level {cfg.pyramid.fine_level} "
                         f"(voxel {pyr.voxel_size(cfg.pyramid.fine_level):.3g} m) from "
                         f"{len(points)} finite input points; at least "
                         f"{cfg.pipeline.min_points} needed (pipeline.min_points). The "
                         f"cloud is too small or too sparse for preset '{cfg.name}'.")
    if len(pyr.points[-1]) < 2:
        raise InputError(f"{name}: the cloud spans fewer than 2 coarse nodes "
                         f"(voxel {pyr.voxel_size(pyr.num_levels - 1):.3g} m); it is too "
                         f"small in extent for preset '{cfg.name}'")
    return pyr


def degeneracy(pyr: Pyramid, fine_level: int) -> str:
    """Why the fine level cannot constrain a rigid transform (all on one plane / line), or ''."""
    fine = pyr.points[fine_level]
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(np.cov(fine.T)), 0.0, None))  # ascending std devs
    tol = 0.25 * pyr.voxel_size(fine_level)
    if sv[1] < tol:
        return f"degenerate geometry: the points lie (nearly) on a line (std {sv[1]:.3g} m across)"
    if sv[0] < tol:
        return (f"degenerate geometry: the points lie (nearly) on one plane (std {sv[0]:.3g} m "
                f"off it); no rigid transform can be trusted")
    return ""


def make_nodes(cloud: CloudFeatures, points: torch.Tensor, points_per_patch: int,
               fine_index: torch.Tensor | None = None) -> Nodes:
    """Nodes at `points` (M, 3) with their patches of the cloud's fine points."""
    masks, knn_idx, knn_masks = point_to_node_partition(cloud.fine_points, points, points_per_patch)
    return Nodes(points, fine_index, masks, knn_idx, knn_masks)


def prepare_cloud(points, name: str, cfg: DiprConfig, matcher: Matcher, key: tuple,
                  sync=lambda: None) -> PreparedCloud:
    """Steps: clean points -> pyramid -> degeneracy -> descriptors -> coarse nodes and patches."""
    counts: dict = {}
    timings: dict = {}
    t = time.perf_counter()
    # 1. finite points, capped
    arr = clean_points(points, name, cfg, counts)
    # 2. Deeper Sampling pyramid
    pyr = build_pyramid(arr, name, cfg, counts)
    reason = degeneracy(pyr, cfg.pyramid.fine_level)
    timings["pyramid"] = time.perf_counter() - t
    if reason:  # nothing to describe: register() reports the failure
        return PreparedCloud(arr, pyr, None, None, counts, reason, timings, key)
    # 3. descriptors of the fine points (and the matcher's node features)
    t = time.perf_counter()
    feats = matcher.describe(pyr)
    sync()
    timings["features"] = time.perf_counter() - t
    # 4. the coarse nodes with their patches
    t = time.perf_counter()
    nodes = make_nodes(feats, feats.node_points, cfg.matching.points_per_patch)
    timings["nodes"] = time.perf_counter() - t
    return PreparedCloud(arr, pyr, feats, nodes, counts, "", timings, key)
