"""register_node: DIPR registration as a ROS 2 node.

Wiring only: parameters (dipr_ros.ros.settings), subscriptions, publishers, the worker thread and
its drop-oldest queue (dipr_ros.ros.jobs); what the worker does with a job is
dipr_ros.ros.frontend, message conversion is dipr_ros.ros.messages, the algorithms are the core's.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque

USAGE = """\
usage: register_node [-h] [--ros-args ...]

DIPR point cloud registration node (ROS 2 Jazzy).

  mode consecutive (default): subscribes `points` (sensor_msgs/PointCloud2), registers each scan
    against the previous keyframe and publishes `pose` (geometry_msgs/PoseStamped, odom_frame),
    `odometry` (nav_msgs/Odometry), `path` (nav_msgs/Path); service `~/reset` (std_srvs/Trigger).
  mode pair: subscribes `source_points` and `target_points`, pairs them by stamp (sync_slop) or
    pair_policy latest_target, publishes `pose` = T_target_source (target frame, source stamp).
  Both publish diagnostic_msgs/DiagnosticArray on /diagnostics after every scan / pair.

Parameters (-p NAME:=VALUE or --params-file FILE, see config/register_node.yaml):
{params}

examples:
  ros2 run dipr_ros register_node --ros-args --params-file config/register_node.yaml \\
      -r points:=/velodyne_points
  register_node --ros-args -p mode:=pair -p pair_policy:=latest_target \\
      -r target_points:=/map_cloud -r source_points:=/velodyne_points
"""


def usage() -> str:
    from .settings import PARAMS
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


try:  # the node itself needs rclpy; `register_node --help` (main) does not
    import rclpy
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    SetParametersResult)
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from std_srvs.srv import Trigger
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from sensor_msgs.msg import PointCloud2
except ImportError as _exc:  # pragma: no cover - reported by main()
    rclpy, _RCLPY_ERROR = None, _exc
    Node = object
else:
    _RCLPY_ERROR = None


class RegisterNode(Node):
    """The DIPR registration node (mode consecutive or pair)."""

    def __init__(self, node_name: str = "register_node", **kwargs):
        super().__init__(node_name, **kwargs)
        from ..core.errors import ConfigError
        from ..core.pipeline import DiprPipeline
        from ..io.sync import PairMatcher
        from . import frontend, messages, settings
        from .jobs import DropOldestQueue
        self._m, self._settings, self._Pipeline = messages, settings, DiprPipeline

        self._values = self._declare_parameters()
        reason = settings.validate(self._values, DiprPipeline)
        if reason:
            raise ConfigError(f"invalid parameters: {reason}")
        v = self._values
        self.mode = v["mode"]
        pipeline = DiprPipeline(v["preset"], settings.pipeline_overrides(v))
        diag_kw = dict(min_inliers_warn=v["min_inliers_warn"], late_stage_warn=v["late_stage_warn"])
        if self.mode == "consecutive":
            self._frontend = frontend.ConsecutiveFrontend(
                pipeline, v["keyframe_policy"], v["keyframe_distance"], v["keyframe_angle_deg"],
                v["odom_frame"], v["sensor_frame"], **diag_kw)
        else:
            self._frontend = frontend.PairFrontend(pipeline, **diag_kw)
        self._preset_name = pipeline.cfg.name
        self._status_name = f"dipr_ros: {self.get_fully_qualified_name().lstrip('/')}"

        # state shared between callbacks (executor thread) and the worker
        self._lock = threading.Lock()
        self._pending = None  # (values, pipeline or None) for the worker to apply
        self._reset_requested = False
        self._received = 0
        self._processed = 0
        self._queue = DropOldestQueue(v["queue_size"])
        self._path = deque(maxlen=v["path_max_length"])
        self._stop = threading.Event()

        out_qos = QoSProfile(depth=10)
        self._pose_pub = self.create_publisher(PoseStamped, "pose", out_qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", out_qos)
        if self.mode == "consecutive":
            self._odom_pub = self.create_publisher(Odometry, "odometry", out_qos)
            self._path_pub = self.create_publisher(Path, "path", out_qos)
            self._subs = [self.create_subscription(PointCloud2, "points", self._on_points,
                                                   qos_profile_sensor_data)]
        else:
            self._sync = PairMatcher(v["sync_slop"], v["pair_policy"], v["sync_buffer"])
            self._subs = [
                self.create_subscription(PointCloud2, "source_points", self._on_source,
                                         qos_profile_sensor_data),
                self.create_subscription(PointCloud2, "target_points", self._on_target,
                                         qos_profile_sensor_data)]
        self._reset_srv = self.create_service(Trigger, "~/reset", self._on_reset)
        self._tf = None
        self._tf_logged = False
        self._setup_tf()
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._worker = threading.Thread(target=self._work, name="dipr_worker", daemon=True)
        self._worker.start()
        topics = (["points"] if self.mode == "consecutive" else ["source_points", "target_points"])
        self.get_logger().info(
            f"ready: mode {self.mode}, preset {self._preset_name}, matcher {v['matcher']}, "
            f"device {pipeline.device}, queue_size {v['queue_size']}; subscribed to "
            f"{', '.join(self.resolve_topic_name(t) for t in topics)}")

    # -- parameters ----------------------------------------------------------------------------
    def _declare_parameters(self) -> dict:
        values = {}
        for p in self._settings.PARAMS:
            d = ParameterDescriptor(name=p.name, description=p.description, read_only=p.read_only)
            if p.choices:
                d.additional_constraints = f"one of {list(p.choices)}"
            if p.lo is not None and isinstance(p.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(p.lo),
                                                             to_value=float(p.hi), step=0.0)]
            elif p.lo is not None and isinstance(p.default, int) and not isinstance(p.default, bool):
                d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=1)]
            default = Parameter.Type.STRING_ARRAY if p.default == [] else p.default
            values[p.name] = self.declare_parameter(p.name, default, d).value
        values["overrides"] = list(values["overrides"] or [])
        return values

    def _on_set_parameters(self, params) -> SetParametersResult:
        new = dict(self._values)
        for p in params:
            if p.name in self._settings.BY_NAME:
                new[p.name] = list(p.value or []) if p.name == "overrides" else p.value
        changed = {k for k in new if new[k] != self._values[k]}
        built = {}

        def build(preset, overrides):
            built["pipeline"] = self._Pipeline(preset, overrides)

        rebuild = any(self._settings.BY_NAME[k].pipeline for k in changed)
        reason = self._settings.validate(new, build if rebuild else None)
        if reason:
            self.get_logger().warning(f"parameter change rejected: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        if self.mode == "pair" and "sync_slop" in changed:
            self._sync.slop = float(new["sync_slop"])
        with self._lock:
            self._values = new
            self._pending = (new, built.get("pipeline"))
        if "publish_tf" in changed:
            self._setup_tf()
        if changed:
            self.get_logger().info(f"parameters changed: {sorted(changed)}")
        return SetParametersResult(successful=True)

    def _setup_tf(self) -> None:
        if self.mode != "consecutive" or not self._values["publish_tf"] or self._tf is not None:
            return
        try:
            from tf2_ros import TransformBroadcaster
        except ImportError:
            if not self._tf_logged:
                self._tf_logged = True
                self.get_logger().info("tf2_ros is not importable: the odom -> sensor TF is not "
                                       "broadcast (pose, odometry and path are published)")
            return
        self._tf = TransformBroadcaster(self)

    # -- callbacks (never block: they only queue) ----------------------------------------------
    def _job(self, kind: str, msg, **kw):
        from .jobs import Job
        stamp = self._m.stamp_to_sec(msg.header.stamp)
        return Job(kind, msg, stamp, self._m.stamp_key(msg.header.stamp), msg.header.frame_id,
                   input_delay=self.get_clock().now().nanoseconds * 1e-9 - stamp, **kw)

    def _on_points(self, msg) -> None:
        self._received += 1
        self._queue.put(self._job("scan", msg))

    def _on_source(self, msg) -> None:
        self._received += 1
        for pair in self._sync.add_source(self._m.stamp_to_sec(msg.header.stamp), msg):
            self._queue_pair(pair)

    def _on_target(self, msg) -> None:
        self._received += 1
        for pair in self._sync.add_target(self._m.stamp_to_sec(msg.header.stamp), msg):
            self._queue_pair(pair)

    def _queue_pair(self, pair) -> None:
        self._queue.put(self._job("pair", pair.source, target_msg=pair.target,
                                  target_stamp=pair.target_stamp,
                                  target_stamp_str=self._m.stamp_key(pair.target.header.stamp),
                                  target_frame_id=pair.target.header.frame_id))

    def _on_reset(self, request, response):
        with self._lock:
            self._reset_requested = True
        if self.mode == "pair":
            self._sync.sources.clear()
            self._sync.targets.clear()
            self._sync.latest_target = None
            response.message = "pair buffers and latest target cleared"
        else:
            response.message = "odometry reset: the next scan starts a new trajectory at identity"
        response.success = True
        self.get_logger().info(response.message)
        return response

    # -- worker ----------------------------------------------------------------------------------
    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
            reset, self._reset_requested = self._reset_requested, False
        fe = self._frontend
        if pending is not None:
            v, pipeline = pending
            if pipeline is not None:
                fe.set_pipeline(pipeline)
            fe.min_inliers_warn, fe.late_stage_warn = v["min_inliers_warn"], v["late_stage_warn"]
            if self.mode == "consecutive":
                fe.configure(v["keyframe_policy"], v["keyframe_distance"], v["keyframe_angle_deg"])
                fe.odom_frame, fe.sensor_frame = v["odom_frame"], v["sensor_frame"]
                if self._path.maxlen != v["path_max_length"]:
                    self._path = deque(self._path, maxlen=v["path_max_length"])
        if reset and self.mode == "consecutive":
            fe.reset()
            self._path.clear()

    def _work(self) -> None:
        while not self._stop.is_set():
            job = self._queue.get(timeout=0.2)
            if job is None:
                continue
            depth = len(self._queue)
            wait_s = time.monotonic() - job.received
            self._apply_pending()
            outcome = self._frontend.process(job)
            self._processed += 1
            try:
                self._publish(outcome, wait_s, depth)
            except Exception as exc:  # noqa: BLE001 - a publish after shutdown ends the worker
                if self._stop.is_set() or not rclpy.ok(context=self.context):
                    break
                self.get_logger().error(f"publishing failed: {type(exc).__name__}: {exc}")

    def _publish(self, outcome, wait_s: float, depth: int) -> None:
        m, job, v = self._m, outcome.job, self._values
        stamp = job.msg.header.stamp
        if outcome.transform is not None:
            pose = m.pose_stamped(outcome.transform, outcome.frame_id, stamp)
            self._pose_pub.publish(pose)
            if self.mode == "consecutive":
                self._odom_pub.publish(m.odometry(outcome.transform, outcome.frame_id,
                                                  outcome.child_frame_id, stamp, outcome.twist))
                self._path.append(pose)
                self._path_pub.publish(m.path(list(self._path), outcome.frame_id, stamp))
                if self._tf is not None and v["publish_tf"]:
                    self._tf.sendTransform(m.transform_stamped(
                        outcome.transform, outcome.frame_id, outcome.child_frame_id, stamp))
        now = self.get_clock().now().nanoseconds * 1e-9
        diag = outcome.diagnosis
        values = diag.values
        values.update({
            "mode": self.mode, "preset": self._preset_name, "matcher": v["matcher"],
            "stamp": job.stamp_str, "frame_id": job.frame_id,
            "latency_s": f"{now - job.stamp:.4f}",
            "input_delay_s": f"{job.input_delay:.4f}",
            "queue_wait_s": f"{wait_s:.4f}",
            "decode_s": f"{outcome.timings.get('decode_s', 0.0):.4f}",
            "processing_s": f"{outcome.timings.get('processing_s', 0.0):.4f}",
            "queue_drops": str(self._queue.dropped), "queue_depth": str(depth),
            "queue_size": str(self._queue.maxsize),
            "messages_received": str(self._received), "jobs_queued": str(self._queue.put_count),
            "jobs_processed": str(self._processed)})
        if self.mode == "pair":
            values["sync_drops"] = str(self._sync.dropped)
        status = m.diagnostic_status(diag, self._status_name, job.frame_id)
        self._diag_pub.publish(m.diagnostic_array([status], self.get_clock().now().to_msg()))
        if diag.level >= 2:
            self.get_logger().warning(f"{job.frame_id} @ {job.stamp_str}: {diag.message}")

    def stop(self, timeout: float = 60.0) -> bool:
        """Stop and join the worker (after the job in progress); True when it has ended."""
        self._stop.set()
        self._queue.close()
        self._worker.join(timeout)
        return not self._worker.is_alive()


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    user = args[1:args.index("--ros-args")] if "--ros-args" in args else args[1:]
    if any(a in ("-h", "--help") for a in user):
        print(usage())
        return 0
    if user:
        print(f"register_node: error: unexpected arguments {user} (parameters go after "
              f"--ros-args, e.g. --ros-args -p mode:=pair)\n\n{usage()}", file=sys.stderr)
        return 2
    import faulthandler
    import signal
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 <pid>`: thread stacks
    if rclpy is None:
        print(f"register_node: error: rclpy is not importable ({_RCLPY_ERROR}); source a ROS 2 "
              f"Jazzy environment or use the project's .venv", file=sys.stderr)
        return 2
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from ..core.errors import DiprError
    from rclpy.signals import SignalHandlerOptions
    received: list = []

    def on_signal(signum, frame):  # no locks, no exceptions: just note it
        received.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        # rclpy's own handlers shut the context down at any moment (mid-callback: take_message
        # fails; mid-`with lock`: KeyboardInterrupt can leave the queue's lock held and the
        # worker never joins - both seen in tests). Ours only note the signal; the spin loop
        # below sees it within 0.25 s and shuts down in order.
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - e.g. a params file that cannot be read
        print(f"register_node: error: {exc}", file=sys.stderr)
        return 2
    try:
        node = RegisterNode()
    except (DiprError, ParameterException, ValueError) as exc:
        print(f"register_node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not received and rclpy.ok(context=node.context):
            executor.spin_once(timeout_sec=0.25)
    except ExternalShutdownException:
        pass
    finally:
        joined = node.stop()
        why = signal.Signals(received[0]).name if received else "shutdown"
        print(f"register_node: {why}: "
              f"{'worker joined' if joined else 'the worker did not stop within 60 s'}; "
              f"{node._processed} jobs processed, {node._queue.dropped} dropped", file=sys.stderr)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
