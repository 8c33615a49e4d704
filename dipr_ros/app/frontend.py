"""What register_node's worker does with one job, without ROS: decode the PointCloud2 message(s),
prepare the cloud(s), run the odometry step (consecutive mode) or the registration (pair mode), and
diagnose it.

A job runs in two phases so that a caller can overlap them across two threads: `prepare(job)`
(decode + `DiprPipeline.prepare`: pyramid, descriptors, nodes) and `finish(prepared)`
(registration, diagnosis). `process(job)` runs both. The algorithms are the core's
(`ScanOdometry`, `DiprPipeline`, `diagnose`); this module only routes a job through them and turns
every failure into an ERROR diagnosis, so that one bad message never stops the node.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core import covariance as cov
from ..core.diagnostics import ERROR, LATE_STAGE_WARN, MIN_INLIERS_WARN, OK, WARN, Diagnosis, diagnose
from ..core.errors import Cancelled, DiprError
from ..core.geometry import inverse_transform
from ..core.odometry import REANCHOR, RECOVERIES, ScanOdometry
from ..core.pipeline import DiprPipeline, PreparedCloud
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
    recovery: str = ""  # consecutive mode: how a failed step was saved (core.odometry), or ''
    timings: dict = field(default_factory=dict)  # decode_s, prepare_s, register_s, processing_s
    result: object = None  # the core Result (None for the first scan / bad input)
    covariance: np.ndarray | None = None  # 6x6 of transform (core.covariance "left" convention)
    twist_covariance: np.ndarray | None = None  # 6x6 of twist, child frame
    points: np.ndarray | None = None  # (N, 3) the scan as registered (deskewed), child frame
    local_map: np.ndarray | None = None  # (M, 3) the odometry's local map, frame of `transform`


@dataclass
class PreparedJob:
    """A job after its first phase: decoded and prepared clouds, or the outcome of a failure."""

    job: Job
    cloud: DecodedCloud | None = None  # the scan / the source
    scan: PreparedCloud | None = None
    target: tuple | None = None  # pair mode: (DecodedCloud, PreparedCloud) of the target
    failed: Outcome | None = None
    timings: dict = field(default_factory=dict)


def decode_points(msg, what: str = "") -> DecodedCloud:
    """Decoded finite points of a PointCloud2 message, or CloudDecodeError naming the problem."""
    prefix = f"{what}: " if what else ""
    try:
        cloud = decode(msg)
    except CloudDecodeError as exc:
        raise CloudDecodeError(f"{prefix}{exc}") from exc
    if len(cloud.points) == 0:
        raise CloudDecodeError(
            f"{prefix}no finite points: all {cloud.num_total} points have NaN/Inf coordinates"
        )
    return cloud


def twist_between(pose_a: np.ndarray, pose_b: np.ndarray, dt: float) -> tuple | None:
    """(linear, angular) velocity in b's frame moving from pose a to pose b in dt seconds."""
    if not dt > 0:
        return None
    from scipy.spatial.transform import Rotation

    rel = inverse_transform(pose_a) @ pose_b
    return rel[:3, 3] / dt, Rotation.from_matrix(rel[:3, :3]).as_rotvec() / dt


def _failure(job: Job, exc: Exception) -> Outcome:
    """The ERROR outcome of an exception raised while working on `job`."""
    if isinstance(exc, (CloudDecodeError, DiprError)):  # bad input: named by the decoder / core
        return Outcome(job, diagnose(None, error=str(exc)))
    return Outcome(
        job,
        Diagnosis(
            ERROR, f"internal error: {type(exc).__name__}: {exc}", {"exit_stage": "failed", "stages_run": "0"}
        ),
    )


class Frontend:
    """Shared part: diagnosis settings, error handling, timing."""

    mode = ""

    def __init__(
        self,
        pipeline: DiprPipeline,
        min_inliers_warn: int = MIN_INLIERS_WARN,
        late_stage_warn: int = LATE_STAGE_WARN,
    ):
        self.pipeline = pipeline
        self.min_inliers_warn = min_inliers_warn
        self.late_stage_warn = late_stage_warn

    def set_pipeline(self, pipeline: DiprPipeline) -> None:
        self.pipeline = pipeline

    def _diagnose(self, result, extra: dict) -> Diagnosis:
        return diagnose(
            result, min_inliers_warn=self.min_inliers_warn, late_stage_warn=self.late_stage_warn, extra=extra
        )

    def process(self, job: Job, cancel=None) -> Outcome:
        """Run one job (both phases); never raises (failures become ERROR diagnoses)."""
        return self.finish(self.prepare(job), cancel)

    def prepare(self, job: Job) -> PreparedJob:
        """Phase 1: decode and prepare the job's cloud(s); never raises."""
        t0 = time.perf_counter()
        prepared = PreparedJob(job)
        try:
            self._prepare(prepared)
        except Exception as exc:  # keep the node alive, say what happened
            prepared.failed = _failure(job, exc)
        prepared.timings["prepare_total_s"] = time.perf_counter() - t0
        return prepared

    def finish(self, prepared: PreparedJob, cancel=None) -> Outcome:
        """Phase 2: register and diagnose a prepared job; never raises, except `Cancelled`."""
        t0 = time.perf_counter()
        timings = dict(prepared.timings)
        out = prepared.failed
        if out is None:
            try:
                out = self._finish(prepared, cancel)
            except Cancelled:
                raise
            except Exception as exc:  # keep the node alive, say what happened
                out = _failure(prepared.job, exc)
        timings["register_s"] = time.perf_counter() - t0
        timings["processing_s"] = timings.pop("prepare_total_s", 0.0) + timings["register_s"]
        out.timings = timings
        return out

    def _decode(self, prepared: PreparedJob, msg, what: str = "") -> DecodedCloud:
        t = time.perf_counter()
        cloud = decode_points(msg, what)
        prepared.timings["decode_s"] = prepared.timings.get("decode_s", 0.0) + time.perf_counter() - t
        return cloud

    def _prepare_points(self, prepared: PreparedJob, points, name: str) -> PreparedCloud:
        t = time.perf_counter()
        cloud = self.pipeline.prepare(points, name)
        prepared.timings["prepare_s"] = prepared.timings.get("prepare_s", 0.0) + time.perf_counter() - t
        return cloud

    def _prepare(self, prepared: PreparedJob) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _finish(self, prepared: PreparedJob, cancel) -> Outcome:  # pragma: no cover - abstract
        raise NotImplementedError


class ConsecutiveFrontend(Frontend):
    """Scan-to-keyframe odometry: odom_T_sensor of every scan (ScanOdometry)."""

    mode = "consecutive"

    def __init__(
        self,
        pipeline: DiprPipeline,
        keyframe_policy: str | None = None,
        keyframe_distance: float | None = None,
        keyframe_angle_deg: float | None = None,
        odom_frame: str = "odom",
        sensor_frame: str = "",
        max_stamp_gap: float = 0.0,
        **kwargs,
    ):
        super().__init__(pipeline, **kwargs)
        self.odometry = ScanOdometry(pipeline)
        self.configure(keyframe_policy, keyframe_distance, keyframe_angle_deg)
        self.odom_frame = odom_frame
        self.sensor_frame = sensor_frame
        self.max_stamp_gap = max_stamp_gap  # io.stamps.keyframe_rule
        self.counters = {"prior_accepted": 0, "prior_rejected": 0, "no_prior": 0}
        # failed steps saved by each retry, steps no retry saved, re-anchors ('tracking lost')
        self.counters.update({f"recovered_{k}": 0 for k in RECOVERIES})
        self.counters.update({"steps_failed": 0, "tracking_lost": 0})
        self.covariance = cov.OdometryCovariance()
        self._last: tuple | None = None  # (stamp, pose) of the last published pose
        self._keyframe_ns: int | None = None  # the keyframe's stamp

    def set_pipeline(self, pipeline: DiprPipeline) -> None:
        super().set_pipeline(pipeline)
        self.odometry.set_pipeline(pipeline)

    def configure(
        self,
        keyframe_policy: str | None = None,
        keyframe_distance: float | None = None,
        keyframe_angle_deg: float | None = None,
    ) -> None:
        """New keyframe rules (None keeps a value; validated by ScanOdometry)."""
        given = {
            "keyframe_policy": keyframe_policy,
            "keyframe_distance": keyframe_distance,
            "keyframe_angle_deg": keyframe_angle_deg,
        }
        self.odometry.configure(
            **{k: (float(v) if k != "keyframe_policy" else v) for k, v in given.items() if v is not None}
        )

    def reset(self) -> None:
        """Forget the trajectory: the next scan becomes the first keyframe at identity."""
        self.odometry.reset()
        self.covariance.reset()
        self._last = None
        self._keyframe_ns = None

    def _prepare(self, prepared: PreparedJob) -> None:
        cloud = prepared.cloud = self._decode(prepared, prepared.job.msg)
        t = time.perf_counter()
        prepared.scan = self.odometry.prepare(cloud.points, cloud.time)
        prepared.timings["prepare_s"] = time.perf_counter() - t

    def _count(self, result) -> None:
        if result is None:
            return
        key = (
            "no_prior"
            if not result.prior
            else "prior_accepted"
            if result.prior == "accepted"
            else "prior_rejected"
        )
        self.counters[key] += 1

    def _finish(self, prepared: PreparedJob, cancel) -> Outcome:
        job, cloud = prepared.job, prepared.cloud
        child = self.sensor_frame or job.frame_id
        rule, why = keyframe_rule(job.stamp_ns, self._keyframe_ns, self.max_stamp_gap)
        if rule == SKIP:
            values = {"exit_stage": "skipped", "stages_run": "0", "stop_reason": "stamp"}
            return Outcome(job, Diagnosis(ERROR, why, values), None, self.odom_frame, child)
        if rule == RESET:
            self.reset()
        upd = self.odometry.step(prepared.scan, stamp=job.stamp, cancel=cancel)
        self._count(upd.result)
        self._count_recovery(upd)
        extra = {
            "scan_index": upd.index,
            "keyframe": str(upd.keyframe).lower(),
            "points.decoded": len(cloud.points),
            "points.invalid": cloud.num_invalid,
            "odometry.length_scale": f"{self.odometry.scale:.3g}",
        }
        extra.update({f"odometry.{k}": v for k, v in self.counters.items()})
        if upd.result is not None:
            extra.update(self._recovery_values(upd))
        if upd.refinement is not None:
            extra.update(upd.refinement.values())
        if upd.result is None:  # the first scan: it defines the odom frame
            values = {"exit_stage": "none", "stages_run": "0", "stop_reason": "first_scan"}
            values.update({k: str(v) for k, v in extra.items()})
            diag = Diagnosis(
                WARN if rule == RESET else OK,
                f"{why + '; ' if rule == RESET else ''}first scan: keyframe set, pose = identity",
                values,
            )
        else:
            diag = self._diagnose(upd.result, extra)
        if upd.rejected and not upd.recovery:  # registered, but not a plausible step
            diag = Diagnosis(ERROR, f"step rejected: {upd.rejected}", {**diag.values, "exit_stage": "failed"})
        diag = self._recovery_diagnosis(upd, diag)
        if not upd.registered and upd.recovery != REANCHOR:  # no pose (the prediction is not one)
            return Outcome(job, diag, None, self.odom_frame, child, result=upd.result)
        if upd.keyframe:
            self._keyframe_ns = job.stamp_ns
        twist = None
        dt = job.stamp - self._last[0] if self._last is not None else 0.0
        last = self._last
        if self._last is not None:
            twist = twist_between(self._last[1], upd.pose, dt)
        self._last = (job.stamp, upd.pose)
        out = Outcome(job, diag, upd.pose, self.odom_frame, child, twist, upd.keyframe, result=upd.result)
        out.points, out.local_map = upd.scan.points, self.odometry.map.points
        out.recovery = upd.recovery
        self._set_covariance(out, upd, dt, last)
        return out

    def _count_recovery(self, upd) -> None:
        if upd.recovery in RECOVERIES:
            self.counters[f"recovered_{upd.recovery}"] += 1
        elif upd.result is not None and not upd.registered:
            self.counters["steps_failed"] += 1
            self.counters["tracking_lost"] += upd.recovery == REANCHOR

    @staticmethod
    def _recovery_values(upd) -> dict:
        """Diagnostic values of the retries of a step (odometry.*)."""
        values = {"odometry.recovery": upd.recovery or "none", "odometry.failures_in_a_row": upd.failures}
        for name, why in upd.retries:
            values[f"odometry.retry.{name}"] = why or "used"
        return values

    def _recovery_diagnosis(self, upd, diag: Diagnosis) -> Diagnosis:
        """WARN for a step saved by a retry and for a re-anchor (the gap in tracking is flagged),
        ERROR (as before) for a step no retry saved."""
        first = upd.failure
        if upd.recovery in RECOVERIES:
            message = f"recovered by retry '{upd.recovery}' after: {first}"
            if upd.registered and upd.result is not None and upd.result.success:
                message += f"; {diag.message}"
            return Diagnosis(WARN, message, diag.values)
        if upd.recovery == REANCHOR:
            return Diagnosis(
                WARN,
                f"tracking lost: {self.odometry.config.max_failures} steps in a row failed every "
                f"retry (last: {first}); re-anchored on this scan at the constant-velocity "
                f"prediction (gap in tracking, covariance inflated)",
                {**diag.values, "exit_stage": "reanchor", "tracking_gap": "true"},
            )
        if upd.result is not None and not upd.registered:
            tried = "; ".join(f"{k}: {v}" for k, v in upd.retries)
            note = (
                f" (failure {upd.failures} of {self.odometry.config.max_failures} in a row; retries: {tried})"
            )
            return Diagnosis(diag.level, diag.message + note, diag.values)
        return diag

    def _set_covariance(self, out: Outcome, upd, dt: float, last: tuple | None) -> None:
        """The pose's and the twist's covariance (core.covariance) of a registered scan."""
        if upd.result is None:  # the odom origin: exact; no motion seen yet
            out.covariance, out.twist_covariance = np.zeros((6, 6)), cov.unknown()
            return
        if upd.recovery in ("previous_scan", "local_map", REANCHOR):  # no_prior: as any step
            self._recovered_covariance(out, upd, dt, last)
            return
        rel_cov = cov.registration_covariance(upd.result.transform, upd.result.correspondences)
        keyframe_pose = upd.pose @ inverse_transform(upd.relative)
        out.covariance = self.covariance.update(keyframe_pose, rel_cov, upd.keyframe)
        out.twist_covariance = cov.twist_covariance(rel_cov, upd.relative, dt)

    def _recovered_covariance(self, out: Outcome, upd, dt: float, last: tuple | None) -> None:
        """Covariances of a recovered step: the registration's composed with the previous pose's
        (previous_scan; `reference` is that pose, which the frontend published last),
        the map refinement's added to the keyframe's (local_map), or, on a re-anchor, the
        previous pose's composed with the extrapolation over the gap, taken as wrong by as much as
        it moves (at least a keyframe spacing): the new keyframe's, inherited by every later pose."""
        c = self.odometry.config
        step = inverse_transform(last[1]) @ upd.pose  # (4, 4) since the last published pose
        if upd.recovery == REANCHOR:
            gap = cov.prediction_covariance(step, c.keyframe_distance, c.keyframe_angle_deg)
            out.covariance = self.covariance.reanchor(last[1], gap)
            out.twist_covariance = cov.twist_covariance(gap, step, dt)
            return
        if upd.recovery == "local_map":
            step_cov = cov.point_to_plane_covariance(upd.refinement.information, upd.refinement.residual)
            out.covariance = self.covariance.update_on_map(step_cov, upd.keyframe)
        else:  # registered against the previous scan
            step_cov = cov.registration_covariance(upd.result.transform, upd.result.correspondences)
            out.covariance = self.covariance.update_from_last(upd.reference, step_cov, upd.keyframe)
        out.twist_covariance = cov.twist_covariance(step_cov, step, dt)


class PairFrontend(Frontend):
    """T_target_source of a source / target pair (the target's decode and preparation are cached:
    a latest_target map is described once)."""

    mode = "pair"

    def __init__(self, pipeline: DiprPipeline, **kwargs):
        super().__init__(pipeline, **kwargs)
        self._target_msg = None  # the message whose target is cached (kept alive: no id reuse)
        self._target: tuple | None = None  # (DecodedCloud, PreparedCloud)

    def _prepared_target(self, prepared: PreparedJob) -> tuple:
        msg = prepared.job.target_msg
        cached = self._target
        if msg is not self._target_msg or cached is None or cached[1].key != self.pipeline.key:
            self._target_msg, self._target = None, None
            cloud = self._decode(prepared, msg, "target cloud")
            self._target = (cloud, self._prepare_points(prepared, cloud.points, "target"))
            self._target_msg = msg
        return self._target

    def _prepare(self, prepared: PreparedJob) -> None:
        prepared.cloud = self._decode(prepared, prepared.job.msg, "source cloud")
        prepared.scan = self._prepare_points(prepared, prepared.cloud.points, "source")
        prepared.target = self._prepared_target(prepared)

    def _finish(self, prepared: PreparedJob, cancel) -> Outcome:
        job, src = prepared.job, prepared.cloud
        tgt, tgt_prepared = prepared.target
        source = prepared.scan
        if source.key != self.pipeline.key:  # the pipeline changed after phase 1
            source = self.pipeline.prepare(source.points, "source")
        if tgt_prepared.key != self.pipeline.key:
            tgt_prepared = self.pipeline.prepare(tgt_prepared.points, "target")
        res = self.pipeline.register(source, tgt_prepared, cancel=cancel)
        extra = {
            "target_stamp": job.target_stamp_str,
            "target_frame_id": job.target_frame_id,
            "points.source_decoded": len(src.points),
            "points.source_invalid": src.num_invalid,
            "points.target_decoded": len(tgt.points),
            "points.target_invalid": tgt.num_invalid,
        }
        diag = self._diagnose(res, extra)
        return Outcome(
            job,
            diag,
            res.transform if res.success else None,
            job.target_frame_id,
            job.frame_id,
            result=res,
            covariance=cov.registration_covariance(res.transform, res.correspondences)
            if res.success
            else None,
        )
