"""Scan-to-keyframe LiDAR odometry on top of the pipeline (the node's and the replay's front-end)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, InputError
from .geometry import relative_rotation_error
from .pipeline import DiprPipeline, Result

KEYFRAME_POLICIES = ("distance", "angle", "always")


@dataclass
class OdometryUpdate:
    """What one scan did to the trajectory."""
    pose: np.ndarray  # (4, 4) odom_T_sensor of this scan
    relative: np.ndarray | None  # (4, 4) keyframe_T_sensor, None for the first scan / a failure
    result: Result | None  # the registration (None for the first scan)
    registered: bool  # a transform was found and applied
    keyframe: bool  # this scan became the new keyframe
    index: int  # scan counter, 0-based


class ScanOdometry:
    """Registers each scan against the latest keyframe and accumulates odom_T_sensor.

    Keyframe policy: 'always' (every registered scan), 'distance' (moved >= keyframe_distance m or
    turned >= keyframe_angle_deg from the keyframe), 'angle' (turned >= keyframe_angle_deg).
    A failed registration keeps the previous pose (constant position) and the keyframe.
    """

    def __init__(self, pipeline: DiprPipeline, keyframe_policy: str = "distance",
                 keyframe_distance: float = 1.0, keyframe_angle_deg: float = 10.0):
        if keyframe_policy not in KEYFRAME_POLICIES:
            raise ConfigError(f"keyframe_policy: {keyframe_policy!r} is not one of "
                              f"{list(KEYFRAME_POLICIES)}")
        if keyframe_distance < 0 or keyframe_angle_deg < 0:
            raise ConfigError("keyframe_distance and keyframe_angle_deg must be >= 0")
        self.pipeline = pipeline
        self.policy = keyframe_policy
        self.keyframe_distance = keyframe_distance
        self.keyframe_angle_deg = keyframe_angle_deg
        self.reset()

    def reset(self) -> None:
        """Forget the keyframe and the trajectory (the next scan starts at identity)."""
        self._keyframe: np.ndarray | None = None
        self._keyframe_pose = np.eye(4)
        self.pose = np.eye(4)
        self.count = 0

    def _is_new_keyframe(self, rel: np.ndarray) -> bool:
        if self.policy == "always":
            return True
        angle = relative_rotation_error(rel, np.eye(4))
        if angle >= self.keyframe_angle_deg:
            return True
        return self.policy == "distance" and float(np.linalg.norm(rel[:3, 3])) >= self.keyframe_distance

    def step(self, points: np.ndarray) -> OdometryUpdate:
        """Process one scan (N, 3) in the sensor frame. InputError leaves the state unchanged."""
        index = self.count
        if self._keyframe is None:
            # validate through the pipeline's own checks before accepting a first keyframe
            self.pipeline.check_cloud(points, "scan")
            self._keyframe = np.asarray(points)
            self.count += 1
            return OdometryUpdate(self.pose.copy(), None, None, True, True, index)
        result = self.pipeline.register(points, self._keyframe)
        self.count += 1
        if not result.success:
            return OdometryUpdate(self.pose.copy(), None, result, False, False, index)
        rel = result.transform
        self.pose = self._keyframe_pose @ rel
        new_kf = self._is_new_keyframe(rel)
        if new_kf:
            self._keyframe = np.asarray(points)
            self._keyframe_pose = self.pose.copy()
        return OdometryUpdate(self.pose.copy(), rel, result, True, new_kf, index)


__all__ = ["KEYFRAME_POLICIES", "InputError", "OdometryUpdate", "ScanOdometry"]
