"""register_node: DIPR registration as a ROS 2 node.

Wiring only: parameters (dipr_ros.app.settings), subscriptions, publishers, the worker thread and
its drop-oldest queue (dipr_ros.app.jobs); what the worker does with a job is
dipr_ros.app.frontend, input stamp checks are dipr_ros.io.stamps, REP 105 frame math is
dipr_ros.ros.frames, message conversion is dipr_ros.ros.messages, the parameter descriptors are
dipr_ros.ros.parameters; the algorithms are the core's. The command line (`main`, `--help`
without torch; the `register_node` console script) is dipr_ros.ros.node_main, which imports this
module (on use), never the other way round.
"""

from __future__ import annotations

import threading
import time
from collections import deque

__all__ = ["RegisterNode"]

HEARTBEAT_PERIOD_S = 1.0  # a status on /diagnostics at least this often (diagnostic_updater's)


try:  # the node itself needs rclpy; `register_node --help` (main) does not
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.clock import Clock, ClockType
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSPolicyKind, QoSProfile, qos_profile_sensor_data
    from rclpy.qos_overriding_options import QoSOverridingOptions
    from rclpy.time import Time
    from sensor_msgs.msg import PointCloud2
    from std_srvs.srv import Trigger
except ImportError as _exc:  # pragma: no cover - reported by main()
    rclpy, RCLPY_ERROR = None, _exc
    Node = object
else:
    RCLPY_ERROR = None


class RegisterNode(Node):
    """The DIPR registration node (mode consecutive or pair)."""

    def __init__(self, node_name: str = "register_node", **kwargs):
        super().__init__(node_name, **kwargs)
        from ..app import clouds, frontend, settings
        from ..app.jobs import DropOldestQueue
        from ..app.worker import PipelinedWorker
        from ..core.errors import ConfigError
        from ..core.pipeline import DiprPipeline
        from ..core.warm_up import warm_up
        from ..io.stamps import StreamChecker
        from ..io.sync import PairMatcher
        from . import messages
        from .parameters import declare_parameters

        self._m, self._settings, self._Pipeline = messages, settings, DiprPipeline

        self._values = declare_parameters(self, settings.PARAMS)  # accepted (callbacks' view)
        reason = settings.validate(self._values, DiprPipeline)
        if reason:
            raise ConfigError(f"invalid parameters: {reason}")
        v = self._applied = self._values  # applied (the worker's view)
        self.mode = v["mode"]
        pipeline = DiprPipeline(v["preset"], settings.pipeline_overrides(v))
        diag_kw = dict(min_inliers_warn=v["min_inliers_warn"], late_stage_warn=v["late_stage_warn"])
        if self.mode == "consecutive":
            self._frontend = frontend.ConsecutiveFrontend(
                pipeline,
                v["keyframe_policy"],
                v["keyframe_distance"],
                v["keyframe_angle_deg"],
                v["odom_frame"],
                v["sensor_frame"],
                max_stamp_gap=v["max_stamp_gap"],
                **diag_kw,
            )
            self._topics = ("points",)
            self._clouds = clouds.RunClouds(
                v["publish_clouds"],
                v["scan_period"],
                v["map_period"],
                v["keep_map"],
                v["map_voxel"],
                v["map_max_points"],
            )
        else:
            self._frontend = frontend.PairFrontend(pipeline, **diag_kw)
            self._topics = ("source_points", "target_points")
        self._preset_name = pipeline.cfg.name
        warmed = f", warmed up in {warm_up(pipeline):.2f} s" if v["warm_up"] else ""
        self._status_name = f"dipr_ros: {self.get_fully_qualified_name().lstrip('/')}"

        # state shared between callbacks (executor thread) and the worker
        self._lock = threading.Lock()
        self._pending_values = None  # the newest accepted values, for the worker to apply
        self._pending_pipeline = None  # the newest pipeline built for them (kept until applied)
        self._reset_requested = False
        self._received = 0
        self._processed = 0
        self._unpaired = 0
        self._queue = DropOldestQueue(v["queue_size"])
        self._path = deque(maxlen=v["path_max_length"])
        self._stop = threading.Event()
        self._cancel = threading.Event()  # abandon the job in progress (shutdown)
        self._busy: tuple | None = None  # (job, time.monotonic() at start) while processing
        self._last_status = (0.0, 0, "no input yet", "")  # (monotonic, level, message, frame)
        self._checkers = {t: StreamChecker(t, v["max_stamp_gap"]) for t in self._topics}
        self._extrinsics: dict = {}  # sensor frame -> base_T_sensor (found once)

        qos = QoSOverridingOptions.with_default_policies()
        out_qos = QoSProfile(depth=10)
        self._pose_pub = self.create_publisher(PoseStamped, "pose", out_qos, qos_overriding_options=qos)
        self._diag_pub = self.create_publisher(
            DiagnosticArray, "/diagnostics", out_qos, qos_overriding_options=qos
        )
        if self.mode == "consecutive":
            self._odom_pub = self.create_publisher(Odometry, "odometry", out_qos, qos_overriding_options=qos)
            self._path_pub = self.create_publisher(Path, "path", out_qos, qos_overriding_options=qos)
            # clouds: durability overridable too; the map stays for late joiners (RViz2 started later)
            kinds = ("HISTORY", "DEPTH", "RELIABILITY", "DURABILITY")
            cloud_qos = QoSOverridingOptions([QoSPolicyKind[k] for k in kinds])
            self._scan_pub = self.create_publisher(
                PointCloud2, clouds.SCAN_TOPIC, QoSProfile(depth=1), qos_overriding_options=cloud_qos
            )
            self._map_pub = self.create_publisher(
                PointCloud2,
                clouds.MAP_TOPIC,
                QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL),
                qos_overriding_options=cloud_qos,
            )
            self._save_map_srv = self.create_service(Trigger, "~/save_map", self._on_save_map)
            callbacks = [self._on_points]
        else:
            self._sync = PairMatcher(
                v["sync_slop"], v["pair_policy"], v["sync_buffer"], on_drop=self._on_unpaired
            )
            callbacks = [self._on_source, self._on_target]
        self._subs = [
            self.create_subscription(PointCloud2, t, cb, qos_profile_sensor_data, qos_overriding_options=qos)
            for t, cb in zip(self._topics, callbacks)
        ]
        self._reset_srv = self.create_service(Trigger, "~/reset", self._on_reset)
        self._send_tf = None
        self._tf_buffer = None
        self._tf_notice = False
        self._setup_tf()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._heartbeat = self.create_timer(
            HEARTBEAT_PERIOD_S, self._on_heartbeat, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

        self._worker = PipelinedWorker(
            self._queue, self._prepare_job, self._finish_job, self._publish_job, overlap=v["prefetch"]
        )
        self._worker.start()
        self.get_logger().info(
            f"ready: mode {self.mode}, preset {self._preset_name}, matcher {v['matcher']}, "
            f"device {pipeline.device}, queue_size {v['queue_size']}{warmed}; subscribed to "
            f"{', '.join(self.resolve_topic_name(t) for t in self._topics)}"
        )

    # -- parameters ----------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a change against the current values; the worker applies every accepted change
        (merged, newest last) before its next job."""
        new = dict(self._values)
        for p in params:
            if p.name in self._settings.BY_NAME:
                new[p.name] = list(p.value or []) if isinstance(new[p.name], list) else p.value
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
        for checker in self._checkers.values():
            checker.max_gap = float(new["max_stamp_gap"])
        with self._lock:
            self._values = new
            self._pending_values = new
            if "pipeline" in built:
                self._pending_pipeline = built["pipeline"]
        if changed & {"publish_tf", "base_frame"}:
            self._setup_tf()
        if changed:
            self.get_logger().info(f"parameters changed: {sorted(changed)}")
        return SetParametersResult(successful=True)

    def _setup_tf(self) -> None:
        """The TF broadcaster (tf2_ros, else a tf2_msgs publisher) and, with a base_frame, the
        listener that finds the base_frame -> sensor extrinsic."""
        v = self._values
        if self.mode != "consecutive":
            return
        if v["publish_tf"] and self._send_tf is None:
            self._send_tf = self._broadcaster()
        if v["base_frame"] and self._tf_buffer is None:
            try:
                from tf2_ros import Buffer, TransformListener
            except ImportError:
                return
            self._tf_buffer = Buffer()
            self._tf_listener = TransformListener(self._tf_buffer, self)

    def _broadcaster(self):
        """A function that sends one TransformStamped on /tf, or None (said once)."""
        try:
            from tf2_ros import TransformBroadcaster

            return TransformBroadcaster(self).sendTransform
        except ImportError:
            pass
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            if not self._tf_notice:
                self._tf_notice = True
                self.get_logger().info(
                    "neither tf2_ros nor tf2_msgs is importable: the odom -> "
                    "base TF is not broadcast (pose, odometry and path are "
                    "published)"
                )
            return None
        pub = self.create_publisher(TFMessage, "/tf", QoSProfile(depth=100))  # tf2's QoS
        return lambda t: pub.publish(TFMessage(transforms=[t]))

    # -- callbacks (never block: they only check stamps and queue) -------------------------------
    def _check(self, topic: str, msg) -> list:
        """The input problems of `msg` on `topic` (logged, throttled)."""
        from ..io.stamps import stamp_ns

        issues = self._checkers[topic].check(
            stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec), msg.header.frame_id
        )
        for issue in issues:
            self.get_logger().warning(issue.text, throttle_duration_sec=5.0)
        return issues

    def _job(self, kind: str, msg, issues: list, **kw):
        from ..app.jobs import Job

        return Job(
            kind,
            msg,
            self._m.stamp_to_sec(msg.header.stamp),
            self._m.stamp_key(msg.header.stamp),
            msg.header.frame_id,
            arrival_ns=self.get_clock().now().nanoseconds,
            issues=issues,
            **kw,
        )

    def _on_points(self, msg) -> None:
        self._received += 1
        self._queue.put(self._job("scan", msg, self._check("points", msg)))

    def _on_source(self, msg) -> None:
        self._received += 1
        item = (msg, self._check("source_points", msg))
        for pair in self._sync.add_source(self._m.stamp_to_sec(msg.header.stamp), item):
            self._queue_pair(pair)

    def _on_target(self, msg) -> None:
        self._received += 1
        item = (msg, self._check("target_points", msg))
        for pair in self._sync.add_target(self._m.stamp_to_sec(msg.header.stamp), item):
            self._queue_pair(pair)

    def _queue_pair(self, pair) -> None:
        (src, src_issues), (tgt, tgt_issues) = pair.source, pair.target
        issues = src_issues + tgt_issues
        tgt_issues.clear()  # a target's problems are reported with its first pair only
        self._queue.put(
            self._job(
                "pair",
                src,
                issues,
                target_msg=tgt,
                target_stamp=pair.target_stamp,
                target_stamp_str=self._m.stamp_key(tgt.header.stamp),
                target_frame_id=tgt.header.frame_id,
            )
        )

    def _on_unpaired(self, side: str, stamp: float, item, gap: float | None) -> None:
        """A WARN status (and a throttled log) for a cloud that left the pairing buffer unpaired."""
        from ..core.diagnostics import WARN, Diagnosis
        from ..io.stamps import with_issues

        msg, issues = item
        self._unpaired += 1
        other = "target" if side == "source" else "source"
        why = (
            f"nearest {other} cloud {gap:.3f} s away (sync_slop {self._sync.slop:g} s)"
            if gap is not None
            else f"no {other} cloud received"
        )
        key = self._m.stamp_key(msg.header.stamp)
        values = {
            "exit_stage": "unpaired",
            "stages_run": "0",
            "dropped_side": side,
            "stamp": key,
            "frame_id": msg.header.frame_id,
            "stamp_gap_s": f"{gap:.4f}" if gap is not None else "none",
        }
        diag = with_issues(Diagnosis(WARN, f"{side} cloud {key} dropped unpaired: {why}", values), issues)
        self._send_status(diag, msg.header.frame_id)
        self.get_logger().warning(diag.message, throttle_duration_sec=5.0)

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
        for checker in self._checkers.values():
            checker.reset()
        response.success = True
        self.get_logger().info(response.message)
        return response

    def _on_save_map(self, request, response):
        """Write the kept map to map_path; a path that cannot be written is said in the response."""
        try:
            response.success, response.message = self._clouds.save_map(self._values["map_path"])
        except Exception as exc:  # a service callback that raises ends the node's spin
            response.success, response.message = False, f"map not saved: {type(exc).__name__}: {exc}"
        if response.success:  # rclpy: one severity per logging call site
            self.get_logger().info(f"~/save_map: {response.message}")
        else:
            self.get_logger().warning(f"~/save_map: {response.message}")
        return response

    def _on_heartbeat(self) -> None:
        """While no other status went out for a period: the node's state and counters."""
        from ..core.diagnostics import Diagnosis

        t_last, level, message, frame = self._last_status
        if time.monotonic() - t_last < 0.9 * HEARTBEAT_PERIOD_S:
            return
        busy = self._busy
        if busy is None:
            state = f"idle ({self._processed} jobs processed)"
        else:
            state = f"busy: registering {busy[0].stamp_str} for {time.monotonic() - busy[1]:.1f} s"
        values = {"state": "busy" if busy else "idle", "last_level": str(level), "last_message": message}
        self._send_status(Diagnosis(level, f"{state}; last: {message}", values), frame, heartbeat=True)

    # -- worker ----------------------------------------------------------------------------------
    def _apply_pending(self) -> None:
        with self._lock:
            v, self._pending_values = self._pending_values, None
            pipeline, self._pending_pipeline = self._pending_pipeline, None
            reset, self._reset_requested = self._reset_requested, False
        fe = self._frontend
        if pipeline is not None:
            fe.set_pipeline(pipeline)
        if v is not None:
            if any(v[k] != self._applied[k] for k in ("base_frame", "base_to_sensor")):
                self._extrinsics.clear()
            self._applied = v
            fe.min_inliers_warn, fe.late_stage_warn = v["min_inliers_warn"], v["late_stage_warn"]
            if self.mode == "consecutive":
                fe.configure(v["keyframe_policy"], v["keyframe_distance"], v["keyframe_angle_deg"])
                fe.odom_frame, fe.sensor_frame = v["odom_frame"], v["sensor_frame"]
                fe.max_stamp_gap = v["max_stamp_gap"]
                self._clouds.configure(v["publish_clouds"], v["scan_period"], v["map_period"], v["keep_map"])
                if self._path.maxlen != v["path_max_length"]:
                    self._path = deque(self._path, maxlen=v["path_max_length"])
        if reset and self.mode == "consecutive":
            fe.reset()
            self._path.clear()

    def _prepare_job(self, job):
        """Phase 1 (prepare thread): decode and prepare; (prepared job, queue wait s, queue depth)."""
        depth, wait_s = len(self._queue), time.monotonic() - job.received
        return self._frontend.prepare(job), wait_s, depth

    def _finish_job(self, item, cancel):
        """Phase 2 (finish thread): apply pending parameter changes, register (Cancelled when
        shutting down ends the worker: the job is abandoned)."""
        prepared, wait_s, depth = item
        self._apply_pending()
        self._busy = (prepared.job, time.monotonic())
        try:
            return self._frontend.finish(prepared, self._cancel)
        finally:
            self._busy = None

    def _publish_job(self, outcome, item) -> None:
        _, wait_s, depth = item
        if self._stop.is_set():
            return  # shutting down: nothing more is published
        self._processed += 1
        try:
            self._publish(outcome, wait_s, depth)
        except Exception as exc:  # a publish after shutdown ends the worker
            if self._stop.is_set() or not rclpy.ok(context=self.context):
                raise
            self.get_logger().error(f"publishing failed: {type(exc).__name__}: {exc}")

    def _publish(self, outcome, wait_s: float, depth: int) -> None:
        from ..core.covariance import pose_std_values
        from ..core.diagnostics import ERROR, Diagnosis
        from ..io.stamps import with_issues

        job = outcome.job
        values = {}
        problem = ""
        if outcome.transform is not None:
            if self.mode == "consecutive":
                problem = self._publish_odometry(outcome, values)
            else:
                self._pose_pub.publish(
                    self._m.pose_stamped(outcome.transform, outcome.frame_id, job.msg.header.stamp)
                )
                values.update(pose_std_values(outcome.covariance, outcome.transform))
        diag = with_issues(outcome.diagnosis, job.issues)
        if problem:
            diag = Diagnosis(ERROR, f"{problem}; {diag.message}", diag.values)
        diag.values.update(values)
        diag.values.update(self._timing_values(outcome, wait_s, depth))
        if self.mode == "pair":
            diag.values["sync_drops"] = str(self._sync.dropped)
        self._send_status(diag, job.frame_id)
        if diag.level >= ERROR:
            self.get_logger().error(f"{job.frame_id} @ {job.stamp_str}: {diag.message}")

    def _publish_odometry(self, outcome, values: dict) -> str:
        """Pose, odometry, path and TF of odom -> base frame; or why they cannot be published."""
        from ..core.covariance import pose_std_values, ros_pose_covariance
        from . import frames

        m, v, stamp = self._m, self._applied, outcome.job.msg.header.stamp
        sensor = outcome.child_frame_id
        E, problem = self._extrinsic(sensor)
        if E is None:
            return problem
        child = v["base_frame"] or sensor
        T = frames.base_pose(outcome.transform, E)
        pose_cov = frames.base_covariance(outcome.covariance, E)
        pose = m.pose_stamped(T, outcome.frame_id, stamp)
        self._pose_pub.publish(pose)
        self._odom_pub.publish(
            m.odometry(
                T,
                outcome.frame_id,
                child,
                stamp,
                frames.base_twist(outcome.twist, E),
                None if pose_cov is None else ros_pose_covariance(pose_cov, T),
                frames.base_covariance(outcome.twist_covariance, E),
            )
        )
        if outcome.diagnosis.values.get("scan_index") == "0":
            self._path.clear()  # a new trajectory (first scan, ~/reset, time went back)
        self._path.append(pose)
        self._path_pub.publish(m.path(list(self._path), outcome.frame_id, stamp))
        if self._send_tf is not None and v["publish_tf"] and child:
            self._send_tf(m.transform_stamped(T, outcome.frame_id, child, stamp))
        self._publish_clouds(outcome, E, sensor)
        values["child_frame_id"] = child
        values.update(pose_std_values(pose_cov, T))
        return ""

    def _publish_clouds(self, outcome, E, sensor: str) -> None:
        """The registered scan (its sensor frame, as KISS-ICP's `frame`) and the local map (odom
        frame), when due (dipr_ros.app.clouds)."""
        due, stamp = self._clouds.update(outcome, E), outcome.job.msg.header.stamp
        if due.scan is not None:
            self._scan_pub.publish(self._m.point_cloud2(due.scan, sensor, stamp))
        if due.local_map is not None:
            self._map_pub.publish(self._m.point_cloud2(due.local_map, outcome.frame_id, stamp))

    def _extrinsic(self, sensor: str):
        """(base_T_sensor, '') for clouds in frame `sensor`: identity without a base_frame, else
        from TF (waiting up to tf_timeout) or base_to_sensor, found once; (None, why) if neither."""
        import numpy as np

        from . import frames

        v = self._applied
        base = v["base_frame"]
        if not base or base == sensor:
            return np.eye(4), ""
        if sensor in self._extrinsics:
            return self._extrinsics[sensor], ""
        E, why = self._lookup(base, sensor)
        source = "TF"
        if E is None and v["base_to_sensor"]:
            E, source = frames.extrinsic_matrix(v["base_to_sensor"]), "parameter base_to_sensor"
        if E is None:
            return None, (
                f"pose not published: no transform {base} -> {sensor!r} ({why}); "
                f"publish it on TF (e.g. a static transform) or set base_to_sensor"
            )
        self._extrinsics[sensor] = E
        self.get_logger().info(
            f"extrinsic {base} -> {sensor} from {source}: translation {np.round(E[:3, 3], 4).tolist()} m"
        )
        return E, ""

    def _lookup(self, base: str, sensor: str):
        """(base_T_sensor from TF, '') or (None, why not)."""
        if self._tf_buffer is None:
            return None, "tf2_ros is not importable"
        if not sensor:
            return None, "the cloud has no frame_id"
        timeout = float(self._applied["tf_timeout"])
        if not self._tf_buffer.can_transform(base, sensor, Time(), Duration(seconds=timeout)):
            return None, f"not on TF within tf_timeout = {timeout:g} s"
        t = self._tf_buffer.lookup_transform(base, sensor, Time())
        return self._m.transform_to_matrix(t.transform), ""

    def _timing_values(self, outcome, wait_s: float, depth: int) -> dict:
        """Latency (when meaningful, with its clock) and the per-job times."""
        from ..io.stamps import delay

        job = outcome.job
        values = {"stamp": job.stamp_str, "frame_id": job.frame_id, "clock": self._clock_name()}
        for key, now_ns in (("latency", self.get_clock().now().nanoseconds), ("input_delay", job.arrival_ns)):
            d, why = delay(now_ns, job.stamp_ns)
            values[f"{key}_s" if d is not None else f"{key}_unavailable"] = (
                f"{d:.4f}" if d is not None else why
            )
        values.update(
            {
                "queue_wait_s": f"{wait_s:.4f}",
                "queue_depth": str(depth),  # when the job was taken
                "decode_s": f"{outcome.timings.get('decode_s', 0.0):.4f}",
                "processing_s": f"{outcome.timings.get('processing_s', 0.0):.4f}",
            }
        )
        return values

    def _clock_name(self) -> str:
        """The clock of the node's times (latency_s, input_delay_s, header stamps)."""
        return "sim_time" if self.get_clock().ros_time_is_active else "system_time"

    def _counters(self) -> dict:
        values = {
            "mode": self.mode,
            "preset": self._preset_name,
            "matcher": self._values["matcher"],
            "queue_drops": str(self._queue.dropped),
            "queue_depth": str(len(self._queue)),
            "queue_size": str(self._queue.maxsize),
            "messages_received": str(self._received),
            "jobs_queued": str(self._queue.put_count),
            "jobs_processed": str(self._processed),
            "input_problem_count": str(sum(sum(c.counts.values()) for c in self._checkers.values())),
        }
        if self.mode == "pair":
            values.update({"sync_drops": str(self._sync.dropped), "unpaired_drops": str(self._unpaired)})
        return values

    def _send_status(self, diag, frame_id: str, heartbeat: bool = False) -> None:
        """Publish `diag` (with the node's counters) as this node's status on /diagnostics."""
        values = dict(self._counters(), **diag.values)
        diag.values = values
        status = self._m.diagnostic_status(diag, self._status_name, frame_id)
        self._diag_pub.publish(self._m.diagnostic_array([status], self.get_clock().now().to_msg()))
        if not heartbeat:
            self._last_status = (time.monotonic(), diag.level, diag.message, frame_id)
        else:
            self._last_status = (time.monotonic(),) + self._last_status[1:]

    def stop(self, timeout: float) -> bool:
        """Stop the worker: the job in progress is cancelled (the pipeline checks between its
        stages) and the worker joined for up to `timeout` s; True when it has ended."""
        self._stop.set()
        self._cancel.set()
        return self._worker.stop(timeout)

    @property
    def shutdown_timeout(self) -> float:
        return float(self._values["shutdown_timeout"])
