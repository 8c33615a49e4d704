"""dipr_replay: register the point clouds of a rosbag2 offline (see `cli` for the command line).

options  ReplayOptions (the switches, each default once) and their checks
engine   Replay: the bag through register_node's ROS-free frontend, finalised whatever stops it
outputs  the output folder and its writers (poses, bag, pairs.jsonl, ground truth, summary)
metrics  RRE / RTE / RR per pair, ATE / RPE of the trajectory
summary  summary.json
plot     trajectory.png: top view, error over time, exit stages over time
table    the printed report
cli      argument parser and main
"""

from ...io.reporting import Progress
from .cli import build_parser, main, options_from_args
from .engine import Replay, replay
from .options import MODES, ReplayOptions
from .outputs import OUTPUT_FILES
from .table import format_table

__all__ = [
    "MODES",
    "OUTPUT_FILES",
    "Progress",
    "Replay",
    "ReplayOptions",
    "build_parser",
    "format_table",
    "main",
    "options_from_args",
    "replay",
]
