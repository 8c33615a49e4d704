"""A simulated drive (the dict of dipr_ros.sim.lidar_drive: stamps, scans, intensities, poses)
written as a bag, for tests and benchmarks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .bag_messages import odometry, pointcloud, pose_stamped
from .bag_writer import BagWriter
from .ros_types import CLOUD_TYPE, POSE_STAMPED


@dataclass
class DriveBag:
    """What write_drive_bag wrote."""

    path: Path
    stamps_ns: list
    poses: list  # world_T_sensor (4x4) per scan
    scans: list = field(default_factory=list)  # (N, 3) float32 per scan
    intensities: list = field(default_factory=list)


def write_drive_bag(
    path: str | Path,
    drive: dict,
    storage: str = "sqlite3",
    cloud_topic: str = "/velodyne_points",
    gt_topic: str | None = "/ground_truth/velodyne_pose",
    frame_id: str = "velodyne",
    world_frame: str = "world",
    start_ns: int = 1_700_000_000_000_000_000,
    gt_type: str = POSE_STAMPED,
    version: int = 9,
) -> DriveBag:
    """Write a `dipr_ros.sim.lidar_drive` result as a bag: one PointCloud2 per scan and, with
    gt_topic, the ground-truth world_T_sensor as PoseStamped (or Odometry) at the same stamp."""
    stamps = [start_ns + int(round(s * 1e9)) for s in drive["stamps"]]
    with BagWriter(path, storage, version=version) as w:
        w.add_topic(cloud_topic, CLOUD_TYPE)
        if gt_topic:
            w.add_topic(gt_topic, gt_type)
        for k, ns in enumerate(stamps):
            w.write(cloud_topic, ns, pointcloud(ns, frame_id, drive["scans"][k], drive["intensities"][k]))
            if gt_topic:
                T = drive["poses"][k]
                msg = (
                    pose_stamped(ns, world_frame, T)
                    if gt_type == POSE_STAMPED
                    else odometry(ns, world_frame, frame_id, T)
                )
                w.write(gt_topic, ns, msg)
    return DriveBag(
        Path(path), stamps, list(drive["poses"]), list(drive["scans"]), list(drive["intensities"])
    )
