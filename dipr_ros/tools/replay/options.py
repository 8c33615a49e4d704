"""What dipr_replay replays and how: `ReplayOptions` (the command-line switches, each default
once) and their checks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ...core.errors import DiprError
from ...io import trajectory as traj
from ...io.bag_writer import STORAGES

MODES = ("consecutive", "pair")
# register_node's topics in the root namespace
DEFAULT_POSE_TOPIC = "/pose"
DEFAULT_ODOM_TOPIC = "/odometry"
DEFAULT_DIAG_TOPIC = "/diagnostics"


@dataclass
class ReplayOptions:
    """What to replay and how (the command-line switches)."""
    bag: Path
    topic: str
    out: Path
    target_topic: str | None = None
    mode: str = "consecutive"
    preset: str = "kitti"
    overrides: dict = field(default_factory=dict)
    gt_topic: str | None = None
    storage: str = "sqlite3"
    keyframe_policy: str = "distance"
    keyframe_distance: float = 1.0
    keyframe_angle_deg: float = 10.0
    sync_slop: float = 0.05
    pair_policy: str = "stamp"
    sync_buffer: int = 10
    odom_frame: str = "odom"
    sensor_frame: str = ""
    min_inliers_warn: int = 30
    late_stage_warn: int = 2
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
    prefetch: bool = True  # consecutive mode: read, decode and prepare the next scan on a second thread


def check_options(o: ReplayOptions) -> None:
    """DiprError naming the switch when the options do not fit together."""
    if o.mode not in MODES:
        raise DiprError(f"--mode {o.mode!r}: expected one of {list(MODES)}")
    if o.mode == "pair":
        if not o.target_topic:
            raise DiprError("--mode pair needs --target-topic (the clouds the --topic clouds "
                            "are registered into)")
        if o.target_topic == o.topic:
            raise DiprError("--mode pair needs two different topics; to register a topic "
                            "against itself scan to scan use --mode consecutive")
    elif o.target_topic:
        raise DiprError("--target-topic is only used with --mode pair")
    if o.storage not in STORAGES:
        raise DiprError(f"--storage {o.storage!r}: expected one of {list(STORAGES)}")
    if o.ate_align not in traj.ALIGNMENTS:
        raise DiprError(f"--ate-align {o.ate_align!r}: expected one of {list(traj.ALIGNMENTS)}")
