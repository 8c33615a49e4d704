"""Deterministic simulated point clouds shipped as code (no data files).

* :mod:`.scene`: analytic scenes of vectorised primitives, :mod:`.raycast`: an exact ray caster,
* :mod:`.street`, :mod:`.campus`, :mod:`.indoor`: the procedural street, open campus and
  indoor hall + corridor, :mod:`.routes`: smooth trajectories through them,
* :mod:`.scanner`: the Scanner interface and the ray-cast measurement of one frame,
* :mod:`.lidar`: spinning multi-beam LiDARs (VLP-16, HDL-32E, VLP-32C, HDL-64E, OS1-64, OS0-128),
* :mod:`.rosette`: a Livox-Avia-like non-repetitive rosette scanner,
* :mod:`.keyframes`: keyframe clouds voxel-downsampled to 3-5k points,
* :mod:`.sensors`: every sensor by name, :mod:`.sequences`: scan sequences with ground truth for
  (sensor, scene, rate), :mod:`.real_variants`: ring / rate / wedge / voxel variants of a real bag,
* :mod:`.rgbd`: indoor rooms and fused depth-camera fragments (3DMatch-like),
* :mod:`.pairs`: registration pairs and drives with ground-truth transforms,
* :mod:`.far_pairs`: pairs of a sequence by separation, revisits the other way, negatives.

All transforms are 4x4 float64 with ``p_target = R @ p_source + t``.
"""

from .campus import make_campus_scene
from .far_pairs import SEPARATIONS_M, negative_pairs, opposite_pairs, separation_pairs
from .indoor import make_indoor_scene
from .keyframes import KeyframeSpec, keyframe_cloud, voxel_to_count
from .lidar import (
    LidarModel,
    beam_directions,
    get_model,
    hdl32,
    hdl64,
    os0_128,
    os1_64,
    scan,
    sensor_pose,
    vlp16,
    vlp32c,
)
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
from .real_variants import VARIANTS, Variant, apply_variant, real_sequence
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
from .rosette import RosetteScanner, livox_avia
from .routes import Route
from .scanner import Rays, Scanner
from .scene import Boxes, Cylinders, Ellipsoids, Ground, Profile1D, Scene, SceneBuilder
from .sensors import SENSOR_NAMES, Sensor, get_sensor
from .sequences import SCENE_NAMES, SensorSequence, sensor_sequence, sensor_sequences
from .street import make_street_scene

__all__ = [
    "Boxes",
    "Cylinders",
    "DepthCamera",
    "Ellipsoids",
    "Ground",
    "Hits",
    "KeyframeSpec",
    "LidarModel",
    "Profile1D",
    "Rays",
    "RosetteScanner",
    "Route",
    "SCENE_NAMES",
    "SENSOR_NAMES",
    "SEPARATIONS_M",
    "Scanner",
    "Scene",
    "SceneBuilder",
    "Sensor",
    "SensorSequence",
    "VARIANTS",
    "Variant",
    "apply_variant",
    "backproject",
    "beam_directions",
    "derive_seed",
    "fragment",
    "get_model",
    "get_sensor",
    "hdl32",
    "hdl64",
    "keyframe_cloud",
    "lidar_drive",
    "lidar_pair",
    "lidar_pairs",
    "livox_avia",
    "look_at",
    "make_campus_scene",
    "make_indoor_scene",
    "make_room",
    "make_street_scene",
    "negative_pairs",
    "opposite_pairs",
    "os0_128",
    "os1_64",
    "overlap_ratio",
    "raycast",
    "real_sequence",
    "relative_yaw_deg",
    "render_depth",
    "rgbd_pair",
    "rgbd_pairs",
    "sample_view",
    "scan",
    "separation_pairs",
    "sensor_pose",
    "sensor_sequence",
    "sensor_sequences",
    "view_trajectory",
    "vlp16",
    "vlp32c",
    "voxel_downsample",
    "voxel_to_count",
]
