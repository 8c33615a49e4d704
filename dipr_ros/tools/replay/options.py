"""What dipr_replay replays and how: `ReplayOptions` (the command-line switches, each default
once; those it shares with register_node are the node's, dipr_ros.app.settings) and their checks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ...app.clouds import MAP_TOPIC, SCAN_TOPIC
from ...app.settings import DEFAULTS as NODE
from ...app.settings import MODES
from ...core.errors import DiprError
from ...io import trajectory as traj
from ...io.bag_writer import STORAGES
from ...io.map_file import check_map_path
from ...io.readers import GT_FORMATS, GT_TOPIC, TARGET_TOPIC

# register_node's topics in the root namespace
DEFAULT_POSE_TOPIC = "/pose"
DEFAULT_ODOM_TOPIC = "/odometry"
DEFAULT_DIAG_TOPIC = "/diagnostics"
DEFAULT_SCAN_TOPIC = "/" + SCAN_TOPIC
DEFAULT_MAP_TOPIC = "/" + MAP_TOPIC
TF_TOPIC = "/tf"


@dataclass
class ReplayOptions:
    """What to replay and how (the command-line switches)."""

    bag: Path  # a rosbag2, a ROS 1 .bag or a folder of scans (dipr_ros.io.readers)
    topic: str | None  # None: a folder of scans' own topic (a bag needs one)
    out: Path
    target_topic: str | None = None
    mode: str = NODE["mode"]
    preset: str = NODE["preset"]
    overrides: dict = field(default_factory=dict)
    gt_topic: str | None = None
    storage: str = "sqlite3"
    keyframe_policy: str = NODE["keyframe_policy"]
    keyframe_distance: float = NODE["keyframe_distance"]
    keyframe_angle_deg: float = NODE["keyframe_angle_deg"]
    sync_slop: float = NODE["sync_slop"]
    pair_policy: str = NODE["pair_policy"]
    sync_buffer: int = NODE["sync_buffer"]
    odom_frame: str = NODE["odom_frame"]
    sensor_frame: str = NODE["sensor_frame"]
    min_inliers_warn: int = NODE["min_inliers_warn"]
    late_stage_warn: int = NODE["late_stage_warn"]
    node_name: str = "register_node"
    pose_topic: str = DEFAULT_POSE_TOPIC
    odom_topic: str = DEFAULT_ODOM_TOPIC
    diagnostics_topic: str = DEFAULT_DIAG_TOPIC
    gt_max_dt: float = 0.01
    gt_max_gap: float = 1.0
    ate_align: str = "se3"
    max_scans: int = 0
    progress: bool | None = None  # None: when stderr is a terminal
    plot: bool = True
    overwrite: bool = False
    # consecutive mode: read, decode and prepare the next scan on a second thread
    prefetch: bool = NODE["prefetch"]
    # a folder of scans: the stamps (one of them, or a times.txt in / beside the folder)
    rate: float | None = None  # Hz
    times: Path | None = None  # KITTI times.txt (seconds a line)
    target_folder: Path | None = None  # pair mode: the folder of target scans (TARGET_TOPIC)
    # ground truth from a file instead of --gt-topic: KITTI poses (+ calib.txt Tr) or TUM
    gt_file: Path | None = None
    gt_format: str = "auto"
    calib: Path | None = None
    # consecutive mode: the registered scans as one map (.ply / .pcd), one point per voxel of the
    # odometry frame; the voxel doubles whenever the map would hold more than map_max_points
    save_map: Path | None = None
    map_voxel: float = NODE["map_voxel"]  # m
    map_max_points: int = NODE["map_max_points"]
    # consecutive mode: what shows the run in Foxglove / RViz2, in the output bag as register_node
    # publishes it (dipr_ros.app.clouds): the registered scan and the local map, throttled by the
    # scans' stamps (a scan a second, not the node's every one: the bag stays a fraction of the
    # input's size), and the odom -> sensor transforms on /tf that place the scans
    publish_clouds: bool = NODE["publish_clouds"]
    bag_scan_period: float = 1.0  # s
    bag_map_period: float = 5.0  # s
    scan_topic: str = DEFAULT_SCAN_TOPIC
    map_topic: str = DEFAULT_MAP_TOPIC


def check_options(o: ReplayOptions) -> None:
    """DiprError naming the switch when the options do not fit together."""
    if o.target_folder is not None:
        if o.mode != "pair":
            raise DiprError("--target FOLDER is the target folder of --mode pair")
        if o.target_topic and o.target_topic != TARGET_TOPIC:
            raise DiprError("--target FOLDER and --target-topic both give the targets: use one")
        o.target_topic = TARGET_TOPIC
    if o.mode not in MODES:
        raise DiprError(f"--mode {o.mode!r}: expected one of {list(MODES)}")
    if o.mode == "pair":
        if not o.target_topic:
            raise DiprError(
                "--mode pair needs --target-topic (the clouds the --topic clouds are registered into)"
            )
        if o.target_topic == o.topic:
            raise DiprError(
                "--mode pair needs two different topics; to register a topic "
                "against itself scan to scan use --mode consecutive"
            )
    elif o.target_topic:
        raise DiprError("--target-topic is only used with --mode pair")
    if o.gt_file is not None and o.gt_topic and o.gt_topic != GT_TOPIC:
        raise DiprError("--gt FILE and --gt-topic both give the ground truth: use one")
    if o.gt_format not in GT_FORMATS:
        raise DiprError(f"--gt-format {o.gt_format!r}: expected one of {list(GT_FORMATS)}")
    if o.save_map is not None:
        if o.mode != "consecutive":
            raise DiprError("--save-map needs --mode consecutive (a map of the registered scans)")
        check_map_path(o.save_map)
        if not o.map_voxel > 0 or o.map_max_points < 1:
            raise DiprError(
                f"--map-voxel {o.map_voxel!r} / --map-max-points {o.map_max_points!r}: "
                f"expected > 0 m and >= 1"
            )
    if not (o.bag_scan_period >= 0 and o.bag_map_period >= 0):
        raise DiprError(
            f"--bag-scan-period {o.bag_scan_period!r} / --bag-map-period {o.bag_map_period!r}: "
            f"expected >= 0 s"
        )
    if o.storage not in STORAGES:
        raise DiprError(f"--storage {o.storage!r}: expected one of {list(STORAGES)}")
    if o.ate_align not in traj.ALIGNMENTS:
        raise DiprError(f"--ate-align {o.ate_align!r}: expected one of {list(traj.ALIGNMENTS)}")
