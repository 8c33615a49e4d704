"""What register_node's worker does with one job, without ROS: decode the PointCloud2 message(s),
run the odometry step (consecutive mode) or the registration (pair mode), and diagnose it.

The algorithms are the core's (`ScanOdometry`, `DiprPipeline`, `diagnose`); this module only
routes a job through them and turns every failure into an ERROR diagnosis, so that one bad
message never stops the node.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core import covariance as cov
from ..core.diagnostics import ERROR, OK, WARN, Diagnosis, diagnose
from ..core.errors import DiprError
from ..core.geometry import inverse_transform
from ..core.odometry import ScanOdometry
from ..core.pipeline import DiprPipeline
from ..io.pointcloud2 import CloudDecodeError, DecodedCloud, decode
from ..io.stamps import RESET, SKIP, keyframe_rule
from .jobs import Job


@dataclass
class Outcome:
    """The result of one job: what to publish (transform may be None) and its diagnosis."""
    job: Job
    diagnosis: Diagnosis
    transform: np.ndarray | None = None  # odom_T_sensor (consecutive) / T_target_source (pair)
    frame_id: str = ""  # frame of the pose: odom frame / the target's frame
    child_frame_id: str = ""  # the sensor (source) frame
    twist: tuple | None = None  # (linear (3,), angular (3,)) in the child frame, consecutive mode
    keyframe: bool = False
    timings: dict = field(default_factory=dict)  # decode_s, processing_s
    covariance: np.ndarray | None = None  # 6x6 of transform (core.covariance "left" convention)
    twist_covariance: np.ndarray | None = None  # 6x6 of twist, child frame


def decode_points(msg, what: str = "") -> DecodedCloud:
    """Decoded finite points of a PointCloud2 message, or CloudDecodeError naming the problem."""
    prefix = f"{what}: " if what else ""
    try:
        cloud = decode(msg)
    except CloudDecodeError as exc:
        raise CloudDecodeError(f"{prefix}{exc}") from exc
    if len(cloud.points) == 0:
        raise CloudDecodeError(f"{prefix}no finite points: all {cloud.num_total} points have "
                               f"NaN/Inf coordinates")
    return cloud


def twist_between(pose_a: np.ndarray, pose_b: np.ndarray, dt: float) -> tuple | None:
    """(linear, angular) velocity in b's frame moving from pose a to pose b in dt seconds."""
    if not dt > 0:
        return None
    from scipy.spatial.transform import Rotation
    rel = inverse_transform(pose_a) @ pose_b
    return rel[:3, 3] / dt, Rotation.from_matrix(rel[:3, :3]).as_rotvec() / dt


class Frontend:
    """Shared part: diagnosis settings, error handling, timing."""

    mode = ""

    def __init__(self, pipeline: DiprPipeline, min_inliers_warn: int = 30, late_stage_warn: int = 2):
        self.pipeline = pipeline
        self.min_inliers_warn = min_inliers_warn
        self.late_stage_warn = late_stage_warn

    def set_pipeline(self, pipeline: DiprPipeline) -> None:
        self.pipeline = pipeline

    def _diagnose(self, result, extra: dict) -> Diagnosis:
        return diagnose(result, min_inliers_warn=self.min_inliers_warn,
                        late_stage_warn=self.late_stage_warn, extra=extra)

    def process(self, job: Job) -> Outcome:
        """Run one job; never raises (failures become ERROR diagnoses)."""
        t0 = time.perf_counter()
        timings: dict = {}
        try:
            out = self._process(job, timings)
        except (CloudDecodeError, DiprError) as exc:  # bad input: named by the decoder / core
            out = Outcome(job, diagnose(None, error=str(exc)))
        except Exception as exc:  # noqa: BLE001 - keep the node alive, say what happened
            out = Outcome(job, Diagnosis(2, f"internal error: {type(exc).__name__}: {exc}",
                                         {"exit_stage": "failed", "stages_run": "0"}))
        timings["processing_s"] = time.perf_counter() - t0
        out.timings = timings
        return out

    def _process(self, job: Job, timings: dict) -> Outcome:  # pragma: no cover - abstract
        raise NotImplementedError


class ConsecutiveFrontend(Frontend):
    """Scan-to-keyframe odometry: odom_T_sensor of every scan (ScanOdometry)."""

    mode = "consecutive"

    def __init__(self, pipeline: DiprPipeline, keyframe_policy: str = "distance",
                 keyframe_distance: float = 1.0, keyframe_angle_deg: float = 10.0,
                 odom_frame: str = "odom", sensor_frame: str = "", max_stamp_gap: float = 0.0,
                 **kwargs):
        super().__init__(pipeline, **kwargs)
        self.odometry = ScanOdometry(pipeline, keyframe_policy, keyframe_distance,
                                     keyframe_angle_deg)
        self.odom_frame = odom_frame
        self.sensor_frame = sensor_frame
        self.max_stamp_gap = max_stamp_gap  # io.stamps.keyframe_rule
        self.covariance = cov.OdometryCovariance()
        self._last: tuple | None = None  # (stamp, pose) of the last published pose
        self._keyframe_ns: int | None = None  # the keyframe's stamp

    def set_pipeline(self, pipeline: DiprPipeline) -> None:
        super().set_pipeline(pipeline)
        self.odometry.pipeline = pipeline

    def configure(self, keyframe_policy: str, keyframe_distance: float,
                  keyframe_angle_deg: float) -> None:
        """New keyframe rules (values validated by the caller)."""
        self.odometry.policy = keyframe_policy
        self.odometry.keyframe_distance = float(keyframe_distance)
        self.odometry.keyframe_angle_deg = float(keyframe_angle_deg)

    def reset(self) -> None:
        """Forget the trajectory: the next scan becomes the first keyframe at identity."""
        self.odometry.reset()
        self.covariance.reset()
        self._last = None
        self._keyframe_ns = None

    def _process(self, job: Job, timings: dict) -> Outcome:
        child = self.sensor_frame or job.frame_id
        rule, why = keyframe_rule(job.stamp_ns, self._keyframe_ns, self.max_stamp_gap)
        if rule == SKIP:
            values = {"exit_stage": "skipped", "stages_run": "0", "stop_reason": "stamp"}
            return Outcome(job, Diagnosis(ERROR, why, values), None, self.odom_frame, child)
        if rule == RESET:
            self.reset()
        t = time.perf_counter()
        cloud = decode_points(job.msg)
        timings["decode_s"] = time.perf_counter() - t
        upd = self.odometry.step(cloud.points)
        extra = {"scan_index": upd.index, "keyframe": str(upd.keyframe).lower(),
                 "points.decoded": len(cloud.points), "points.invalid": cloud.num_invalid}
        if upd.result is None:  # the first scan: it defines the odom frame
            values = {"exit_stage": "none", "stages_run": "0", "stop_reason": "first_scan"}
            values.update({k: str(v) for k, v in extra.items()})
            diag = Diagnosis(WARN if rule == RESET else OK,
                             f"{why + '; ' if rule == RESET else ''}first scan: keyframe set, "
                             f"pose = identity", values)
        else:
            diag = self._diagnose(upd.result, extra)
        if not upd.registered:
            return Outcome(job, diag, None, self.odom_frame, child)
        if upd.keyframe:
            self._keyframe_ns = job.stamp_ns
        twist = None
        dt = job.stamp - self._last[0] if self._last is not None else 0.0
        if self._last is not None:
            twist = twist_between(self._last[1], upd.pose, dt)
        self._last = (job.stamp, upd.pose)
        out = Outcome(job, diag, upd.pose, self.odom_frame, child, twist, upd.keyframe)
        self._set_covariance(out, upd, dt)
        return out

    def _set_covariance(self, out: Outcome, upd, dt: float) -> None:
        """The pose's and the twist's covariance (core.covariance) of a registered scan."""
        if upd.result is None:  # the odom origin: exact; no motion seen yet
            out.covariance, out.twist_covariance = np.zeros((6, 6)), cov.unknown()
            return
        rel_cov = cov.registration_covariance(upd.relative, upd.result.correspondences)
        keyframe_pose = upd.pose @ inverse_transform(upd.relative)
        out.covariance = self.covariance.update(keyframe_pose, rel_cov, upd.keyframe)
        out.twist_covariance = cov.twist_covariance(rel_cov, upd.relative, dt)


class PairFrontend(Frontend):
    """T_target_source of a source / target pair (the target's decode is cached)."""

    mode = "pair"

    def __init__(self, pipeline: DiprPipeline, **kwargs):
        super().__init__(pipeline, **kwargs)
        self._target_msg = None  # the message whose decode is cached (kept alive: no id reuse)
        self._target_cloud: DecodedCloud | None = None

    def _target(self, msg) -> DecodedCloud:
        if msg is not self._target_msg:
            self._target_msg, self._target_cloud = None, None
            cloud = decode_points(msg, "target cloud")
            self._target_msg, self._target_cloud = msg, cloud
        return self._target_cloud

    def _process(self, job: Job, timings: dict) -> Outcome:
        t = time.perf_counter()
        src = decode_points(job.msg, "source cloud")
        tgt = self._target(job.target_msg)
        timings["decode_s"] = time.perf_counter() - t
        res = self.pipeline.register(src.points, tgt.points)
        extra = {"target_stamp": job.target_stamp_str, "target_frame_id": job.target_frame_id,
                 "points.source_decoded": len(src.points), "points.source_invalid": src.num_invalid,
                 "points.target_decoded": len(tgt.points), "points.target_invalid": tgt.num_invalid}
        diag = self._diagnose(res, extra)
        if not res.success:
            return Outcome(job, diag, None, job.target_frame_id, job.frame_id)
        return Outcome(job, diag, res.transform, job.target_frame_id, job.frame_id,
                       covariance=cov.registration_covariance(res.transform, res.correspondences))
