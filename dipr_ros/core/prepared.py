"""A cloud made ready for registration once: Deeper Sampling pyramid, descriptors and coarse nodes
with their patches. `DiprPipeline.prepare` builds one; `register` accepts it as source or target, so
an odometry keyframe or a fixed target (a map) is described once, not on every call."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numba
import numpy as np
import torch

from .config import DiprConfig, ICPConfig
from .errors import InputError
from .matchers import CloudFeatures, Matcher, Nodes
from .matchers.fpfh import DIM, QUERY_CHUNK
from .matching import point_to_node_partition
from .ops import as_points, estimate_normals, finite_points
from .pyramid import Pyramid
from .refine import IcpTarget, anchored_voxel_grid, icp_target


def settings_key(cfg: DiprConfig, device: torch.device) -> tuple:
    """What a prepared cloud depends on: two pipelines with equal keys can share prepared clouds."""
    return (
        dataclasses.astuple(cfg.pyramid),
        dataclasses.astuple(cfg.matcher),
        cfg.matching.points_per_patch,
        cfg.pipeline.min_points,
        cfg.pipeline.seed,
        str(device),
    )


@dataclass
class PreparedCloud:
    """One cloud ready to be registered, as source or target, any number of times.

    Everything but `points` is in centred coordinates: the cloud's frame shifted by -`origin`.
    """

    points: np.ndarray  # (N, 3) float64 finite input points (after the pyramid.max_points cap)
    origin: np.ndarray  # (3,) float64 offset subtracted from the points before anything else
    pyramid: Pyramid
    features: CloudFeatures  # fine points and descriptors, coarse nodes (pipeline device)
    nodes: Nodes  # the coarse nodes with their patches of fine points
    counts: dict  # input, finite, fine, nodes
    degenerate: str  # why the cloud cannot constrain a rigid transform, or ''
    timings: dict  # seconds spent preparing: pyramid, features, nodes
    key: tuple  # settings_key of the pipeline that prepared it
    warnings: list = field(default_factory=list)  # what the caller should know (e.g. float32 input)
    _icp: dict = field(default_factory=dict, repr=False)  # cached: ICP voxels / targets, normals
    # what a motion-dependent step (deskewing) started from, to redo it with newer motion: e.g.
    # {'points': (N, 3), 'times': (N,), 'velocity': (6,) or None}
    raw: dict | None = field(default=None, repr=False)

    def fine_normals(self, cfg: DiprConfig) -> np.ndarray:
        """(N_f, 3) normals of the fine points (the matcher's, else estimated once and cached)."""
        if "fine_normals" not in self._icp:
            given = self.features.extra.get("fine_normals") if self.features is not None else None
            if given is None:
                f, level = cfg.matcher.fpfh, cfg.matcher.fpfh.normal_level
                given, _ = estimate_normals(
                    self.pyramid.points[level],
                    self.pyramid.tree(level),
                    self.pyramid.points[cfg.pyramid.fine_level],
                    f.normal_radius,
                    viewpoint=self.pyramid.viewpoint,
                )
            self._icp["fine_normals"] = given
        return self._icp["fine_normals"]

    def level_points(self, level: int) -> np.ndarray:
        """Points of pyramid `level` in the cloud's own frame (float64)."""
        return self.pyramid.points[level] + self.origin

    def icp_points(self, cfg: ICPConfig) -> np.ndarray:
        """The input points (centred) voxelised for ICP on a grid anchored at their mean, cached
        per voxel size: they do not depend on where the cloud's frame puts the grid, nor does the
        refined pose (the pyramid's levels do: the unrefined pose moves by 5-25 cm when the same
        clouds are shifted)."""
        key = ("points", cfg.voxel_size)
        if key not in self._icp:
            self._icp[key] = anchored_voxel_grid(self.points - self.origin, cfg.voxel_size)
        return self._icp[key]

    def icp_target(self, cfg: ICPConfig) -> IcpTarget:
        """This cloud as an ICP target: icp_points, KD-tree and normals (cached per setting)."""
        key = ("target", cfg.voxel_size, cfg.normal_radius)
        if key not in self._icp:
            self._icp[key] = icp_target(self.icp_points(cfg), cfg, voxelised=True)
        return self._icp[key]


MIB = float(1 << 20)


@numba.njit(cache=True, nogil=True)
def column_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis minimum and maximum (3,), (3,) of non-empty (N, 3) points, in one pass."""
    lo, hi = points[0].copy(), points[0].copy()
    for i in range(1, len(points)):
        for d in range(3):
            lo[d], hi[d] = min(lo[d], points[i, d]), max(hi[d], points[i, d])
    return lo, hi


def reach_of(bounds: tuple[np.ndarray, np.ndarray]) -> float:
    """The largest absolute coordinate within `bounds` (column_bounds)."""
    return float(np.abs(np.concatenate(bounds)).max())


def float32_warning(dtype, reach: float, name: str, cfg: DiprConfig) -> str:
    """A warning when float32 input is too coarse at `reach` (m from the origin), or ''."""
    if dtype != np.float32:
        return ""
    resolution = float(np.spacing(np.float32(reach)))
    if resolution <= 0.01 * cfg.pyramid.voxel_size:
        return ""
    return (
        f"{name}: float32 coordinates up to {reach:.3g} m have a resolution of {resolution:.3g} m "
        f"(> 1 % of the {cfg.pyramid.voxel_size:g} m voxel); pass float64 points, or points in a "
        f"local frame"
    )


CENTRE_RESOLUTION = 1e-4  # clouds whose float32 resolution is coarser (in voxels) are centred


def cloud_origin(points: np.ndarray, reach: float, cfg: DiprConfig) -> np.ndarray:
    """The offset (3,) the cloud is centred by before the float32 stages (`reach`: its largest
    absolute coordinate).

    Zero for a cloud that float32 resolves to CENTRE_RESOLUTION voxels where it lies (sensor
    frames: nothing changes); otherwise (georeferenced, map frames) its mean, rounded down to a
    multiple of the coarsest voxel so that the pyramid keeps the voxel grid of the cloud's frame.
    """
    if float(np.spacing(np.float32(reach))) <= CENTRE_RESOLUTION * cfg.pyramid.voxel_size:
        return np.zeros(3)
    coarsest = cfg.pyramid.voxel_size * 2.0 ** (cfg.pyramid.num_levels - 1)
    mean = np.array([points[:, d].mean() for d in range(3)])
    return np.floor(mean / coarsest) * coarsest


def check_extent(bounds: tuple[np.ndarray, np.ndarray], name: str, cfg: DiprConfig) -> None:
    """InputError when the cloud is wider than pipeline.max_extent (usually a unit problem)."""
    span = float((bounds[1] - bounds[0]).max())
    limit = cfg.pipeline.max_extent
    if span > limit:
        hint = " (millimetres? divide by 1000)" if span / 1000.0 <= limit else ""
        raise InputError(
            f"{name}: the cloud spans {span:.4g} m, more than pipeline.max_extent = "
            f"{limit:g} m for preset '{cfg.name}'; are the points in metres{hint}?"
        )


def check_memory(need_mib: float, what: str, name: str, cfg: DiprConfig) -> None:
    """InputError when a step would need more working memory than pipeline.max_memory_mb."""
    if need_mib > cfg.pipeline.max_memory_mb:
        raise InputError(
            f"{name}: {what} would need about {need_mib:.0f} MiB, more than "
            f"pipeline.max_memory_mb = {cfg.pipeline.max_memory_mb:g}; the cloud is too large "
            f"or too dense for preset '{cfg.name}' (subsample it, or set pyramid.max_points)"
        )


def clean_points(
    points, name: str, cfg: DiprConfig, counts: dict
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Finite float64 (N, 3) points, randomly capped at pyramid.max_points, and their
    column_bounds; InputError if none."""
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
    bounds = column_bounds(arr)
    check_extent(bounds, name, cfg)
    check_memory(len(arr) * 200 / MIB, f"the pyramid of {len(arr)} points", name, cfg)
    return arr, bounds


def build_pyramid(
    points: np.ndarray, origin: np.ndarray, name: str, cfg: DiprConfig, counts: dict
) -> Pyramid:
    """The Deeper Sampling pyramid of the centred points, or InputError when it is too small (or
    too large) for the preset."""
    pyr = Pyramid(points - origin, cfg.pyramid, origin)
    fine = len(pyr.points[cfg.pyramid.fine_level])
    counts["fine"] = fine
    counts["nodes"] = len(pyr.points[-1])
    if fine < cfg.pipeline.min_points:
        raise InputError(
            f"{name}: {fine} points at pyramid level {cfg.pyramid.fine_level} "
            f"(voxel {pyr.voxel_size(cfg.pyramid.fine_level):.3g} m) from "
            f"{len(points)} finite input points; at least "
            f"{cfg.pipeline.min_points} needed (pipeline.min_points). The "
            f"cloud is too small or too sparse for preset '{cfg.name}'."
        )
    if len(pyr.points[-1]) < 2:
        raise InputError(
            f"{name}: the cloud spans fewer than 2 coarse nodes "
            f"(voxel {pyr.voxel_size(pyr.num_levels - 1):.3g} m); it is too "
            f"small in extent for preset '{cfg.name}'"
        )
    nb = cfg.matcher.fpfh.max_neighbors
    chunk = min(fine, QUERY_CHUNK) * nb * 160  # pair features of one block of queries
    kept = fine * (nb * 24 + DIM * 4 * 4 + cfg.matching.points_per_patch * 16)  # pairs, descriptors
    check_memory((chunk + kept) / MIB, f"describing {fine} fine points", name, cfg)
    return pyr


def degeneracy(pyr: Pyramid, fine_level: int) -> str:
    """Why the fine level cannot constrain a rigid transform (all on one plane / line), or ''."""
    fine = pyr.points[fine_level]
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(np.cov(fine.T)), 0.0, None))  # ascending std devs
    tol = 0.25 * pyr.voxel_size(fine_level)
    if sv[1] < tol:
        return f"degenerate geometry: the points lie (nearly) on a line (std {sv[1]:.3g} m across)"
    if sv[0] < tol:
        return (
            f"degenerate geometry: the points lie (nearly) on one plane (std {sv[0]:.3g} m "
            f"off it); no rigid transform can be trusted"
        )
    return ""


def make_nodes(
    cloud: CloudFeatures, points: torch.Tensor, points_per_patch: int, fine_index: torch.Tensor | None = None
) -> Nodes:
    """Nodes at `points` (M, 3) with their patches of the cloud's fine points."""
    masks, knn_idx, knn_masks = point_to_node_partition(cloud.fine_points, points, points_per_patch)
    return Nodes(points, fine_index, masks, knn_idx, knn_masks)


def prepare_cloud(
    points, name: str, cfg: DiprConfig, matcher: Matcher, key: tuple, sync=lambda: None
) -> PreparedCloud:
    """Steps: clean, centred points -> pyramid -> degeneracy -> descriptors -> coarse nodes."""
    counts: dict = {}
    timings: dict = {}
    t = time.perf_counter()
    # 1. finite points, capped, of a plausible extent; centred in float64
    arr, bounds = clean_points(points, name, cfg, counts)
    reach = reach_of(bounds)
    warning = float32_warning(np.asarray(points).dtype, reach, name, cfg)
    origin = cloud_origin(arr, reach, cfg)
    # 2. Deeper Sampling pyramid
    pyr = build_pyramid(arr, origin, name, cfg, counts)
    reason = degeneracy(pyr, cfg.pyramid.fine_level)
    timings["pyramid"] = time.perf_counter() - t
    warnings = [warning] if warning else []
    if reason:  # nothing to describe: register() reports the failure
        return PreparedCloud(arr, origin, pyr, None, None, counts, reason, timings, key, warnings)
    # 3. descriptors of the fine points (and the matcher's node features)
    t = time.perf_counter()
    feats = matcher.describe(pyr)
    sync()
    timings["features"] = time.perf_counter() - t
    # 4. the coarse nodes with their patches
    t = time.perf_counter()
    nodes = make_nodes(feats, feats.node_points, cfg.matching.points_per_patch)
    timings["nodes"] = time.perf_counter() - t
    return PreparedCloud(arr, origin, pyr, feats, nodes, counts, "", timings, key, warnings)
