"""register_node's parameters: one table (type, default, range or choices, read-only, description)
and their validation. ROS-free: the node turns each `Param` into a ParameterDescriptor.

Validation happens twice: at start (every value) and on every set (the changed values merged
with the current ones); both return a reason instead of raising so that the node can say why.

Importing this module does not import torch (`register_node --help` prints the table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..core.config import PRESETS, config_field
from ..core.config_fields import field_default
from ..core.diagnostics import LATE_STAGE_WARN, MIN_INLIERS_WARN
from ..core.errors import DiprError
from ..core.overrides import overrides_from_switches, parse_overrides
from ..io.map_file import MapFileError, check_map_path
from ..io.sync import PAIR_POLICIES, SYNC_BUFFER, SYNC_SLOP_S

MODES = ("consecutive", "pair")
EXTRINSIC_LENGTHS = {6: "x, y, z, roll, pitch, yaw (m, rad)", 7: "x, y, z, qx, qy, qz, qw"}


@dataclass(frozen=True)
class Param:
    """One declared parameter."""

    name: str
    default: Any  # its type is the parameter's type; a list is an array of `item_type`
    description: str
    lo: float | None = None  # inclusive range (IntegerRange / FloatingPointRange)
    hi: float | None = None
    choices: tuple | None = None  # allowed strings (checked by the set-parameters callback)
    read_only: bool = False  # a change needs a restart
    pipeline: bool = False  # a change rebuilds the DiprPipeline
    item_type: type = str  # arrays: str (STRING_ARRAY) or float (DOUBLE_ARRAY)
    config: str = ""  # the dotted config key whose default, range and choices it has


def config_param(name: str, key: str, description: str, **kwargs) -> Param:
    """A parameter with the default, range and choices of config field `key` (the one source)."""
    f = config_field(key)
    meta = {k: f.metadata[k] for k in ("lo", "hi", "choices")}
    return Param(name, field_default(f), description, **{**meta, **kwargs}, config=key)


PARAMS: tuple[Param, ...] = (
    Param(
        "mode",
        MODES[0],
        "consecutive: scan-to-keyframe odometry on `points`; pair: "
        "register `source_points` into `target_points`",
        choices=MODES,
        read_only=True,
    ),
    Param(
        "preset",
        field_default(config_field("name")),
        f"DIPR preset: one of {list(PRESETS)} or a path to a preset YAML",
        read_only=True,
        pipeline=True,
    ),
    config_param(
        "matcher",
        "matcher.name",
        "matcher of the pipeline (fpfh: training-free; learned: "
        "the shipped network, or matcher.weights=PATH in overrides)",
        read_only=True,
        pipeline=True,
    ),
    config_param(
        "device",
        "pipeline.device",
        "torch device of the dense stages (cpu, cuda, auto)",
        read_only=True,
        pipeline=True,
    ),
    Param(
        "overrides",
        [],
        "extra pipeline settings as 'dotted.key=yaml-value' strings, e.g. "
        "['lgr.acceptance_radius=1.0'] (empty strings are ignored)",
        read_only=True,
        pipeline=True,
    ),
    Param(
        "max_local_iterations",
        -1,
        "local stages after the global one (-1: the preset's value)",
        lo=-1,
        hi=config_field("pipeline.max_local_iterations").metadata["hi"],
        pipeline=True,
    ),
    config_param(
        "classifier_enabled",
        "classifier.enabled",
        "SC Classifier early exit; false runs every local stage",
        pipeline=True,
    ),
    config_param(
        "refine",
        "pipeline.refine",
        "final refinement of a pair result: none or icp (point-to-plane); consecutive mode: "
        "the local map refines",
        pipeline=True,
    ),
    Param(
        "queue_size",
        1,
        "bounded queue between the callbacks and the worker; when full the oldest entry is dropped (counted)",
        lo=1,
        hi=100,
        read_only=True,
    ),
    config_param(
        "threads",
        "pipeline.threads",
        "CPU threads of torch and the KD-tree queries (0 = "
        "all cores); set before torch starts its thread pool",
        read_only=True,
        pipeline=True,
    ),
    Param(
        "prefetch",
        True,
        "decode and prepare the next cloud on a second thread while one is "
        "registered (uses a second core when clouds arrive faster than they are processed)",
        read_only=True,
    ),
    Param(
        "warm_up",
        True,
        "at start, run a small synthetic drive through every stage once (about "
        "0.5-1 s; about 7 s on the first start after an install, which compiles the core's "
        "loops) so that the first scans are not slowed by first-call costs",
        read_only=True,
    ),
    Param(
        "sync_slop",
        SYNC_SLOP_S,
        "pair mode, pair_policy stamp: largest source/target stamp difference (s)",
        lo=0.0,
        hi=10.0,
    ),
    Param(
        "pair_policy",
        PAIR_POLICIES[0],
        "pair mode: 'stamp' (pair by header stamp within "
        "sync_slop) or 'latest_target' (every source against the newest target, e.g. a map)",
        choices=PAIR_POLICIES,
        read_only=True,
    ),
    Param(
        "sync_buffer",
        SYNC_BUFFER,
        "pair mode: unmatched clouds kept per side while waiting for a "
        "partner (oldest dropped, counted as sync_drops)",
        lo=1,
        hi=1000,
        read_only=True,
    ),
    config_param(
        "keyframe_policy",
        "odometry.keyframe_policy",
        "consecutive mode: new keyframe when "
        "moved >= keyframe_distance or turned >= keyframe_angle_deg (distance), when turned "
        "(angle), or every registered scan (always)",
    ),
    config_param(
        "keyframe_distance", "odometry.keyframe_distance", "consecutive mode: keyframe distance (m)"
    ),
    config_param(
        "keyframe_angle_deg", "odometry.keyframe_angle_deg", "consecutive mode: keyframe angle (deg)"
    ),
    Param("odom_frame", "odom", "consecutive mode: frame_id of pose / odometry / path / TF"),
    Param(
        "base_frame",
        "",
        "consecutive mode: the robot's base frame (REP 105): pose, odometry "
        "and TF are odom_frame -> base_frame ('' = the sensor frame itself)",
    ),
    Param("sensor_frame", "", "consecutive mode: the clouds' frame ('' = their header.frame_id)"),
    Param(
        "base_to_sensor",
        [],
        "consecutive mode: base_frame -> sensor frame when TF has none: "
        "[x, y, z, roll, pitch, yaw] (m, rad) or [x, y, z, qx, qy, qz, qw] ([] = TF only)",
        item_type=float,
    ),
    Param(
        "tf_timeout",
        1.0,
        "consecutive mode: how long a scan waits for the base_frame -> "
        "sensor transform from TF (s; found once, then cached)",
        lo=0.0,
        hi=60.0,
    ),
    Param(
        "path_max_length", 1000, "consecutive mode: poses kept in `path` (oldest dropped)", lo=1, hi=1000000
    ),
    Param(
        "publish_tf",
        True,
        "consecutive mode: broadcast odom_frame -> base frame on /tf "
        "(with tf2_ros, else tf2_msgs; with neither, logged once)",
    ),
    Param(
        "publish_clouds",
        True,
        "consecutive mode: publish the registered (deskewed) scan on `registered_scan` (its "
        "sensor frame and stamp) and the local map on `local_map` (odom_frame, transient local)",
    ),
    Param(
        "scan_period",
        0.0,
        "consecutive mode: least time between two `registered_scan` messages (s of the scans' "
        "stamps; 0 = every scan)",
        lo=0.0,
        hi=3600.0,
    ),
    Param(
        "map_period",
        1.0,
        "consecutive mode: least time between two `local_map` messages (s of the scans' "
        "stamps; 0 = every scan)",
        lo=0.0,
        hi=3600.0,
    ),
    # off by default: inserting a 118k-point scan at 0.1 m costs the worker about 60 ms, more
    # than a registration
    Param(
        "keep_map",
        False,
        "consecutive mode: keep every registered scan in a voxel map of odom_frame for "
        "`~/save_map` (a new trajectory starts a new map; false frees it)",
    ),
    Param(
        "map_path",
        "map.ply",
        "consecutive mode: the file `~/save_map` writes (.ply or .pcd; relative to the node's "
        "working directory)",
    ),
    Param(
        "map_voxel",
        0.1,
        "consecutive mode: the kept map's voxel, one point each (m)",
        lo=0.001,
        hi=100.0,
        read_only=True,
    ),
    Param(
        "map_max_points",
        2_000_000,
        "consecutive mode: bounded memory: the voxel doubles when the kept map would hold more points",
        lo=1,
        hi=1_000_000_000,
        read_only=True,
    ),
    Param(
        "max_stamp_gap",
        1.0,
        "input stamps: WARN when a stream's stamp jumps forward by more "
        "than this (s); a consecutive-mode scan more than this older than its keyframe resets "
        "the odometry (0 = neither)",
        lo=0.0,
        hi=86400.0,
    ),
    Param(
        "shutdown_timeout",
        5.0,
        "SIGINT / SIGTERM: the longest wait for the job in progress before the node exits anyway (s)",
        lo=0.1,
        hi=600.0,
    ),
    Param(
        "min_inliers_warn",
        MIN_INLIERS_WARN,
        "diagnostics: WARN below this many inliers in the kept stage",
        lo=0,
        hi=1000000,
    ),
    Param(
        "late_stage_warn",
        LATE_STAGE_WARN,
        "diagnostics: WARN when more stages than this ran (exited late)",
        lo=1,
        hi=9,
    ),
)

BY_NAME = {p.name: p for p in PARAMS}
DEFAULTS = {p.name: p.default for p in PARAMS}


def pipeline_overrides(values: dict) -> dict:
    """Dotted DiprPipeline overrides of the node parameters (raises DiprError on a bad entry)."""
    extra = [s for s in (values.get("overrides") or []) if str(s).strip()]
    mli = int(values["max_local_iterations"])
    ov = overrides_from_switches(
        matcher=values["matcher"],
        device=values["device"],
        max_iterations=None if mli < 0 else mli,
        no_classifier=not values["classifier_enabled"],
        refine=values["refine"],
        source="overrides",
    )
    ov["pipeline.threads"] = int(values["threads"])
    ov.update(parse_overrides(extra, "overrides"))
    return ov


def check_value(name: str, value) -> str:
    """Why `value` is not acceptable for parameter `name`, or ''."""
    p = BY_NAME.get(name)
    if p is None:
        return ""  # not ours (use_sim_time, qos overrides, ...)
    if isinstance(p.default, bool):
        if not isinstance(value, bool):
            return f"{name}: expected true/false, got {value!r}"
    elif isinstance(p.default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{name}: expected an integer, got {value!r}"
    elif isinstance(p.default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
            return f"{name}: expected a number, got {value!r}"
    elif isinstance(p.default, str):
        if not isinstance(value, str):
            return f"{name}: expected a string, got {value!r}"
    elif isinstance(p.default, list):
        if value is None:
            return ""
        if not isinstance(value, (list, tuple)) or not all(_is_item(v, p.item_type) for v in value):
            what = "strings" if p.item_type is str else "numbers"
            return f"{name}: expected a list of {what}, got {value!r}"
    if p.choices is not None and value not in p.choices:
        return f"{name}: {value!r} is not one of {list(p.choices)}"
    if p.lo is not None and value < p.lo or p.hi is not None and value > p.hi:
        return f"{name}: {value!r} is out of range [{p.lo}, {p.hi}]"
    if name == "odom_frame" and not value.strip():
        return "odom_frame: must not be empty"
    if name == "base_to_sensor":
        return extrinsic_problem(value)
    if name == "map_path":
        try:
            check_map_path(value)
        except MapFileError as exc:
            return f"map_path: {exc}"
    if name == "preset" and value not in PRESETS and not str(value).endswith((".yaml", ".yml")):
        return f"preset: {value!r} is neither one of {list(PRESETS)} nor a .yaml path"
    return ""


def _is_item(value, item_type: type) -> bool:
    if item_type is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, item_type)


def extrinsic_problem(values) -> str:
    """Why `values` is not a usable base_to_sensor, or '' (empty: not given)."""
    values = list(values or [])
    if not values:
        return ""
    if len(values) not in EXTRINSIC_LENGTHS:
        expected = " or ".join(f"{n} values ({what})" for n, what in EXTRINSIC_LENGTHS.items())
        return f"base_to_sensor: {len(values)} values given, expected {expected}"
    if not all(math.isfinite(v) for v in values):
        return f"base_to_sensor: {values} has a non-finite value"
    if len(values) == 7 and math.hypot(*values[3:]) < 1e-9:
        return f"base_to_sensor: the quaternion {values[3:]} has zero length"
    return ""


def cross_check(values: dict) -> str:
    """Why these values do not fit together, or ''."""
    if values["base_frame"] and values["base_frame"] == values["odom_frame"]:
        return f"base_frame: {values['base_frame']!r} is also odom_frame; they must differ"
    return ""


def validate(values: dict, build_pipeline=None) -> str:
    """Why this full set of values is not acceptable, or ''.

    With `build_pipeline` (a callable taking (preset, overrides)) the pipeline-affecting values
    are also checked by building the pipeline (cross-field rules such as the preset's per-stage
    lists against max_local_iterations).
    """
    for name in BY_NAME:
        if name not in values:
            return f"{name}: missing"
        reason = check_value(name, values[name])
        if reason:
            return reason
    reason = cross_check(values)
    if reason:
        return reason
    try:
        overrides = pipeline_overrides(values)
        if build_pipeline is not None:
            build_pipeline(values["preset"], overrides)
    except DiprError as exc:
        return str(exc)
    except (OSError, ValueError) as exc:  # e.g. a preset path that cannot be read
        return f"preset {values['preset']!r}: {exc}"
    return ""
