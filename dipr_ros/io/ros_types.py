"""The ROS 2 message types of bags: the rosbags typestore of ROS 2 Jazzy, the names of the types
the tools use, stamps, and the error of a bag, topic or type that cannot be used."""

from __future__ import annotations

from functools import lru_cache

from ..core.errors import DiprError

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"
POSE_TYPES = (POSE_STAMPED, ODOMETRY, POSE_COV_STAMPED, TRANSFORM_STAMPED)


class BagError(DiprError):
    """A bag that cannot be read or written, or a topic that is missing or of the wrong type."""


@lru_cache(maxsize=1)
def _jazzy_fielddefs():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def typestore():
    """The shared rosbags typestore of ROS 2 Jazzy (types found in bags are added to it)."""
    return _jazzy_fielddefs()


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time (sec, nanosec) as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_sec(ns: int) -> float:
    """Nanoseconds as float seconds."""
    return ns / 1e9


def register_bag_types(connections, problems: list) -> None:
    """Add the message types the Jazzy typestore lacks from the definitions stored in the bag
    (rosbags connections); a definition that cannot be used is reported in `problems`."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg
    ts = typestore()
    for c in connections:
        if c.msgtype in ts.fielddefs or c.msgdef.format == MessageDefinitionFormat.NONE:
            continue
        try:
            if c.msgdef.format == MessageDefinitionFormat.MSG:
                typs = get_types_from_msg(c.msgdef.data, c.msgtype)
            else:
                sep = "=" * 80 + "\n"
                typs = {}
                parts = c.msgdef.data.split(sep)[1:] if c.msgdef.data.startswith(sep + "IDL: ") \
                    else [None]
                for part in parts:
                    idl = c.msgdef.data if part is None else part.split("\n", 1)[1]
                    typs.update(get_types_from_idl(idl))
            ts.register({k: v for k, v in typs.items() if k not in ts.fielddefs})
        except Exception as exc:  # noqa: BLE001
            problems.append(f"topic {c.topic}: message type {c.msgtype} is not in the "
                            f"Jazzy typestore and its definition in the bag could not "
                            f"be used ({exc})")
