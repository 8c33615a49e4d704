"""The ROS 2 message types of bags: the rosbags typestore of ROS 2 Jazzy, the names of the types
the tools use, stamps, and the error of a bag, topic or type that cannot be used."""

from __future__ import annotations

import re
from functools import lru_cache

from ..core.errors import DiprError

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = (POSE_STAMPED, ODOMETRY, POSE_COV_STAMPED, TRANSFORM_STAMPED)
INTERFACE_KINDS = ("msg", "srv", "action")
_IDENTIFIER = r"[A-Za-z][A-Za-z0-9_]*"
_TYPE_NAME = re.compile(rf"({_IDENTIFIER})/({'|'.join(INTERFACE_KINDS)})/({_IDENTIFIER})")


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


def split_type_name(msgtype, kinds: tuple = INTERFACE_KINDS) -> tuple[str, str, str]:
    """(package, kind, name) of a type name 'package/msg/Name' (kind one of `kinds`, package and
    name of letters, digits and '_'); BagError saying what is expected otherwise."""
    m = _TYPE_NAME.fullmatch(msgtype) if isinstance(msgtype, str) else None
    if m is None or m.group(2) not in kinds:
        raise BagError(
            f"message type {msgtype!r} is not a ROS 2 type name: expected "
            f"'package/{'|'.join(kinds)}/Name' of letters, digits and '_'"
        )
    return m.group(1), m.group(2), m.group(3)


def register_bag_types(connections, problems: list) -> None:
    """Add the message types the Jazzy typestore lacks from the definitions stored in the bag
    (rosbags connections), parsed as data and only under ROS 2 type names. A definition that
    cannot be used is reported in `problems`."""
    from rosbags.interfaces import MessageDefinitionFormat

    ts = typestore()
    for c in connections:
        if c.msgtype in ts.fielddefs or c.msgdef.format == MessageDefinitionFormat.NONE:
            continue
        try:
            split_type_name(c.msgtype)
        except BagError as exc:
            problems.append(f"topic {c.topic}: {exc}; its definition in the bag is not used")
            continue
        try:
            typs = _definition_types(c.msgtype, c.msgdef)
            ts.register({k: v for k, v in typs.items() if k not in ts.fielddefs})
        except Exception as exc:
            problems.append(
                f"topic {c.topic}: message type {c.msgtype} is not in the "
                f"Jazzy typestore and its definition in the bag could not "
                f"be used ({exc})"
            )


def _definition_types(msgtype: str, msgdef) -> dict:
    """The types (rosbags parse trees by name) of a connection's message definition; BagError
    when one of them has no ROS 2 type name."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if msgdef.format == MessageDefinitionFormat.MSG:
        typs = get_types_from_msg(msgdef.data, msgtype)
    else:
        sep = "=" * 80 + "\n"
        typs = {}
        parts = msgdef.data.split(sep)[1:] if msgdef.data.startswith(sep + "IDL: ") else [None]
        for part in parts:
            idl = msgdef.data if part is None else part.split("\n", 1)[1]
            typs.update(get_types_from_idl(idl))
    for name in typs:
        split_type_name(name)
    return typs
