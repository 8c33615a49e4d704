"""Message builders (rosbags dataclasses of the Jazzy typestore) for PointCloud2, PoseStamped,
nav_msgs/Odometry, tf2_msgs/TFMessage, DiagnosticArray and rosgraph_msgs/Clock, and pose extraction from
PoseStamped / PoseWithCovarianceStamped / Odometry / TransformStamped."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..core.geometry import quaternion_to_rotation, rotation_to_quaternion
from . import pointcloud2
from .ros_types import (
    CLOCK,
    CLOUD_TYPE,
    DIAGNOSTIC_ARRAY,
    ODOMETRY,
    POSE_COV_STAMPED,
    POSE_STAMPED,
    POSE_TYPES,
    TF_MESSAGE,
    TRANSFORM_STAMPED,
    BagError,
    stamp_to_ns,
    typestore,
)


def _types():
    return typestore().types


def make_time(ns: int):
    """builtin_interfaces/Time of integer nanoseconds."""
    s, n = divmod(int(ns), 1_000_000_000)
    return _types()["builtin_interfaces/msg/Time"](sec=int(s), nanosec=int(n))


def make_header(stamp_ns: int, frame_id: str):
    """std_msgs/Header."""
    return _types()["std_msgs/msg/Header"](stamp=make_time(stamp_ns), frame_id=str(frame_id))


def make_pose(T: np.ndarray):
    """geometry_msgs/Pose of a 4x4 transform."""
    t = _types()
    q = rotation_to_quaternion(np.asarray(T)[:3, :3])
    p = np.asarray(T, dtype=np.float64)[:3, 3]
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=t["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )


def pose_stamped(stamp_ns: int, frame_id: str, T: np.ndarray):
    """geometry_msgs/PoseStamped."""
    return _types()[POSE_STAMPED](header=make_header(stamp_ns, frame_id), pose=make_pose(T))


def odometry(
    stamp_ns: int,
    frame_id: str,
    child_frame_id: str,
    T: np.ndarray,
    linear=(0.0, 0.0, 0.0),
    angular=(0.0, 0.0, 0.0),
):
    """nav_msgs/Odometry: pose T of child in frame, twist in the child frame, zero covariances."""
    t = _types()

    def vec(v):
        return t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    cov = np.zeros(36, dtype=np.float64)
    return t[ODOMETRY](
        header=make_header(stamp_ns, frame_id),
        child_frame_id=str(child_frame_id),
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=make_pose(T), covariance=cov),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=vec(linear), angular=vec(angular)),
            covariance=cov.copy(),
        ),
    )


def tf_message(stamp_ns: int, parent: str, child: str, T: np.ndarray):
    """tf2_msgs/TFMessage of one transform parent -> child (T = parent_T_child)."""
    t = _types()
    pose = make_pose(T)
    p, q = pose.position, pose.orientation
    transform = t["geometry_msgs/msg/Transform"](
        translation=t["geometry_msgs/msg/Vector3"](x=p.x, y=p.y, z=p.z), rotation=q
    )
    stamped = t[TRANSFORM_STAMPED](
        header=make_header(stamp_ns, parent), child_frame_id=str(child), transform=transform
    )
    return t[TF_MESSAGE](transforms=[stamped])


def diagnostic_array(stamp_ns: int, statuses: Sequence[tuple]):
    """diagnostic_msgs/DiagnosticArray of (level, name, message, hardware_id, values dict)."""
    t = _types()
    out = []
    for level, name, message, hardware_id, values in statuses:
        kv = [t["diagnostic_msgs/msg/KeyValue"](key=str(k), value=str(v)) for k, v in values.items()]
        out.append(
            t["diagnostic_msgs/msg/DiagnosticStatus"](
                level=int(level),
                name=str(name),
                message=str(message),
                hardware_id=str(hardware_id),
                values=kv,
            )
        )
    return t[DIAGNOSTIC_ARRAY](header=make_header(stamp_ns, ""), status=out)


def clock(ns: int):
    """rosgraph_msgs/Clock."""
    return _types()[CLOCK](clock=make_time(ns))


def pointcloud(stamp_ns: int, frame_id: str, points: np.ndarray, intensity: np.ndarray | None = None):
    """sensor_msgs/PointCloud2 (x, y, z[, intensity] float32, dense, height 1)."""
    return cloud_message(stamp_ns, frame_id, pointcloud2.encode(np.asarray(points), intensity))


def cloud_message(stamp_ns: int, frame_id: str, lay: pointcloud2.CloudFields):
    """sensor_msgs/PointCloud2 of any layout (invalid ones too, for tests)."""
    t = _types()
    fields = [
        t["sensor_msgs/msg/PointField"](name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
        for f in lay.fields
    ]
    return t[CLOUD_TYPE](
        header=make_header(stamp_ns, frame_id),
        height=lay.height,
        width=lay.width,
        fields=fields,
        is_bigendian=lay.is_bigendian,
        point_step=lay.point_step,
        row_step=lay.row_step,
        data=np.frombuffer(lay.data, dtype=np.uint8),
        is_dense=lay.is_dense,
    )


def _pose_matrix(pose) -> np.ndarray:
    p, q = pose.position, pose.orientation
    qv = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not np.isfinite(qv).all() or np.linalg.norm(qv) < 1e-9:
        raise BagError(f"pose with an invalid quaternion {qv.tolist()}")
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation(qv)
    T[:3, 3] = (p.x, p.y, p.z)
    return T


def pose_of(msg, msgtype: str) -> tuple[int, np.ndarray, str]:
    """(header stamp ns, 4x4 pose, frame_id) of a PoseStamped / PoseWithCovarianceStamped /
    Odometry / TransformStamped message."""
    if msgtype in (POSE_STAMPED,):
        T = _pose_matrix(msg.pose)
    elif msgtype in (POSE_COV_STAMPED, ODOMETRY):
        T = _pose_matrix(msg.pose.pose)
    elif msgtype == TRANSFORM_STAMPED:
        tr, q = msg.transform.translation, msg.transform.rotation
        T = np.eye(4)
        T[:3, :3] = quaternion_to_rotation([q.x, q.y, q.z, q.w])
        T[:3, 3] = (tr.x, tr.y, tr.z)
    else:
        raise BagError(f"{msgtype} carries no pose; expected one of {list(POSE_TYPES)}")
    return stamp_to_ns(msg.header.stamp), T, str(msg.header.frame_id)
