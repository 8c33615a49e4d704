"""Drive a register_node over DDS: the node in a subprocess (`NodeProcess`) and a client node that
publishes clouds and collects poses, odometry, paths and diagnostics (`RegistrationClient`).

Used by the live demo (`python -m dipr_ros.ros.live_demo`), the tests and benchmarks/bench_node.py.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np


# -- environment and the node process -----------------------------------------------------------
def ros_env(base: dict | None = None, domain_id: int | None = None) -> dict:
    """An environment for ROS processes: AMENT_PREFIX_PATH (this venv when unset), loopback-only
    discovery, and ROS_DOMAIN_ID (`domain_id`, else the inherited one, else a random 1..100)."""
    env = dict(os.environ if base is None else base)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    elif not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 100))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


# Fast DDS drops best-effort messages larger than about its default shared-memory segment
# (512 KiB): a 120k-point cloud (1.4-1.9 MB) published with sensor-data QoS to another process
# arrives only now and then (measured: 0-1 of 3 on loopback). The segment belongs to the writer,
# so a publisher of large best-effort clouds (a LiDAR driver, a bag player, this harness) needs a
# bigger one; this profile gives 16 MiB and keeps UDPv4 for everything else.
LARGE_DATA_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>dipr_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>dipr_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="dipr_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>dipr_shm_large</transport_id>
        <transport_id>dipr_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def large_data_profile() -> str:
    """Path of a Fast DDS XML profile with a 16 MiB shared-memory segment (written on demand)."""
    path = Path(tempfile.gettempdir()) / f"dipr_ros_fastdds_large_data_{os.getuid()}.xml"
    if not path.is_file() or path.read_text() != LARGE_DATA_PROFILE:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(LARGE_DATA_PROFILE)
        os.replace(tmp, path)
    return str(path)


def setup_ros_environ(domain_id: int | None = None, large_data: bool = True) -> dict:
    """Apply `ros_env` to os.environ before rclpy.init in this process; with `large_data` (and
    no profile of the user's), also the Fast DDS large-data profile. Returns os.environ.

    Call it before the process creates its first DDS participant (any rclpy node, any context):
    Fast DDS reads the profile only then.
    """
    env = ros_env(domain_id=domain_id)
    os.environ.update(
        {k: env[k] for k in ("AMENT_PREFIX_PATH", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")}
    )
    if (
        large_data
        and not (
            os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")
            or os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE")
        )
        and os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") == "rmw_fastrtps_cpp"
    ):
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = large_data_profile()
    return os.environ


def unique_namespace(prefix: str = "dipr") -> str:
    return f"/{prefix}_{uuid.uuid4().hex[:8]}"


def _param_text(value) -> str:
    """A value as `-p name:=VALUE` text (parsed as YAML by rcl)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if ("." in repr(value) or "e" in repr(value)) else f"{value}.0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_param_text(v) for v in value) + "]"
    return "'" + str(value).replace("'", "''") + "'"


def node_executable() -> list[str]:
    """How to start register_node: the console script beside this Python, else `-m`."""
    exe = Path(sys.executable).parent / "register_node"
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe)]
    found = shutil.which("register_node")
    return [found] if found else [sys.executable, "-m", "dipr_ros.ros.node_main"]


_MAIN = "\nimport sys\nfrom dipr_ros.ros.node_main import main\nsys.exit(main(sys.argv))\n"


def node_command(
    namespace: str = "",
    params: dict | None = None,
    remaps: dict | None = None,
    params_file: str | None = None,
    node_name: str | None = None,
    prelude: str | None = None,
) -> list[str]:
    """The register_node command line; with `prelude`, Python code run before the node's main
    in the same process (tests: a slow step, a module made unimportable)."""
    exe = node_executable() if prelude is None else [sys.executable, "-c", prelude + _MAIN]
    cmd = exe + ["--ros-args"]
    if namespace:
        cmd += ["-r", f"__ns:={namespace}"]
    if node_name:
        cmd += ["-r", f"__node:={node_name}"]
    for k, v in (remaps or {}).items():
        cmd += ["-r", f"{k}:={v}"]
    if params_file:
        cmd += ["--params-file", str(params_file)]
    for k, v in (params or {}).items():
        cmd += ["-p", f"{k}:={_param_text(v)}"]
    return cmd


class NodeProcess:
    """register_node in a subprocess; output goes to a log file (`output()`)."""

    def __init__(
        self,
        namespace: str = "",
        params: dict | None = None,
        remaps: dict | None = None,
        params_file: str | None = None,
        env: dict | None = None,
        log_path: str | Path | None = None,
        prelude: str | None = None,
    ):
        self.namespace = namespace
        self.cmd = node_command(namespace, params, remaps, params_file, prelude=prelude)
        self.env = ros_env(env)
        self._owns_log = log_path is None  # a temporary file, removed by stop()
        if log_path is None:
            fd, log_path = tempfile.mkstemp(prefix="register_node_", suffix=".log")
            os.close(fd)
        self.log_path = Path(log_path)
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None
        self._final_output: str | None = None

    def start(self) -> "NodeProcess":
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            self.cmd, env=self.env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        return self

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self) -> str:
        """What the node printed so far (all of it once stopped)."""
        if self._final_output is not None:
            return self._final_output
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for_output(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.output():
                return True
            if not self.alive():
                return text in self.output()
            time.sleep(0.05)
        return False

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> int | None:
        """Send `sig`, wait up to `timeout` s (then SIGKILL); returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.returncode = self.proc.returncode
        if self._final_output is None:
            self._log.close()
            self._final_output = self.output()
            if self._owns_log:
                self.log_path.unlink(missing_ok=True)
        return self.returncode

    def __enter__(self) -> "NodeProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def process_usage(pid: int) -> dict:
    """CPU time (user + system, s) and resident memory (bytes) of a process, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    rss = 0
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) * 1024
    return {"cpu_s": cpu, "rss_bytes": rss}


# -- the client node ------------------------------------------------------------------------------
class RegistrationClient:
    """A node that talks to one register_node (by namespace) over DDS.

    Publishes clouds on `points` (consecutive) or `source_points` / `target_points` (pair) with
    sensor-data QoS, and collects `pose`, `odometry`, `path` and the node's /diagnostics statuses
    (filtered by status name), each with its receive time (time.monotonic()). Diagnostics and poses
    are indexed by the input's stamp ("sec.nanosec") so that a test can wait for a given scan;
    the node's idle heartbeats (statuses with a `state` value) are kept apart in `heartbeats`.
    With `clouds` it also collects `registered_scan` (`scans`) and `local_map` (`local_maps`,
    transient local as the node publishes it). Call `rclpy.init()` first; `close()` stops the
    spin thread and destroys the node.
    """

    def __init__(self, namespace: str, node_name: str = "register_node", context=None, clouds: bool = False):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
        from sensor_msgs.msg import PointCloud2

        from ..app.clouds import MAP_TOPIC, SCAN_TOPIC
        from . import messages

        self.m = messages
        self._drive_epoch: float | None = None  # time.monotonic() of a drive's t = 0 (drive_cloud)
        self.namespace = namespace.rstrip("/")
        self.status_name = f"dipr_ros: {(self.namespace + '/' + node_name).lstrip('/')}"
        self.node_fqn = f"{self.namespace}/{node_name}"
        self.node = rclpy.create_node(
            f"dipr_client_{uuid.uuid4().hex[:8]}", namespace=self.namespace or "/", context=context
        )
        self.pubs = {
            t: self.node.create_publisher(PointCloud2, t, qos_profile_sensor_data)
            for t in ("points", "source_points", "target_points")
        }
        self._cond = threading.Condition()
        self.poses: list = []  # (t_recv, PoseStamped)
        self.odometry: list = []
        self.paths: list = []
        self.scans: list = []  # (t_recv, PointCloud2) of registered_scan (with `clouds`)
        self.local_maps: list = []
        self.diagnostics: list = []  # (t_recv, status, values)
        self.heartbeats: list = []  # (t_recv, status, values)
        self.diag_by_stamp: dict = {}
        self.pose_by_stamp: dict = {}
        self.sent: dict = {}  # stamp key -> time.monotonic() at publish
        qos = QoSProfile(depth=1000)
        self._subs = [
            self.node.create_subscription(PoseStamped, "pose", self._on_pose, qos),
            self.node.create_subscription(Odometry, "odometry", self._record(self.odometry), qos),
            self.node.create_subscription(PathMsg, "path", self._record(self.paths), qos),
            self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos),
        ]
        if clouds:
            latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self._subs += [
                self.node.create_subscription(PointCloud2, SCAN_TOPIC, self._record(self.scans), qos),
                self.node.create_subscription(PointCloud2, MAP_TOPIC, self._record(self.local_maps), latched),
            ]
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True, name="dipr_client_spin")
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception:  # shutdown while spinning
            pass

    def _record(self, store: list):
        def cb(msg):
            with self._cond:
                store.append((time.monotonic(), msg))
                self._cond.notify_all()

        return cb

    def _on_pose(self, msg) -> None:
        with self._cond:
            t = time.monotonic()
            self.poses.append((t, msg))
            self.pose_by_stamp[self.m.stamp_key(msg.header.stamp)] = (t, msg)
            self._cond.notify_all()

    def _on_diag(self, msg) -> None:
        t = time.monotonic()
        with self._cond:
            for st in msg.status:
                if st.name != self.status_name:
                    continue
                values = self.m.status_values(st)
                rec = (t, st, values)
                if "state" in values:
                    self.heartbeats.append(rec)
                    continue
                self.diagnostics.append(rec)
                self.diag_by_stamp.setdefault(values.get("stamp", ""), []).append(rec)
            self._cond.notify_all()

    # -- waiting ---------------------------------------------------------------------------------
    def wait_until(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))
        return True

    def wait_connected(
        self, topics=("points",), timeout: float = 30.0, node: NodeProcess | None = None
    ) -> bool:
        """Until the node's subscriptions on `topics` and its pose / diagnostics publishers are
        matched (the node process, when given, must stay alive)."""
        end = time.monotonic() + timeout
        pose_topic = f"{self.namespace}/pose"
        while time.monotonic() < end:
            if node is not None and not node.alive():
                return False
            if (
                all(self.pubs[t].get_subscription_count() > 0 for t in topics)
                and self.node.count_publishers(pose_topic) > 0
                and self._subs[3].get_publisher_count() > 0
            ):
                time.sleep(0.3)  # let the other side finish matching too
                return True
            time.sleep(0.05)
        return False

    def wait_diag(self, key: str, timeout: float):
        """The first diagnostic (t_recv, status, values) for input stamp `key`, or None."""
        ok = self.wait_until(lambda: key in self.diag_by_stamp, timeout)
        return self.diag_by_stamp[key][0] if ok else None

    # -- publishing ------------------------------------------------------------------------------
    def now(self):
        return self.node.get_clock().now().to_msg()

    def publish(self, msg, topic: str = "points") -> str:
        key = self.m.stamp_key(msg.header.stamp)
        self.sent[key] = time.monotonic()
        self.pubs[topic].publish(msg)
        return key

    def cloud(self, points: np.ndarray, frame_id: str = "velodyne", stamp=None, **kw):
        return self.m.point_cloud2(points, frame_id, self.now() if stamp is None else stamp, **kw)

    def drive_cloud(self, drive: dict, k: int, frame_id: str = "velodyne", **kw):
        """Scan `k` of a simulated drive (dipr_ros.sim.lidar_drive), stamped now but no sooner
        than the drive's own clock (its stamps, counted from the first drive scan this client
        made) allows: waits if needed, so that the node never sees the drive faster than it is,
        however quickly it processes."""
        t = float(drive["stamps"][k])
        if self._drive_epoch is None:
            self._drive_epoch = time.monotonic() - t
        time.sleep(max(0.0, self._drive_epoch + t - time.monotonic()))
        return self.cloud(drive["scans"][k], frame_id, **kw)

    def publish_points(
        self, points: np.ndarray, topic: str = "points", frame_id: str = "velodyne", stamp=None, **kw
    ) -> str:
        return self.publish(self.cloud(points, frame_id, stamp, **kw), topic)

    def send_until_processed(
        self, msgs: list, timeout: float = 60.0, resend: float = 15.0, key: str | None = None
    ):
        """Publish (topic, msg) pairs until the node reports a diagnostic for stamp `key` (default:
        the first message's); best-effort delivery right after discovery can drop a message.
        Returns the diagnostic (t_recv, status, values) or None."""
        key = key or self.m.stamp_key(msgs[0][1].header.stamp)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for topic, msg in msgs:
                self.publish(msg, topic)
            got = self.wait_diag(key, min(resend, max(end - time.monotonic(), 0.0)))
            if got is not None:
                return got
        return None

    # -- services --------------------------------------------------------------------------------
    def call_reset(self, timeout: float = 10.0):
        return self.call_trigger("reset", timeout)

    def call_save_map(self, timeout: float = 30.0):
        return self.call_trigger("save_map", timeout)

    def call_trigger(self, service: str, timeout: float = 10.0):
        """The response of the node's std_srvs/Trigger service `~/<service>`, or None."""
        from std_srvs.srv import Trigger

        cli = self.node.create_client(Trigger, f"{self.node_fqn}/{service}")
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                return None
            return self._call(cli, Trigger.Request(), timeout)
        finally:
            self.node.destroy_client(cli)

    def set_parameters(self, values: dict, timeout: float = 10.0) -> list:
        """Set the node's parameters one by one (a value or an rclpy Parameter, e.g. to give
        an empty array its type); [(name, successful, reason)]."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        cli = self.node.create_client(SetParameters, f"{self.node_fqn}/set_parameters")
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"{self.node_fqn}/set_parameters not available")
            out = []
            for name, value in values.items():
                param = value if isinstance(value, Parameter) else Parameter(name, value=value)
                req = SetParameters.Request(parameters=[param.to_parameter_msg()])
                res = self._call(cli, req, timeout)
                if res is None:
                    raise TimeoutError(f"set_parameters({name}) timed out")
                out.append((name, res.results[0].successful, res.results[0].reason))
            return out
        finally:
            self.node.destroy_client(cli)

    def get_parameters(self, names: list, timeout: float = 10.0) -> dict:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        cli = self.node.create_client(GetParameters, f"{self.node_fqn}/get_parameters")
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"{self.node_fqn}/get_parameters not available")
            res = self._call(cli, GetParameters.Request(names=list(names)), timeout)
            return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}
        finally:
            self.node.destroy_client(cli)

    def describe_parameters(self, names: list, timeout: float = 10.0) -> dict:
        """name -> rcl_interfaces/ParameterDescriptor of the node's parameters."""
        from rcl_interfaces.srv import DescribeParameters

        cli = self.node.create_client(DescribeParameters, f"{self.node_fqn}/describe_parameters")
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"{self.node_fqn}/describe_parameters not available")
            res = self._call(cli, DescribeParameters.Request(names=list(names)), timeout)
            return {d.name: d for d in res.descriptors}
        finally:
            self.node.destroy_client(cli)

    @staticmethod
    def _call(cli, request, timeout: float):
        fut = cli.call_async(request)
        end = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.01)
        return fut.result() if fut.done() else None

    def close(self) -> None:
        self._executor.shutdown(timeout_sec=5.0)
        self._thread.join(10.0)
        self.node.destroy_node()


def pose_matrix(msg) -> np.ndarray:
    """4x4 of a PoseStamped / Odometry message."""
    from .messages import pose_to_transform

    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    return pose_to_transform(pose)
