"""register_node's command line (the `register_node` console script, `python -m
dipr_ros.ros.node_main`): `--help` (the parameter table, without torch or the node machinery) and
`main`, which runs the node until SIGINT / SIGTERM and shuts it down in order. It imports the node
(dipr_ros.ros.register_node) on use; the node never imports this module."""

from __future__ import annotations

import os
import sys

USAGE = """\
usage: register_node [-h] [--ros-args ...]

DIPR point cloud registration node (ROS 2 Jazzy).

  mode consecutive (default): subscribes `points` (sensor_msgs/PointCloud2), registers each scan
    against the previous keyframe and publishes odom_frame -> base_frame (REP 105) as `pose`
    (geometry_msgs/PoseStamped), `odometry` (nav_msgs/Odometry, with covariances), `path`
    (nav_msgs/Path) and TF; service `~/reset` (std_srvs/Trigger).
  mode pair: subscribes `source_points` and `target_points`, pairs them by stamp (sync_slop) or
    pair_policy latest_target, publishes `pose` = T_target_source (target frame, source stamp).
  Both publish diagnostic_msgs/DiagnosticArray on /diagnostics after every scan / pair, for every
  cloud dropped unpaired, and about once a second while idle. Every subscription and publisher
  but /tf takes QoS overrides, e.g. -p qos_overrides./points.subscription.reliability:=reliable

Parameters (-p NAME:=VALUE or --params-file FILE; every one with its default in the installed
$(ros2 pkg prefix --share dipr_ros)/config/register_node.yaml):
{params}

examples:
  ros2 run dipr_ros register_node --ros-args --params-file \\
      "$(ros2 pkg prefix --share dipr_ros)/config/register_node.yaml" -r points:=/velodyne_points
  ros2 launch dipr_ros register_node.launch.py points_topic:=/velodyne_points base_frame:=base_link
  register_node --ros-args -p mode:=pair -p pair_policy:=latest_target \\
      -r target_points:=/map_cloud -r source_points:=/velodyne_points
"""


def usage() -> str:
    from ..app.settings import PARAMS

    lines = []
    for p in PARAMS:
        rng = ""
        if p.choices:
            rng = f" {{{', '.join(p.choices)}}}"
        elif p.lo is not None:
            rng = f" [{p.lo}, {p.hi}]"
        ro = " (read-only)" if p.read_only else ""
        lines.append(f"  {p.name} = {p.default!r}{rng}{ro}\n      {p.description}")
    return USAGE.format(params="\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    user = args[1 : args.index("--ros-args")] if "--ros-args" in args else args[1:]
    if any(a in ("-h", "--help") for a in user):
        print(usage())
        return 0
    if user:
        print(
            f"register_node: error: unexpected arguments {user} (parameters go after "
            f"--ros-args, e.g. --ros-args -p mode:=pair)\n\n{usage()}",
            file=sys.stderr,
        )
        return 2
    import faulthandler
    import signal

    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 <pid>`: thread stacks
    from . import register_node

    if register_node.rclpy is None:
        print(
            f"register_node: error: rclpy is not importable ({register_node.RCLPY_ERROR}); source a ROS 2 "
            f"Jazzy environment or use the project's .venv",
            file=sys.stderr,
        )
        return 2
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from ..app.signals import StopSignals
    from ..core.errors import DiprError

    signals = StopSignals(interrupt_on_repeat=False).install()  # no locks, no exceptions: noted
    try:
        # rclpy's own handlers shut the context down at any moment (mid-callback: take_message
        # fails; mid-`with lock`: KeyboardInterrupt can leave the queue's lock held and the
        # worker never joins - both seen in tests). Ours only note the signal; the spin loop
        # below sees it within 0.25 s and shuts down in order.
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # e.g. a params file that cannot be read
        print(f"register_node: error: {exc}", file=sys.stderr)
        return 2
    try:
        node = register_node.RegisterNode()
    except (DiprError, ParameterException, ValueError) as exc:
        print(f"register_node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not signals.requested and rclpy.ok(context=node.context):
            executor.spin_once(timeout_sec=0.25)
    except ExternalShutdownException:
        pass
    finally:
        joined = node.stop(node.shutdown_timeout)
        why = signal.Signals(signals.received[0]).name if signals.requested else "shutdown"
        worker = (
            "worker joined"
            if joined
            else f"the job in progress was abandoned after shutdown_timeout = {node.shutdown_timeout:g} s"
        )
        print(
            f"register_node: {why}: {worker}; {node._received} messages received, "
            f"{node._processed} jobs processed, {node._queue.dropped} dropped",
            file=sys.stderr,
        )
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if not joined:  # the worker (a daemon) is still computing: leave without waiting for it
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
