"""Scan-to-keyframe LiDAR odometry on top of the pipeline (the node's and the replay's front-end).

Each scan is prepared once (`DiprPipeline.prepare`): as the source of its own registration and,
when it becomes the keyframe, as the target of the next ones. A constant-velocity prediction is
passed to `register` as a gated prior; when its check fails the full global pipeline runs, so
dropped scans and jumps are still bridged.

A step that fails (or is rejected by the motion limits) is retried, the first retry that works
being used (`OdometryUpdate.recovery`): without the prior (when the prior's stage was kept; a
rejected prior already ran the global pipeline), against the previous registered scan (when it
is not the keyframe: it is nearer), and from the constant-velocity prediction against the local
map with a wide correspondence distance, then refined as usual. A step that no retry saves
is predicted by constant velocity (not registered); after `odometry.max_failures` of them in a
row the odometry re-anchors: the current scan becomes the keyframe at the predicted pose, the
local map starts again from it (a map placed by the old anchor would pull the refinement towards
a copy of the scene offset by the gap's error), and the trajectory goes on ('tracking lost').
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import data_scale
from .config import KEYFRAME_POLICIES, OdometryConfig, from_dict
from .deskew import deskew
from .errors import ConfigError, InputError
from .geometry import inverse_transform, relative_rotation_error
from .local_map import LocalMap, Refinement
from .motion import ConstantVelocity
from .ops import estimate_normals
from .pipeline import DiprPipeline, PreparedCloud, Result


@dataclass
class OdometryUpdate:
    """What one scan did to the trajectory."""

    pose: np.ndarray  # (4, 4) odom_T_sensor of this scan
    relative: np.ndarray | None  # (4, 4) keyframe_T_sensor, None for the first scan / a failure
    result: Result | None  # the registration (None for the first scan)
    registered: bool  # a transform was found and applied
    keyframe: bool  # this scan became the new keyframe
    index: int  # scan counter, 0-based
    predicted: np.ndarray | None = None  # (4, 4) keyframe_T_sensor the motion model expected
    refinement: Refinement | None = None  # the local map refinement of the DIPR estimate
    rejected: str = ""  # why a registered step was not used (beyond the motion limits)
    scan: PreparedCloud | None = None  # the scan as registered (deskewed), when it was
    # how a failed step was saved: '' (it was not: the first try worked, or nothing did), one of
    # RECOVERIES, or 'reanchor' (max_failures in a row: the scan is the new keyframe, unregistered)
    recovery: str = ""
    retries: tuple = ()  # ((retry, why it did not work or ''), ...) in the order tried
    failures: int = 0  # steps in a row that failed every retry, this one included
    reference: np.ndarray | None = None  # (4, 4) odom_T_ of the scan `result` registered against
    failure: str = ""  # why the registration against the keyframe was not used, when retried


RECOVERIES = ("no_prior", "previous_scan", "local_map")  # the retries of a failed step, in order
REANCHOR = "reanchor"


class ScanOdometry:
    """Registers each scan against the latest keyframe and accumulates odom_T_sensor.

    Keyframe policy: 'always' (every registered scan), 'distance' (moved >= keyframe_distance m or
    turned >= keyframe_angle_deg from the keyframe), 'angle' (turned >= keyframe_angle_deg).
    A failed registration is retried (module doc); one that no retry saves keeps the keyframe
    and predicts the pose, and max_failures of them in a row re-anchor the odometry.
    `config` defaults to the pipeline's `odometry` section; keyword arguments override its fields.
    """

    def __init__(self, pipeline: DiprPipeline, config: OdometryConfig | None = None, **overrides):
        self.scale = 1.0  # of the resolution lengths, from the first scan (dipr_ros.core.data_scale)
        self.pipeline = self._base_pipeline = pipeline
        self.configure(config or pipeline.cfg.odometry, **overrides)
        self.reset()

    def configure(self, config: OdometryConfig | None = None, **overrides) -> None:
        """New odometry settings (validated; the trajectory is kept; the data's scale applies)."""
        base = dataclasses.asdict(config or self._base_config)
        unknown = sorted(set(overrides) - set(base))
        if unknown:
            raise ConfigError(f"unknown odometry setting '{unknown[0]}'; known: {sorted(base)}")
        self._base_config = from_dict(OdometryConfig, {**base, **overrides}, "odometry.")
        self.config = data_scale.scaled(self._base_config, self.scale)
        if hasattr(self, "map"):
            self.map.cfg = self.config.local_map

    def reset(self) -> None:
        """Forget the keyframe and the trajectory (the next scan starts at identity and sets the
        data's scale again)."""
        if self.scale != 1.0:
            self.scale, self.pipeline, self.config = 1.0, self._base_pipeline, self._base_config
        self._keyframe: PreparedCloud | None = None
        self._keyframe_pose = np.eye(4)
        self.pose = np.eye(4)
        self.count = 0
        self._last: tuple | None = None  # (stamp, pose) of the last registered scan
        self._previous: tuple | None = None  # (PreparedCloud, pose) of the last registered scan
        self.failures = 0  # steps in a row that failed every retry
        self.tracking_lost = 0  # re-anchors since the reset
        self.motion = ConstantVelocity()
        self.map = LocalMap(self.config.local_map)

    def set_pipeline(self, pipeline: DiprPipeline) -> None:
        """Register with another pipeline from now on (the keyframe is re-prepared if needed; the
        data's scale applies to it)."""
        self._base_pipeline = pipeline
        self.pipeline = pipeline = self._scaled_pipeline(self.scale)
        previous_is_keyframe = self._previous is not None and self._previous[0] is self._keyframe
        if self._keyframe is not None and self._keyframe.key != pipeline.key:
            self._keyframe = pipeline.prepare(self._keyframe.points, "keyframe")
        if previous_is_keyframe:
            self._previous = (self._keyframe, self._previous[1])
        elif self._previous is not None and self._previous[0].key != pipeline.key:
            self._previous = (pipeline.prepare(self._previous[0].points, "scan"), self._previous[1])

    def _scaled_pipeline(self, factor: float) -> DiprPipeline:
        base = self._base_pipeline
        return base if factor == 1.0 else DiprPipeline(data_scale.scaled(base.cfg, factor))

    def _set_scale(self, points: np.ndarray) -> None:
        """The resolution lengths from the first scan's point spacing (pyramid.spacing_voxels);
        the learned matcher keeps the lengths its network was trained at."""
        cfg = self._base_pipeline.cfg
        if cfg.matcher.name != "fpfh":
            return
        factor = data_scale.length_scale(points, cfg.pyramid.voxel_size, cfg.pyramid.spacing_voxels)
        if factor != self.scale:
            self.scale = factor
            self.pipeline = self._scaled_pipeline(factor)
            self.config = data_scale.scaled(self._base_config, factor)
            self.map = LocalMap(self.config.local_map)

    def prepare(self, points, times: np.ndarray | None = None) -> PreparedCloud:
        """A scan prepared for `step` (lets a caller prepare the next scan ahead, e.g. in a thread).

        `times` (N,): seconds of each point after the scan's stamp; with odometry.deskew the points
        are moved to the stamp by the current constant velocity.
        """
        velocity = self._deskew_velocity(times)
        prepared = self.pipeline.prepare(
            points if velocity is None else deskew(points, times, velocity), "scan"
        )
        if times is not None:
            prepared.raw = {"points": points, "times": times, "velocity": velocity}
        return prepared

    def _deskew_velocity(self, times) -> np.ndarray | None:
        """The twist per second (6,) that deskews a scan now, or None (no times, off, no motion)."""
        velocity = self.motion.velocity() if times is not None and self.config.deskew else None
        return None if velocity is None else velocity[0]

    def _current(self, scan: PreparedCloud) -> PreparedCloud:
        """`scan`, prepared again if the pipeline or the deskewing motion changed since it was."""
        raw = scan.raw
        if raw is not None:
            velocity = self._deskew_velocity(raw["times"])
            same = (velocity is None) == (raw["velocity"] is None) and (
                velocity is None or np.array_equal(velocity, raw["velocity"])
            )
            if not same or scan.key != self.pipeline.key:
                return self.prepare(raw["points"], raw["times"])
        elif scan.key != self.pipeline.key:
            return self.prepare(scan.points)
        return scan

    def _is_new_keyframe(self, rel: np.ndarray) -> bool:
        c = self.config
        if c.keyframe_policy == "always":
            return True
        if relative_rotation_error(rel, np.eye(4)) >= c.keyframe_angle_deg:
            return True
        return c.keyframe_policy == "distance" and float(np.linalg.norm(rel[:3, 3])) >= c.keyframe_distance

    def _map_points(self, scan: PreparedCloud) -> tuple[np.ndarray, np.ndarray]:
        """The keyframe points new to the local map (sensor frame) with their normals."""
        c = self.config.local_map
        level = min(c.map_level, scan.pyramid.num_levels - 1)
        pts = scan.pyramid.points[level]  # centred
        new = pts[self.map.missing(pts + scan.origin, self.pose)]
        normals, valid = estimate_normals(pts, scan.pyramid.tree(level), new, c.normal_radius)
        return new[valid] + scan.origin, normals[valid]

    def _set_keyframe(self, scan: PreparedCloud) -> None:
        self._keyframe = scan
        self._keyframe_pose = self.pose.copy()
        if self.config.local_map.enabled:
            self.map.insert(*self._map_points(scan), self.pose)

    @property
    def _refine_mode(self) -> str | None:
        """The pipeline's final refinement of a step: none where the local map refines it."""
        return "none" if self.config.local_map.enabled else None

    def _refine(self, scan: PreparedCloud, pose: np.ndarray) -> Refinement | None:
        c = self.config.local_map
        if not c.enabled:
            return None
        level = min(c.source_level, scan.pyramid.num_levels - 1)
        return self.map.refine(scan.level_points(level), pose)

    def _prediction(self, stamp: float) -> np.ndarray | None:
        """keyframe_T_sensor expected at `stamp` under constant velocity, or None."""
        if not self.config.motion_prior:
            return None
        pose = self.motion.predict(stamp)
        return None if pose is None else inverse_transform(self._keyframe_pose) @ pose

    def step(
        self, scan, stamp: float | None = None, cancel=None, times: np.ndarray | None = None
    ) -> OdometryUpdate:
        """Process one scan: (N, 3) points in the sensor frame (with per-point `times`, see
        `prepare`), or `prepare(points)`.

        `stamp` (s) times the motion model and the speed / turn-rate limits (default: the scan
        counter, then no limits). InputError leaves the state unchanged.
        """
        index = self.count
        timed = stamp is not None
        stamp = float(index if stamp is None else stamp)
        # a scan prepared ahead (e.g. in a thread) before a pipeline change or the last step's motion
        scan = self.prepare(scan, times) if not isinstance(scan, PreparedCloud) else self._current(scan)
        if self._keyframe is None:  # the first scan defines the odometry frame and the scale
            self._set_scale(scan.points)
            scan = self._current(scan)
            self._set_keyframe(scan)
            self.count += 1
            self.motion.update(stamp, self.pose)
            self._last = (stamp, self.pose.copy())
            self._previous = (scan, self.pose.copy())
            return OdometryUpdate(self.pose.copy(), None, None, True, True, index, scan=scan)
        # 1. DIPR against the keyframe, with the constant-velocity prediction as a gated prior
        predicted = self._prediction(stamp)
        result = self.pipeline.register(
            scan, self._keyframe, prior=predicted, cancel=cancel, refine=self._refine_mode
        )
        self.count += 1
        why = result.failure_reason if not result.success else ""
        # 2. a step beyond the motion limits: once more without the prior, then rejected
        rejected = self._implausible(result.transform, stamp) if timed and result.success else ""
        failure = why or rejected
        retries = []
        if rejected and result.prior == "accepted":
            result = self.pipeline.register(scan, self._keyframe, cancel=cancel, refine=self._refine_mode)
            why = self._implausible(result.transform, stamp) if result.success else result.failure_reason
            retries.append((RECOVERIES[0], why))
        elif rejected:
            why = rejected
        if not why:  # 3. refinement against the local map, then the keyframe rule
            refinement = self._refine(scan, self._keyframe_pose @ result.transform)
            pose = self._keyframe_pose @ result.transform if refinement is None else refinement.transform
            recovery = RECOVERIES[0] if retries else ""
            return self._registered(
                scan,
                stamp,
                index,
                pose,
                result,
                predicted,
                refinement,
                recovery,
                retries,
                self._keyframe_pose,
                failure,
            )
        # 4. the other retries (only on failure: the successful path above is unchanged)
        return self._retry(scan, stamp, timed, index, result, predicted, rejected, retries, cancel, failure)

    def _registered(
        self, scan, stamp, index, pose, result, predicted, refinement, recovery, retries, reference, failure
    ) -> OdometryUpdate:
        """Apply a registered pose: motion model, previous scan, keyframe rule."""
        self.pose = pose
        self.failures = 0
        rel = inverse_transform(self._keyframe_pose) @ self.pose
        self.motion.update(stamp, self.pose)
        self._last = (stamp, self.pose.copy())
        self._previous = (scan, self.pose.copy())
        new_kf = self._is_new_keyframe(rel)
        if new_kf:
            self._set_keyframe(scan)
        return OdometryUpdate(
            self.pose.copy(),
            rel,
            result,
            True,
            new_kf,
            index,
            predicted,
            refinement,
            recovery=recovery,
            retries=tuple(retries),
            reference=None if reference is None else reference.copy(),
            failure=failure if recovery else "",
            scan=scan,
        )

    def _retry(
        self, scan, stamp, timed, index, result, predicted, rejected, retries, cancel, failure
    ) -> OdometryUpdate:
        """The retries of a failed step against the previous scan and the local map; else a
        predicted pose, or the re-anchor after max_failures in a row."""
        if scan.degenerate:  # the scan itself is unusable: nothing can register it
            retries.append(("all", f"the scan is degenerate: {scan.degenerate}"))
        else:
            for name, attempt in ((RECOVERIES[1], self._against_previous), (RECOVERIES[2], self._on_map)):
                found, why = attempt(scan, stamp, timed, cancel)
                retries.append((name, why))
                if not why:
                    res, pose, refinement, reference = found
                    return self._registered(
                        scan,
                        stamp,
                        index,
                        pose,
                        result if res is None else res,
                        predicted,
                        refinement,
                        name,
                        retries,
                        reference,
                        failure,
                    )
        # every retry failed: constant velocity, then the re-anchor
        self.failures += 1
        extrapolated = self.motion.predict(stamp)
        self.pose = self.pose.copy() if extrapolated is None else extrapolated
        common = dict(rejected=rejected, retries=tuple(retries), failures=self.failures, failure=failure)
        if self.failures < self.config.max_failures or scan.degenerate:  # never anchor on such a scan
            return OdometryUpdate(self.pose.copy(), None, result, False, False, index, predicted, **common)
        self._reanchor(scan, stamp)
        return OdometryUpdate(
            self.pose.copy(),
            np.eye(4),
            result,
            False,
            True,
            index,
            predicted,
            recovery=REANCHOR,
            scan=scan,
            **common,
        )

    def _against_previous(self, scan, stamp, timed, cancel) -> tuple[tuple | None, str]:
        """((result, pose, refinement, odom_T_previous), '') of the scan registered against the
        previous registered scan (nearer than the keyframe), or (None, why not)."""
        prev = self._previous
        if prev is None or prev[0] is self._keyframe:
            return None, "the previous registered scan is the keyframe"
        expected = self.motion.predict(stamp) if self.config.motion_prior else None
        prior = None if expected is None else inverse_transform(prev[1]) @ expected
        res = self.pipeline.register(scan, prev[0], prior=prior, cancel=cancel, refine=self._refine_mode)
        if not res.success:
            return None, res.failure_reason
        if timed:
            why = self._implausible(inverse_transform(self._keyframe_pose) @ prev[1] @ res.transform, stamp)
            if why:
                return None, why
        refinement = self._refine(scan, prev[1] @ res.transform)
        pose = prev[1] @ res.transform if refinement is None else refinement.transform
        return (res, pose, refinement, prev[1]), ""

    def _on_map(self, scan, stamp, timed, cancel) -> tuple[tuple | None, str]:
        """((None, pose, refinement, None), '') of the prediction found on the local map
        (`_search_map`), or (None, why not)."""
        refinement, why = self._search_map(scan, stamp)
        if not why and timed:
            why = self._implausible(inverse_transform(self._keyframe_pose) @ refinement.transform, stamp)
        if why:
            return None, why
        return (None, refinement.transform, refinement, None), ""

    def _reanchor(self, scan: PreparedCloud, stamp: float) -> None:
        """Tracking lost: `scan` becomes the keyframe at the current (predicted) pose, in a local
        map that starts again from it; the motion model goes on from the prediction."""
        self.tracking_lost += 1
        self.map.reset()
        self.motion.update(stamp, self.pose)
        self._last = (stamp, self.pose.copy())
        self._previous = (scan, self.pose.copy())
        self._set_keyframe(scan)
        self.failures = 0

    def _search_map(self, scan: PreparedCloud, stamp: float) -> tuple[Refinement | None, str]:
        """(the pose found from the constant-velocity prediction (the last pose without one) on the
        local map, '') or (what was tried, why it is not used): a wide search (recovery_threshold,
        at least the refinement's own adaptive distance), then the usual
        refinement from its result, which must overlap the map by recovery_min_overlap and fix
        every direction of translation (acceptance.min_constraint, as a registration must)."""
        c = self.config
        if not c.local_map.enabled:
            return None, "the local map is disabled"
        initial = self.motion.predict(stamp)
        initial = self._last[1] if initial is None else initial
        level = min(c.local_map.source_level, scan.pyramid.num_levels - 1)
        source = scan.level_points(level)  # (N, 3) sensor frame
        wide = self.map.search(source, initial, max(c.recovery_threshold, self.map.threshold()))
        if not wide.accepted:
            return wide, f"map search: {wide.reason}"
        fine = self.map.refine(source, wide.transform, record=False)  # no DIPR estimate to judge
        if not fine.accepted:
            return fine, f"map refinement: {fine.reason}"
        if fine.overlap < c.recovery_min_overlap:
            return (
                fine,
                f"map overlap {fine.overlap:.2f} < odometry.recovery_min_overlap {c.recovery_min_overlap:g}",
            )
        w = np.linalg.eigvalsh(fine.information[3:, 3:])  # (3,) translational information
        weakest = float(w[0] / w[-1]) if w[-1] > 0 else 0.0
        least = self.pipeline.cfg.acceptance.min_constraint
        if weakest < least:
            return fine, f"the map does not fix the translation (constraint {weakest:.4f} < {least:g})"
        return fine, ""

    def _implausible(self, keyframe_T_scan: np.ndarray, stamp: float) -> str:
        """Why the step from the last registered scan to this one is faster than the limits, or ''."""
        last_stamp, last_pose = self._last
        dt = stamp - last_stamp
        if not dt > 0:
            return ""
        step = inverse_transform(last_pose) @ self._keyframe_pose @ keyframe_T_scan
        speed = float(np.linalg.norm(step[:3, 3])) / dt
        turn = relative_rotation_error(step, np.eye(4)) / dt
        c = self.config
        if speed > c.max_speed:
            return (
                f"step of {speed * dt:.2f} m in {dt:.3f} s ({speed:.1f} m/s) is faster than "
                f"odometry.max_speed {c.max_speed:g} m/s"
            )
        if turn > c.max_turn_rate_deg:
            return (
                f"turn of {turn * dt:.1f} deg in {dt:.3f} s ({turn:.0f} deg/s) is faster than "
                f"odometry.max_turn_rate_deg {c.max_turn_rate_deg:g} deg/s"
            )
        return ""


__all__ = ["KEYFRAME_POLICIES", "REANCHOR", "RECOVERIES", "InputError", "OdometryUpdate", "ScanOdometry"]
