"""dipr_replay: register the point clouds of a bag or a scan folder offline (as fast as the CPU allows).

Reads a bag (sqlite3 or mcap, any ROS 2 distro's metadata, or a bare .db3 / .mcap file) with
`rosbags` (also a ROS 1 .bag, or a folder of .bin / .pcd / .ply / .npy scans: dipr_ros.io.readers),
runs each cloud through register_node's own ROS-free frontend (dipr_ros.app.frontend:
ScanOdometry over DiprPipeline in consecutive mode, DiprPipeline on PairMatcher pairs in pair
mode) with the node's parameters, and writes into the output folder:

  poses_tum.txt, poses_kitti.txt (+ poses_times.txt)  estimated poses, TUM and KITTI (evo)
  gt_tum.txt, gt_kitti.txt                            ground truth at the same stamps (--gt-topic)
  bag/                                                rosbag2: /pose, /odometry, /diagnostics,
                                                      /registered_scan, /local_map, /tf (what
                                                      register_node publishes; clouds throttled)
  pairs.jsonl                                         one JSON row per registration (`recovery`:
                                                      a failed step saved by a retry, a re-anchor)
  summary.json                                        counts, rate, exit stages, stage times,
                                                      tracking (recoveries, tracking lost, gaps),
                                                      metrics (RRE/RTE, RR, ATE, RPE), problems
  trajectory.png                                      top view vs ground truth, error and exit
                                                      stage over time (not with --no-plot)
  --save-map MAP.ply|MAP.pcd                          the registered scans as one voxel map

Outputs are written as the replay goes; a damaged bag is processed as far as it is readable and
Ctrl-C (or SIGTERM) finalises everything written so far.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ...core.config import KEYFRAME_POLICIES, PRESETS
from ...core.errors import DiprError
from ...io import trajectory as traj
from ...io.bag_writer import STORAGES
from ...io.output_files import OutputError
from ...io.readers import GT_FORMATS
from ...io.sync import PAIR_POLICIES
from ..pipeline_args import add_pipeline_args, overrides_from_args
from .engine import Replay
from .options import MODES, ReplayOptions
from .outputs import write_json_atomic
from .table import format_table

_DEFAULTS = {f.name: f.default for f in dataclasses.fields(ReplayOptions)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dipr_replay",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split("\n\n")[0].split(": ", 1)[1].strip(),
        epilog="Outputs:"
        + __doc__.split("folder:")[1].split("Outputs are")[0].rstrip()
        + "\n\nExit status: 0 complete, 1 finished with problems (damaged bag, nothing to "
        "register), 2 unusable arguments / bag / topic / output folder, or an output that "
        "could not be written (full disk: the outputs keep what was written before, "
        "summary.json says failed), 130 interrupted (outputs kept).",
    )
    p.add_argument(
        "bag",
        type=Path,
        help="rosbag2 folder (metadata.yaml) or a .db3 / .mcap file, a ROS 1 .bag, or a folder of "
        ".bin / .pcd / .ply / .npy scans",
    )
    add_replay_options(p)
    p.add_argument("--out", type=Path, help="output folder (default ./dipr_replay_<bag name>)")
    p.add_argument("--overwrite", action="store_true", help="replace outputs already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--progress", action="store_true", help="progress bar even when not a terminal")
    p.add_argument("--json", type=Path, help="also write the summary here")
    return p


def add_replay_options(p: argparse.ArgumentParser, topic_required: bool = False, shared: bool = True) -> None:
    """Every switch of a replay but the bag and the command line's own (--out, --overwrite,
    --progress, --no-progress, --json); without `shared`, not --preset and the pipeline group
    either (dipr_batch declares those once, for bags and pair sets)."""
    d = _DEFAULTS
    p.add_argument(
        "--topic",
        required=topic_required,
        help="sensor_msgs/PointCloud2 topic to register (bags; a folder of scans has one)",
    )
    p.add_argument("--target-topic", help="pair mode: the PointCloud2 topic registered into")
    p.add_argument(
        "--mode",
        choices=MODES,
        default=d["mode"],
        help="consecutive: scan-to-keyframe odometry on --topic (default); pair: "
        "each --topic cloud into the --target-topic cloud matched by stamp",
    )
    if shared:
        p.add_argument(
            "--preset",
            default=d["preset"],
            help=f"preset name ({', '.join(PRESETS)}) or a YAML path (default {d['preset']})",
        )
        add_pipeline_args(p, ablations=False)
    p.add_argument(
        "--no-prefetch",
        action="store_true",
        help="consecutive mode: do not prepare the next scan on a second thread",
    )
    p.add_argument(
        "--gt-topic",
        help="ground truth: PoseStamped, PoseWithCovarianceStamped, "
        "Odometry or TransformStamped (world_T_sensor); adds RRE/RTE, RR, ATE, RPE",
    )
    p.add_argument(
        "--gt-max-dt",
        type=float,
        default=d["gt_max_dt"],
        help="GT nearer than this (s) is used as is, else interpolated (default 0.01)",
    )
    p.add_argument(
        "--gt-max-gap",
        type=float,
        default=d["gt_max_gap"],
        help="interpolate GT only between samples at most this far apart (s, default 1)",
    )
    p.add_argument(
        "--ate-align",
        choices=traj.ALIGNMENTS,
        default=d["ate_align"],
        help="ATE alignment: se3 (Horn/Umeyama, default), sim3, origin, none",
    )
    p.add_argument(
        "--storage",
        choices=STORAGES,
        default=d["storage"],
        help="storage of the output bag (default sqlite3)",
    )
    p.add_argument("--keyframe-policy", choices=KEYFRAME_POLICIES, default=d["keyframe_policy"])
    p.add_argument(
        "--keyframe-distance",
        type=float,
        default=d["keyframe_distance"],
        help=f"m (default {d['keyframe_distance']})",
    )
    p.add_argument(
        "--keyframe-angle-deg",
        "--keyframe-angle",
        dest="keyframe_angle_deg",
        type=float,
        default=d["keyframe_angle_deg"],
        help=f"deg (default {d['keyframe_angle_deg']:g})",
    )
    p.add_argument(
        "--sync-slop", type=float, default=d["sync_slop"], help=f"pair mode: s (default {d['sync_slop']:g})"
    )
    p.add_argument("--pair-policy", choices=PAIR_POLICIES, default=d["pair_policy"])
    p.add_argument(
        "--sync-buffer",
        type=int,
        default=d["sync_buffer"],
        help=f"pair mode: unmatched clouds kept per side (default {d['sync_buffer']})",
    )
    p.add_argument("--odom-frame", default=d["odom_frame"], help="frame of the output poses (consecutive)")
    p.add_argument(
        "--sensor-frame",
        default=d["sensor_frame"],
        help="child frame of the odometry ('' = the cloud's frame_id)",
    )
    p.add_argument(
        "--min-inliers-warn",
        type=int,
        default=d["min_inliers_warn"],
        help=f"diagnostics: WARN below this many inliers (default {d['min_inliers_warn']})",
    )
    p.add_argument(
        "--late-stage-warn",
        type=int,
        default=d["late_stage_warn"],
        help=f"diagnostics: WARN when more stages ran (default {d['late_stage_warn']})",
    )
    p.add_argument(
        "--node-name",
        default=d["node_name"],
        help="node name in the diagnostic status name 'dipr_ros: NAME' "
        "(default register_node, as the node in the root namespace)",
    )
    p.add_argument("--pose-topic", default=d["pose_topic"])
    p.add_argument("--odom-topic", default=d["odom_topic"])
    p.add_argument("--diagnostics-topic", default=d["diagnostics_topic"])
    p.add_argument("--max-scans", type=int, default=d["max_scans"], help="stop after N --topic clouds")
    p.add_argument("--no-plot", action="store_true", help="no trajectory.png")
    p.add_argument(
        "--save-map",
        type=Path,
        metavar="MAP.ply|MAP.pcd",
        help="consecutive mode: write the registered scans as one map in the odometry frame",
    )
    p.add_argument(
        "--map-voxel",
        type=float,
        default=d["map_voxel"],
        help="m: one map point per voxel (default %(default)s)",
    )
    p.add_argument(
        "--map-max-points",
        type=int,
        default=d["map_max_points"],
        help="bounded memory: the voxel doubles when the map would hold more (default %(default)s)",
    )
    p.add_argument(
        "--no-clouds",
        dest="publish_clouds",
        action="store_false",
        help="consecutive mode: no /registered_scan, /local_map and /tf in the output bag",
    )
    p.add_argument(
        "--bag-scan-period",
        type=float,
        default=d["bag_scan_period"],
        help="s of stamps between two /registered_scan messages in the bag (0 = every scan; "
        "default %(default)s)",
    )
    p.add_argument(
        "--bag-map-period",
        type=float,
        default=d["bag_map_period"],
        help="s of stamps between two /local_map messages in the bag (default %(default)s)",
    )
    add_reader_options(p)


def add_reader_options(p: argparse.ArgumentParser) -> None:
    """The switches of the inputs besides a rosbag2 (dipr_ros.io.readers)."""
    p.add_argument("--rate", type=float, help="a folder of scans: its rate in Hz (stamps i / rate)")
    p.add_argument(
        "--times",
        type=Path,
        help="a folder of scans: its stamps, a KITTI times.txt (default: one in / beside it)",
    )
    p.add_argument(
        "--target", type=Path, dest="target_folder", help="pair mode on folders: the folder of target scans"
    )
    p.add_argument(
        "--gt", type=Path, dest="gt_file", help="ground truth file: KITTI poses (pose i at scan i) or TUM"
    )
    p.add_argument(
        "--gt-format", choices=GT_FORMATS, default="auto", help="of --gt (default: by its columns)"
    )
    p.add_argument(
        "--calib", type=Path, help="KITTI calib.txt: its Tr moves the --gt camera poses to the LiDAR frame"
    )


def options_from_args(args) -> ReplayOptions:
    """ReplayOptions of parsed command-line arguments."""
    ov = overrides_from_args(args)
    out = args.out or Path.cwd() / f"dipr_replay_{args.bag.resolve().name or 'bag'}"
    progress = False if args.no_progress else (True if args.progress else None)
    return ReplayOptions(
        bag=args.bag,
        topic=args.topic,
        out=out,
        target_topic=args.target_topic,
        mode=args.mode,
        preset=args.preset,
        overrides=ov,
        gt_topic=args.gt_topic,
        storage=args.storage,
        keyframe_policy=args.keyframe_policy,
        keyframe_distance=args.keyframe_distance,
        keyframe_angle_deg=args.keyframe_angle_deg,
        sync_slop=args.sync_slop,
        pair_policy=args.pair_policy,
        sync_buffer=args.sync_buffer,
        odom_frame=args.odom_frame,
        sensor_frame=args.sensor_frame,
        min_inliers_warn=args.min_inliers_warn,
        late_stage_warn=args.late_stage_warn,
        node_name=args.node_name,
        pose_topic=args.pose_topic,
        odom_topic=args.odom_topic,
        diagnostics_topic=args.diagnostics_topic,
        gt_max_dt=args.gt_max_dt,
        gt_max_gap=args.gt_max_gap,
        ate_align=args.ate_align,
        max_scans=args.max_scans,
        progress=progress,
        plot=not args.no_plot,
        overwrite=args.overwrite,
        prefetch=not args.no_prefetch,
        rate=args.rate,
        times=args.times,
        target_folder=args.target_folder,
        gt_file=args.gt_file,
        gt_format=args.gt_format,
        calib=args.calib,
        save_map=args.save_map,
        map_voxel=args.map_voxel,
        map_max_points=args.map_max_points,
        publish_clouds=args.publish_clouds,
        bag_scan_period=args.bag_scan_period,
        bag_map_period=args.bag_map_period,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        opts = options_from_args(args)
        summary = Replay(opts).run()
    except KeyboardInterrupt:
        print("dipr_replay: interrupted before any output was written", file=sys.stderr)
        return 130
    except (DiprError, ValueError, OSError) as exc:
        print(f"dipr_replay: error: {exc}", file=sys.stderr)
        return 2
    print(format_table(summary))
    print(f"wrote {opts.out}/ (summary.json, poses_tum.txt, poses_kitti.txt, bag/ ...)")
    if args.json:
        try:
            write_json_atomic(args.json, summary)
        except OutputError as exc:
            print(f"dipr_replay: error: --json {exc}", file=sys.stderr)
            return 2
    if summary["status"] == "interrupted":
        return 130
    return 0 if summary["status"] == "complete" else 1
