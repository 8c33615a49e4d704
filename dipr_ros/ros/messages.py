"""Conversions between numpy / core results and ROS 2 messages (rclpy message classes).

Transforms are 4x4 float64 `T_parent_child` (p_parent = R p_child + t); quaternions follow
geometry_msgs (x, y, z, w). Stamps are builtin_interfaces/Time; `stamp_to_sec` / `sec_to_stamp`
convert, and `stamp_key` gives an exact "sec.nanosec" string for matching messages.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped, TransformStamped
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from ..core.diagnostics import Diagnosis
from ..core.geometry import quaternion_to_rotation, rotation_to_quaternion
from ..io.pointcloud2 import CloudFields, encode


# -- time --------------------------------------------------------------------------------------
def sec_to_stamp(t: float) -> Time:
    """builtin_interfaces/Time of `t` seconds (t >= 0)."""
    ns = int(round(float(t) * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_sec(stamp) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def stamp_key(stamp) -> str:
    """Exact text of a stamp ("sec.nanosec", 9 digits), used to match diagnostics to inputs."""
    return f"{int(stamp.sec)}.{int(stamp.nanosec):09d}"


def header(frame_id: str, stamp) -> Header:
    return Header(frame_id=str(frame_id), stamp=stamp if isinstance(stamp, Time) else sec_to_stamp(stamp))


# -- poses ---------------------------------------------------------------------------------------
def transform_to_pose(T: np.ndarray) -> Pose:
    T = np.asarray(T, dtype=np.float64)
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in T[:3, 3])
    q = rotation_to_quaternion(T[:3, :3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
    return p


def _matrix(t, q) -> np.ndarray:
    """4x4 of a translation (x, y, z fields) and a quaternion (x, y, z, w fields)."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation([q.x, q.y, q.z, q.w])
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def pose_to_transform(pose: Pose) -> np.ndarray:
    return _matrix(pose.position, pose.orientation)


def pose_stamped(T: np.ndarray, frame_id: str, stamp) -> PoseStamped:
    return PoseStamped(header=header(frame_id, stamp), pose=transform_to_pose(T))


def odometry(
    T: np.ndarray,
    frame_id: str,
    child_frame_id: str,
    stamp,
    twist=None,
    pose_covariance: np.ndarray | None = None,
    twist_covariance: np.ndarray | None = None,
) -> Odometry:
    """nav_msgs/Odometry: pose in `frame_id`, twist (linear, angular) in `child_frame_id`, with
    6x6 covariances in the message's own convention (zero when not given)."""
    msg = Odometry(header=header(frame_id, stamp), child_frame_id=str(child_frame_id))
    msg.pose.pose = transform_to_pose(T)
    if twist is not None:
        lin, ang = twist
        tw = msg.twist.twist
        tw.linear.x, tw.linear.y, tw.linear.z = (float(v) for v in lin)
        tw.angular.x, tw.angular.y, tw.angular.z = (float(v) for v in ang)
    if pose_covariance is not None:
        msg.pose.covariance = _covariance_field(pose_covariance)
    if twist_covariance is not None:
        msg.twist.covariance = _covariance_field(twist_covariance)
    return msg


def _covariance_field(cov: np.ndarray) -> np.ndarray:
    """A float64[36] row-major field of a 6x6 matrix (symmetrised)."""
    cov = np.asarray(cov, dtype=np.float64)
    return ((cov + cov.T) / 2).reshape(36)


def transform_stamped(T: np.ndarray, parent: str, child: str, stamp) -> TransformStamped:
    msg = TransformStamped(header=header(parent, stamp), child_frame_id=str(child))
    T = np.asarray(T, dtype=np.float64)
    tr, rot = msg.transform.translation, msg.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in T[:3, 3])
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in rotation_to_quaternion(T[:3, :3]))
    return msg


def transform_to_matrix(transform) -> np.ndarray:
    """4x4 of a geometry_msgs/Transform."""
    return _matrix(transform.translation, transform.rotation)


def path(poses: list, frame_id: str, stamp) -> Path:
    """nav_msgs/Path of PoseStamped messages."""
    return Path(header=header(frame_id, stamp), poses=list(poses))


# -- point clouds --------------------------------------------------------------------------------
def cloud_fields_to_msg(cf: CloudFields, frame_id: str, stamp) -> PointCloud2:
    """A PointCloud2 message of any layout (including invalid ones, for tests)."""
    msg = PointCloud2(header=header(frame_id, stamp))
    msg.height, msg.width = int(cf.height), int(cf.width)
    msg.fields = [
        PointField(name=str(f.name), offset=int(f.offset), datatype=int(f.datatype), count=int(f.count))
        for f in cf.fields
    ]
    msg.is_bigendian = bool(cf.is_bigendian)
    msg.point_step, msg.row_step = int(cf.point_step), int(cf.row_step)
    msg.data = bytes(cf.data)
    msg.is_dense = bool(cf.is_dense)
    return msg


def point_cloud2(
    points: np.ndarray,
    frame_id: str,
    stamp,
    intensity: np.ndarray | None = None,
    big_endian: bool = False,
    float64: bool = False,
) -> PointCloud2:
    """A dense (height 1) PointCloud2 of (N, 3) points (x, y, z[, intensity])."""
    return cloud_fields_to_msg(encode(points, intensity, big_endian, float64), frame_id, stamp)


# -- diagnostics ---------------------------------------------------------------------------------
def diagnostic_status(diag: Diagnosis, name: str, hardware_id: str) -> DiagnosticStatus:
    st = DiagnosticStatus(
        level=bytes([int(diag.level)]),
        name=str(name),
        message=str(diag.message),
        hardware_id=str(hardware_id),
    )
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in diag.values.items()]
    return st


def diagnostic_array(statuses: list, stamp) -> DiagnosticArray:
    return DiagnosticArray(header=header("", stamp), status=list(statuses))


def status_level(status: DiagnosticStatus) -> int:
    lv = status.level
    return lv[0] if isinstance(lv, (bytes, bytearray)) else int(lv)


def status_values(status: DiagnosticStatus) -> dict:
    return {kv.key: kv.value for kv in status.values}
