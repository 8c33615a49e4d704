"""Typed configuration: dataclasses, named presets from config/*.yaml, validation at the boundary."""

from __future__ import annotations

import copy
import dataclasses
import os
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .config_fields import INT64_MAX, _is_number, from_dict, setting
from .errors import ConfigError

PRESETS = ("kitti", "3dmatch", "3dlomatch")
KEYFRAME_POLICIES = ("distance", "angle", "always")
REFINEMENTS = ("none", "icp")


def config_field(key: str) -> dataclasses.Field:
    """The field of dotted config key `key` (e.g. 'odometry.keyframe_distance'): its metadata
    holds lo, hi, lo_open, choices and doc."""
    cls = DiprConfig
    *path, name = key.split(".")
    for part in path:
        cls = typing.get_type_hints(cls)[part]
    return next(f for f in dataclasses.fields(cls) if f.name == name)


# The defaults below are the `kitti` preset (config/kitti.yaml only names it): paper values unless
# a comment says otherwise; the training-free matcher's values were chosen by measurement. The
# other presets (config/3dmatch.yaml, config/3dlomatch.yaml) override what differs.


@dataclass
class PyramidConfig:
    """Deeper Sampling voxel pyramid."""

    voxel_size: float = setting(
        0.3,
        lo=0.0,
        lo_open=True,  # 6 levels: 0.3 ... 9.6 m
        doc="level-0 voxel (m); each level doubles it",
        resolution=True,
    )
    num_levels: int = setting(6, lo=3, hi=8, doc="pyramid depth (KITTI 6, 3DMatch 5)")
    base_radius: float = setting(4.25, lo=0.0, lo_open=True, doc="neighbour radius in voxels of the level")
    neighbor_limits: list = setting([65, 63, 70, 74, 69, 58], doc="max neighbours per level")
    fine_level: int = setting(2, lo=0, hi=7, doc="level whose points form the patches (paper: 2)")
    max_points: int = setting(0, lo=0, doc="random subsample of level 0 beyond this count (0 = off)")
    # keyframe clouds of 3-5k points (another SLAM system's) are ~1 m apart: at the fixed lengths
    # their normals and features have no neighbours (simulated OS1-64 keyframes, campus: 7.6 m
    # off after 15 m; scaled 1.3-2x: 3-7 cm). Dense scans (spacing 0.02-0.1 m) are not scaled.
    spacing_voxels: float = setting(
        0.5,
        lo=0.0,
        hi=100.0,
        doc="consecutive mode: the level-0 voxel is at least this many times the first scan's median "
        "point spacing; a sparser scan scales every resolution length up by the ratio (0 = fixed lengths)",
    )


@dataclass
class FPFHConfig:
    """Training-free matcher: FPFH at fine points, pooled FPFH at nodes."""

    normal_level: int = setting(1, lo=0, hi=7, doc="pyramid level used to estimate normals")
    normal_radius: float = setting(
        1.2, lo=0.0, lo_open=True, doc="normal estimation radius (m)", resolution=True
    )
    feature_radius: float = setting(4.8, lo=0.0, lo_open=True, doc="FPFH support radius (m)", resolution=True)
    max_neighbors: int = setting(64, lo=4, hi=512, doc="neighbours per FPFH histogram")
    # dual-normalised exp(-d^2 / T) on unit Hellinger-FPFH node descriptors
    coarse_temperature: float = setting(
        0.03, lo=0.0, lo_open=True, doc="node similarity exp(-d^2 / T) on unit descriptors"
    )
    fine_temperature: float = setting(
        0.01, lo=0.0, lo_open=True, doc="dual-softmax temperature of patch point scores"
    )


@dataclass
class MatcherConfig:
    """Which descriptors feed the basic matching module."""

    name: str = setting("fpfh", choices=("fpfh", "learned"), doc="matcher (fpfh = training-free)")
    # empty = the checkpoint shipped for the preset (dipr_ros/weights)
    weights: str = setting("", doc="checkpoint of the learned matcher (weights-only torch file)")
    fpfh: FPFHConfig = field(default_factory=FPFHConfig)


@dataclass
class MatchingConfig:
    """Coarse node matching and point-to-node patches."""

    # paper 256 (learned); FPFH node matching needs more hypotheses (sim RR 99 % vs 97 %)
    num_correspondences: int = setting(512, lo=1, hi=4096, doc="global top-k node correspondences")
    points_per_patch: int = setting(64, lo=4, hi=512, doc="K fine points per node patch")
    dual_normalization: bool = setting(True, doc="dual normalisation of node scores")


@dataclass
class LGRConfig:
    """Local-to-Global Registration."""

    topk: int = setting(2, lo=1, hi=16, doc="mutual top-k inside each patch pair")
    score_threshold: float = setting(0.01, lo=0.0, hi=1.0, doc="minimum point-match score")
    # paper 0.6 (learned); = the fine voxel for FPFH
    acceptance_radius: float = setting(1.2, lo=0.0, lo_open=True, doc="inlier radius (m)", resolution=True)
    min_local_correspondences: int = setting(
        3, lo=3, hi=8192, doc="correspondences for a patch hypothesis (at most points_per_patch x topk)"
    )
    num_refinement_steps: int = setting(5, lo=0, hi=50, doc="re-weighted global Procrustes steps")
    # paper 1 (the hypothesis with the most inliers, then refined); refining the best 64 first
    # registers far pairs (real KITTI-raw 14-15 m apart, acceptance off: 7 of 7 against 1)
    refined_hypotheses: int = setting(
        64, lo=1, hi=4096, doc="hypotheses refined before the one with the most inliers is kept"
    )
    first_refinement_radius: float = setting(
        2.0, lo=1.0, hi=10.0, doc="the first refinement step's inliers lie within this many acceptance radii"
    )


@dataclass
class ClassifierConfig:
    """SC Classifier: global exit threshold N_g and local stop thresholds N_l^i."""

    enabled: bool = setting(True, doc="early exit on; off runs every local stage")
    metric: str = setting("sc", choices=("sc", "inlier_ratio"), doc="exit metric")
    sc_distance: float = setting(
        0.3, lo=0.0, lo_open=True, doc="hard SC length tolerance (m)", resolution=True
    )
    max_correspondences: int = setting(1000, lo=10, hi=10000, doc="cap on correspondences scored")
    # paper 30; the authors' code 150: below it the sim pairs that failed at the global stage
    # (SC 55-82) go on to local stages
    global_threshold: float = setting(150.0, doc="N_g: exit after the global stage at or above this")
    # paper {10, 0, -10}; a 4th for the 0-4 ablation
    local_thresholds: list = setting([10, 0, -10, -20], doc="N_l^i: stop when the score drops more")


@dataclass
class RefinedNodesConfig:
    """Refined Nodes: adaptive DBSCAN, centroids, neighbourhood augmentation."""

    method: str = setting("dbscan", choices=("dbscan", "random", "average"), doc="node selection")
    eps: list = setting([3.0, 3.0, 3.0, 3.0], doc="DBSCAN radius per local iteration (m)", resolution=True)
    min_pts: int = setting(5, lo=1, doc="DBSCAN density threshold")
    max_adapt_steps: int = setting(10, lo=0, hi=100, doc="bound on the adaptive eps / minPts loop")
    augment_radius: float = setting(
        0.25, lo=0.0, lo_open=True, doc="initial augmentation radius (m)", resolution=True
    )
    augment_growth: float = setting(1.1, lo=1.0, lo_open=True, doc="radius growth per step")
    max_nodes: int = setting(256, lo=1, hi=4096, doc="cap on refined nodes")
    min_nodes: int = setting(5, lo=1, hi=4096, doc="stop the local loop below this many nodes")


@dataclass
class ICPConfig:
    """Point-to-plane ICP of an accepted pair result (pipeline.refine), seeded by its transform."""

    # 0.5: pair refinement on by default; 0.3 costs 2.4x the time (0.22 against 0.09 s a real
    # KITTI-raw pair) for the same pose to 1-2 cm
    voxel_size: float = setting(0.5, lo=0.0, lo_open=True, doc="ICP voxel (m)", resolution=True)
    max_correspondence_distance: float = setting(
        1.0, lo=0.0, lo_open=True, doc="max pair distance (m)", resolution=True
    )
    max_iterations: int = setting(30, lo=1, hi=500, doc="Gauss-Newton iterations")
    normal_radius: float = setting(
        1.0, lo=0.0, lo_open=True, doc="normal radius on the target (m)", resolution=True
    )
    convergence: float = setting(1e-5, lo=0.0, lo_open=True, doc="stop when the update is below this")


@dataclass
class AcceptanceConfig:
    """Checks a registration must pass to be reported as a success (calibrated per preset:
    benchmarks/bench_acceptance.py)."""

    min_inlier_ratio: float = setting(0.0, lo=0.0, hi=1.0, doc="inliers / correspondences of the kept stage")
    # off: it falls with the separation and with the point counts (far pairs right at 0.027-0.06,
    # a small cloud of another place above 0.28); min_sc_ratio replaces it
    min_sc_fraction: float = setting(
        0.0, lo=0.0, hi=1.0, doc="SC score of the kept stage / fine points of the smaller cloud"
    )
    # over 16 LiDARs (simulated and real), scenes and 1-30 m between the scans: right results
    # score >= 0.076, wrong ones with overlap >= 0.45 <= 0.055 (RESULTS.md, acceptance across
    # sensors); it does not grow with the clouds' point counts
    min_sc_ratio: float = setting(
        0.065, lo=0.0, hi=1.0, doc="SC score of the kept stage / min(correspondences, classifier cap)"
    )
    # over the same LiDAR pairs and simulated scans of other streets: right results >= 0.597 (but
    # for pairs of the real Livox keyframe bag, 0.27-0.6), wrong ones with SC ratio >= 0.065 <= 0.558
    min_overlap: float = setting(
        0.57, lo=0.0, hi=1.0, doc="fraction of source fine points near a target one after alignment"
    )
    overlap_radius: float = setting(
        1.2,
        lo=0.0,
        lo_open=True,  # the fine voxel
        doc="distance of an overlapping point (m)",
        resolution=True,
    )
    # right >= 0.25; a corridor 0.002, a tunnel 0.0003
    min_constraint: float = setting(
        0.05, lo=0.0, hi=1.0, doc="weakest / strongest translational constraint of the overlap"
    )


@dataclass
class PriorConfig:
    """A motion prior (predicted T_target_source) restricting coarse matching, gated by a check."""

    # the local map refines the estimate: 64 node pairs suffice (RPE equal, 128 costs +15 %)
    num_correspondences: int = setting(64, lo=1, hi=4096, doc="node correspondences under a prior")
    node_radius: float = setting(
        12.0,
        lo=0.0,
        lo_open=True,
        doc="node pairs farther apart than this under the prior are not matched (m)",
        resolution=True,
    )
    # else the global stage runs; real KITTI-raw steps score 0.15-0.27
    min_sc_fraction: float = setting(
        0.065, lo=0.0, hi=1.0, doc="SC score / fine points the prior stage needs to be accepted"
    )
    max_translation: float = setting(
        0.5,
        lo=0.0,
        lo_open=True,
        doc="largest accepted distance from the prediction (m)",
        resolution=True,
    )
    max_rotation_deg: float = setting(
        2.0, lo=0.0, lo_open=True, doc="largest accepted rotation from the prediction (deg)"
    )


@dataclass
class LocalMapConfig:
    """Consecutive mode: refinement of each DIPR estimate against a map of the last keyframes."""

    enabled: bool = setting(True, doc="point-to-plane ICP against the local map after DIPR")
    voxel_size: float = setting(
        0.6, lo=0.0, lo_open=True, doc="map voxel: one point and normal each (m)", resolution=True
    )
    map_level: int = setting(1, lo=0, hi=7, doc="pyramid level of the keyframe points put in the map")
    source_level: int = setting(2, lo=0, hi=7, doc="pyramid level of the scan points registered to the map")
    normal_radius: float = setting(
        1.2,
        lo=0.0,
        lo_open=True,
        doc="normal estimation radius of map points (m)",
        resolution=True,
    )
    max_range: float = setting(
        100.0, lo=0.0, lo_open=True, doc="map points farther from the sensor are dropped (m)"
    )
    max_keyframes: int = setting(20, lo=1, hi=100000, doc="points inserted more keyframes ago are dropped")
    max_points: int = setting(300000, lo=100, doc="map size bound (the oldest points go first)")
    max_iterations: int = setting(15, lo=1, hi=500, doc="Gauss-Newton iterations")
    search_iterations: int = setting(
        60,
        lo=1,
        hi=2000,
        doc="Gauss-Newton iterations of the wide search that retries a failed step from a "
        "prediction (it starts farther from the answer than a refinement; odometry.recovery_*)",
    )
    convergence: float = setting(1e-3, lo=0.0, lo_open=True, doc="stop when the update is below this")
    initial_threshold: float = setting(
        0.9,
        lo=0.0,
        lo_open=True,
        doc="correspondence distance until deviations are known (m)",
        resolution=True,
    )
    min_threshold: float = setting(
        0.1, lo=0.0, lo_open=True, doc="lower bound of the adaptive distance (m)", resolution=True
    )
    max_correction: float = setting(
        0.5,
        lo=0.0,
        lo_open=True,
        doc="a refinement moving the DIPR estimate more is rejected (m)",
        resolution=True,
    )
    max_correction_deg: float = setting(
        2.0, lo=0.0, lo_open=True, doc="a refinement turning the DIPR estimate more is rejected (deg)"
    )
    min_overlap: float = setting(0.0, lo=0.0, hi=1.0, doc="fraction of scan points that need a map neighbour")


@dataclass
class OdometryConfig:
    """Consecutive mode: scan-to-keyframe odometry."""

    keyframe_policy: str = setting(
        "distance",
        choices=KEYFRAME_POLICIES,
        doc="new keyframe when moved / turned enough (distance), turned "
        "(angle), or every registered scan (always)",
    )
    keyframe_distance: float = setting(1.0, lo=0.0, hi=1000.0, doc="keyframe distance (m)")
    keyframe_angle_deg: float = setting(10.0, lo=0.0, hi=180.0, doc="keyframe angle (deg)")
    motion_prior: bool = setting(True, doc="constant-velocity prediction as a gated prior")
    deskew: bool = setting(True, doc="deskew scans that carry per-point time by the constant velocity")
    max_speed: float = setting(
        70.0, lo=0.0, lo_open=True, doc="a step implying a faster motion is retried, then rejected (m/s)"
    )
    max_turn_rate_deg: float = setting(
        180.0, lo=0.0, lo_open=True, doc="a step implying a faster turn is retried, then rejected (deg/s)"
    )
    max_failures: int = setting(
        3,
        lo=1,
        hi=1000,
        doc="steps in a row that fail every retry before the odometry re-anchors on the current "
        "scan at the predicted pose (a 'tracking lost' event)",
    )
    recovery_threshold: float = setting(
        2.0,
        lo=0.0,
        lo_open=True,
        doc="correspondence distance (m) of the local map search that retries a failed step from "
        "the constant-velocity prediction (at least the refinement's adaptive one; it bounds the "
        "prediction error it can recover)",
        resolution=True,
    )
    recovery_min_overlap: float = setting(
        0.5,
        lo=0.0,
        hi=1.0,
        doc="fraction of scan points with a map match that a pose found by that search needs",
    )
    local_map: LocalMapConfig = field(default_factory=LocalMapConfig)


@dataclass
class PipelineConfig:
    """Dynamic iteration and run-time options."""

    max_local_iterations: int = setting(2, lo=0, hi=8, doc="local stages after the global one")
    # icp: the pair pose no longer depends on where the voxel grids fall (real KITTI-raw pairs
    # shifted by up to 150 m: <= 0.1 cm against 10-27 cm unrefined; test_pipeline.py)
    refine: str = setting(
        "icp",
        choices=REFINEMENTS,
        doc="final refinement of an accepted result (consecutive mode: the local map refines instead)",
    )
    device: str = setting("cpu", choices=("cpu", "cuda", "auto"), doc="torch device for dense stages")
    threads: int = setting(1, lo=0, hi=1024, doc="CPU threads of torch and KD-tree queries (0 = all cores)")
    seed: int = setting(0, lo=0, hi=INT64_MAX, doc="seed of every random choice")
    min_inliers: int = setting(6, lo=3, doc="fewer inliers in the kept stage = failed")
    min_points: int = setting(32, lo=4, doc="fewer fine points in a cloud = input error")
    max_extent: float = setting(
        2000.0, lo=0.0, lo_open=True, doc="a cloud wider than this (m) is an input error (wrong units?)"
    )
    max_memory_mb: float = setting(4096.0, lo=1.0, doc="bound on the working memory one call may need (MiB)")


@dataclass
class DiprConfig:
    """The whole configuration of one registration setup (the defaults: preset `kitti`)."""

    name: str = setting("kitti", doc="preset name")
    benchmark: str = setting(
        "KITTI", choices=("KITTI", "3DMatch", "3DLoMatch", "LiDAR"), doc="success rule used by evaluations"
    )
    pyramid: PyramidConfig = field(default_factory=PyramidConfig)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    lgr: LGRConfig = field(default_factory=LGRConfig)
    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    refined_nodes: RefinedNodesConfig = field(default_factory=RefinedNodesConfig)
    icp: ICPConfig = field(default_factory=ICPConfig)
    acceptance: AcceptanceConfig = field(default_factory=AcceptanceConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)

    def to_dict(self) -> dict:
        """Plain nested dict (YAML/JSON-serialisable)."""
        return dataclasses.asdict(self)

    def validate(self) -> "DiprConfig":
        """Cross-field checks; returns self or raises ConfigError naming the key."""
        p = self.pyramid
        if len(p.neighbor_limits) != p.num_levels:
            raise ConfigError(
                f"pyramid.neighbor_limits: {len(p.neighbor_limits)} values for "
                f"pyramid.num_levels = {p.num_levels}; expected one per level"
            )
        if any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in p.neighbor_limits):
            raise ConfigError("pyramid.neighbor_limits: expected positive integers")
        if not p.fine_level < p.num_levels - 1:
            raise ConfigError(
                f"pyramid.fine_level = {p.fine_level}: must be below the last "
                f"level ({p.num_levels - 1}), which holds the coarse nodes"
            )
        f = self.matcher.fpfh
        if f.normal_level >= p.num_levels:
            raise ConfigError(
                f"matcher.fpfh.normal_level = {f.normal_level}: pyramid has {p.num_levels} levels"
            )
        it = self.pipeline.max_local_iterations
        if len(self.refined_nodes.eps) < it:
            raise ConfigError(
                f"refined_nodes.eps: {len(self.refined_nodes.eps)} values, "
                f"pipeline.max_local_iterations = {it} needs at least {it}"
            )
        if not all(_is_number(e) and 0 < e < float("inf") for e in self.refined_nodes.eps):
            raise ConfigError(
                f"refined_nodes.eps: {self.refined_nodes.eps}: expected finite positive numbers"
            )
        if len(self.classifier.local_thresholds) < it:
            raise ConfigError(
                f"classifier.local_thresholds: {len(self.classifier.local_thresholds)}"
                f" values, pipeline.max_local_iterations = {it} needs at least {it}"
            )
        if not all(_is_number(e) and abs(e) < float("inf") for e in self.classifier.local_thresholds):
            raise ConfigError(
                f"classifier.local_thresholds: {self.classifier.local_thresholds}: expected finite numbers"
            )
        return self


def merge(base: dict, over: dict) -> dict:
    """`base` with `over` merged in (nested mappings key by key; a copy, neither is changed)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def dotted_to_nested(overrides: dict) -> dict:
    """{"a.b": 1} -> {"a": {"b": 1}} (keys without a dot stay as they are)."""
    nested: dict = {}
    for key, value in overrides.items():
        parts = key.split(".")
        cur = nested
        for p in parts[:-1]:
            cur = cur.setdefault(p, {})
        cur[parts[-1]] = value
    return nested


def config_dirs() -> list[Path]:
    """Where preset YAML files are looked up, in order."""
    dirs = []
    env = os.environ.get("DIPR_CONFIG_DIR")
    if env:
        dirs.append(Path(env))
    dirs.append(Path(__file__).resolve().parents[2] / "config")  # source checkout
    try:  # colcon / ament install
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory("dipr_ros")) / "config")
    except Exception:  # ament is optional for the core
        pass
    dirs.append(Path(sys.prefix) / "share" / "dipr_ros" / "config")
    return dirs


def preset_path(name: str) -> Path:
    """Path of preset `name`'s YAML file."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset '{name}'; expected one of {list(PRESETS)}")
    for d in config_dirs():
        p = d / f"{name}.yaml"
        if p.is_file():
            return p
    raise ConfigError(f"preset file {name}.yaml not found in {[str(d) for d in config_dirs()]}")


def load_yaml(path: str | os.PathLike) -> dict:
    """Read a YAML mapping, with errors that name the file."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


BASE_KEY = "base"  # a preset file's key naming the preset (or YAML path) it overlays


def load_preset_file(path: str | os.PathLike, _seen: tuple = ()) -> dict:
    """The settings of a preset YAML file: its `base` (a preset name, or a YAML path relative to
    the file) first, then the file's own values merged over it. Values neither sets are the
    dataclass defaults (preset kitti)."""
    path = Path(path)
    if path.resolve() in _seen:
        chain = " -> ".join(str(p) for p in _seen + (path.resolve(),))
        raise ConfigError(f"{path}: '{BASE_KEY}' chain loops ({chain})")
    data = load_yaml(path)
    base = data.pop(BASE_KEY, None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(
            f"{path}: '{BASE_KEY}': expected a preset name ({list(PRESETS)}) or a .yaml path, got {base!r}"
        )
    base_path = preset_path(base) if base in PRESETS else path.parent / base
    return merge(load_preset_file(base_path, _seen + (path.resolve(),)), data)


def load_config(
    preset: str | os.PathLike | dict | DiprConfig = "kitti", overrides: dict | None = None
) -> DiprConfig:
    """A validated DiprConfig from a preset name, a YAML path, a dict or a config.

    `overrides` is a nested dict or dotted keys ({"pipeline.max_local_iterations": 0}). What a
    source leaves out takes the dataclass defaults (preset kitti).
    """
    if isinstance(preset, DiprConfig):
        data = preset.to_dict()
    elif isinstance(preset, dict):
        data = preset
    elif str(preset) in PRESETS:
        data = load_preset_file(preset_path(str(preset)))
    elif Path(preset).suffix in (".yaml", ".yml"):
        data = load_preset_file(preset)
    else:
        raise ConfigError(f"unknown preset '{preset}'; expected one of {list(PRESETS)} or a .yaml file")
    if overrides:
        data = merge(data, dotted_to_nested(overrides))
    return from_dict(DiprConfig, data).validate()
