"""Test helpers: the inputs of dipr_ros.io.readers written from clouds / a rosbag2's messages: scan
folders of each format, times.txt, TUM files and ROS 1 bags (rosbags' rosbag1 writer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dipr_ros.core.geometry import rotation_to_quaternion
from dipr_ros.io.readers.sources import ros1_typestore

from test_readers_clouds import WRITERS

__all__ = ["WRITERS", "write_folder", "write_ros1_bag", "write_tum"]


def write_folder(folder: Path, clouds, suffix: str, stamps=None) -> Path:
    """clouds [(points, intensity)] as scan_NNNN<suffix> files (+ times.txt of stamps ns)."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, (pts, inten) in enumerate(clouds):
        WRITERS[suffix](folder / f"scan_{i:04d}{suffix}", pts, inten)
    if stamps is not None:
        (folder / "times.txt").write_text("".join(f"{s // 10**9}.{s % 10**9:09d}\n" for s in stamps))
    return folder


def write_tum(path: Path, poses) -> Path:
    """[(stamp ns, 4x4)] as a TUM file (exact stamps, repr floats)."""
    lines = []
    for ns, T in poses:
        q = rotation_to_quaternion(np.asarray(T)[:3, :3])
        vals = " ".join(repr(float(v)) for v in (*T[:3, 3], *q))
        lines.append(f"{ns // 10**9}.{ns % 10**9:09d} {vals}\n")
    path.write_text("".join(lines))
    return path


def _ros1(msg, ts, seq: int):
    """A ROS 2 (rosbags) message as its ROS 1 Noetic counterpart (headers get a seq)."""
    name = getattr(msg, "__msgtype__", None)
    if name is None or name not in ts.fielddefs:
        return msg  # a plain value or array
    cls = ts.types[name]
    kw = {}
    for field in cls.__dataclass_fields__:
        if field == "__msgtype__":
            continue
        if name == "std_msgs/msg/Header" and field == "seq":
            kw[field] = seq
            continue
        value = getattr(msg, field)
        if isinstance(value, list):
            value = [_ros1(v, ts, seq) for v in value]
        else:
            value = _ros1(value, ts, seq)
        kw[field] = value
    return cls(**kw)


def write_ros1_bag(path: Path, items) -> Path:
    """items [(topic, bag time ns, msgtype, ROS 2 rosbags message)] as a ROS 1 .bag."""
    from rosbags.rosbag1 import Writer

    ts = ros1_typestore()
    conns = {}
    with Writer(path) as w:
        for k, (topic, t, msgtype, msg) in enumerate(items):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(_ros1(msg, ts, k), msgtype))
    return path
