"""Deterministic simulated point clouds shipped as code (no data files).

* :mod:`.scene`: analytic scenes of vectorised primitives, :mod:`.raycast`: an exact ray caster,
* :mod:`.street`: the procedural outdoor street,
* :mod:`.lidar`: spinning multi-beam LiDAR sweeps (HDL-64E and OS1-64 presets),
* :mod:`.rgbd`: indoor rooms and fused depth-camera fragments (3DMatch-like),
* :mod:`.pairs`: registration pairs and drives with ground-truth transforms.

All transforms are 4x4 float64 with ``p_target = R @ p_source + t``.
"""

from .lidar import LidarModel, beam_directions, get_model, hdl64, os1_64, scan, sensor_pose
from .pairs import (
    derive_seed,
    lidar_drive,
    lidar_pair,
    lidar_pairs,
    overlap_ratio,
    relative_yaw_deg,
    rgbd_pair,
    rgbd_pairs,
)
from .raycast import Hits, raycast
from .rgbd import (
    DepthCamera,
    backproject,
    fragment,
    look_at,
    make_room,
    render_depth,
    sample_view,
    view_trajectory,
    voxel_downsample,
)
from .scene import Boxes, Cylinders, Ellipsoids, Ground, Profile1D, Scene, SceneBuilder
from .street import make_street_scene

__all__ = [
    "Boxes",
    "Cylinders",
    "DepthCamera",
    "Ellipsoids",
    "Ground",
    "Hits",
    "LidarModel",
    "Profile1D",
    "Scene",
    "SceneBuilder",
    "backproject",
    "beam_directions",
    "derive_seed",
    "fragment",
    "get_model",
    "hdl64",
    "lidar_drive",
    "lidar_pair",
    "lidar_pairs",
    "look_at",
    "make_room",
    "make_street_scene",
    "os1_64",
    "overlap_ratio",
    "raycast",
    "relative_yaw_deg",
    "render_depth",
    "rgbd_pair",
    "rgbd_pairs",
    "sample_view",
    "scan",
    "sensor_pose",
    "view_trajectory",
    "voxel_downsample",
]
