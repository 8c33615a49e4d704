"""The replay engine: each cloud of a bag through register_node's ROS-free frontend
(dipr_ros.app.frontend) with the node's parameters, its results written as the node publishes
them, and everything finalised whatever stops the replay."""

from __future__ import annotations

import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ...app.clouds import RunClouds
from ...app.jobs import Job
from ...app.signals import StopSignals
from ...core.diagnostics import LEVEL_NAMES, diagnose
from ...core.errors import DiprError
from ...core.geometry import quaternion_to_rotation, rotation_to_quaternion
from ...core.pipeline import DiprPipeline, Result
from ...core.point_map import PointMap
from ...io.bag_messages import pose_of
from ...io.bag_reader import BagReader
from ...io.map_file import write_map
from ...io.output_files import OutputError
from ...io.readers import GT_TOPIC, default_topic, open_source
from ...io.reporting import Progress
from ...io.ros_types import CLOUD_TYPE, POSE_TYPES, BagError, stamp_to_ns
from ...io.sync import PairMatcher
from .metrics import gt_metrics
from .options import ReplayOptions, check_options
from .outputs import ReplayOutputs
from .plot import PLOT_FILE, plot_trajectory
from .summary import build_summary


def _job(msg, bag_t: int):
    """The node's Job of a (rosbags) PointCloud2 message: stamp from the header (the bag time
    when the header stamp is zero)."""
    ns = stamp_to_ns(msg.header.stamp) or int(bag_t)
    return Job(
        "scan", msg, ns / 1e9, f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}", str(msg.header.frame_id)
    )


def _as_published(T: np.ndarray) -> np.ndarray:
    """T with its rotation replaced by that of its unit quaternion (what a PoseStamped carries),
    so that the TUM, KITTI and bag outputs hold the same pose."""
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = quaternion_to_rotation(rotation_to_quaternion(out[:3, :3]))
    return out


class Replay:
    """One replay run: `run()` processes the bag and returns the summary (also in summary.json).

    hooks: optional callables, 'after_scan'(index, row) after every cloud (a test may raise
    KeyboardInterrupt from it to simulate Ctrl-C)."""

    def __init__(self, opts: ReplayOptions, hooks: dict | None = None, out=print):
        self.o = opts
        self.hooks = hooks or {}
        self.print = out
        self.rows: list[dict] = []
        self.map: PointMap | None = None  # --save-map
        self.problems: list[str] = []
        self.counts = {
            "clouds": 0,
            "decoded": 0,
            "cloud_errors": 0,
            "jobs": 0,
            "pairs": 0,
            "registered": 0,
            "failed": 0,
            "keyframes": 0,
            "gt_messages": 0,
            "gt_errors": 0,
            "unpaired_sources": 0,
            "unpaired_targets": 0,
        }
        self.exit_stages: dict[str, int] = {}
        self.gt: list[tuple[int, np.ndarray]] = []
        self.poses: list[tuple[int, np.ndarray]] = []  # (stamp ns, pose) as written
        self.status = "running"
        self.failure: str | None = None  # the first output that could not be written
        self.wall_s = 0.0
        self.bag_span_ns = [None, None]
        self._last_summary = 0.0
        self._targets = 0  # target clouds seen (pair mode)
        self.status_name = f"dipr_ros: {opts.node_name.strip('/')}"  # as register_node names it

    # -- main loop ------------------------------------------------------------------------------
    def run(self) -> dict:
        o = self.o
        check_options(o)
        reader = self._open_reader()
        with reader:
            self.reader = reader
            if not o.topic:  # a folder of scans: its own topic
                o.topic = default_topic(reader)
            reader.require_topic(o.topic, [CLOUD_TYPE], "cloud (--topic)")
            if o.target_topic:
                reader.require_topic(o.target_topic, [CLOUD_TYPE], "target cloud (--target-topic)")
            if o.gt_topic:
                reader.require_topic(o.gt_topic, POSE_TYPES, "ground-truth (--gt-topic)")
            self.pipeline = DiprPipeline(o.preset, o.overrides)
            self.benchmark = self.pipeline.cfg.benchmark
            self._make_frontend()  # validates the odometry options before any output exists
            self.outputs = ReplayOutputs(o)
            self.map = PointMap(o.map_voxel, o.map_max_points) if o.save_map is not None else None
            # the bag's clouds (throttled as the node's); --save-map keeps its own map above
            self.clouds = RunClouds(
                o.publish_clouds, o.bag_scan_period, o.bag_map_period, False, o.map_voxel, o.map_max_points
            )
            total = reader.topics[o.topic].count
            if o.max_scans:
                total = min(total, o.max_scans) if total else o.max_scans
            self.progress = Progress(total, enabled=o.progress)
            t0 = time.perf_counter()
            self._stop = False
            signals = StopSignals(on_first=self._request_stop).install()
            error = None
            try:
                self._loop(reader)
                self.status = "interrupted" if self._stop else "complete"
            except KeyboardInterrupt:
                self.status = "interrupted"
            except OutputError as exc:
                self._fail(exc)
            except Exception as exc:  # finalise what was written, then re-raise
                self.status, error = "error", exc
                self.problems.append(f"replay stopped by an error: {type(exc).__name__}: {exc}")
            finally:
                self.wall_s = time.perf_counter() - t0
                if self.status == "interrupted":
                    self.problems.append(
                        "interrupted (Ctrl-C / SIGTERM): the outputs hold what was processed until then"
                    )
                signals.ignore()  # finalising is not interrupted
                try:
                    self.progress.close()
                    self.problems[:0] = list(reader.problems)
                    summary = self._finalise()
                finally:
                    signals.restore()
            if error is not None:
                raise error
            if self.failure is not None:
                raise OutputError(self._failure_line())
        return summary

    def _fail(self, exc: OutputError) -> None:
        """An output could not be written: the replay has failed (the first reason is kept)."""
        self.problems.append(f"output failed: {exc}")
        if self.failure is None:
            self.failure = str(exc)
            if self.status != "error":
                self.status = "failed"

    def _failure_line(self) -> str:
        said = (
            "summary.json says failed"
            if self.summary_written
            else f"summary.json could not be written either ({self.summary_error})"
        )
        return (
            f"{self.failure}; stopped after {self.counts['clouds']} cloud(s), the outputs "
            f"in {self.o.out} keep what was written before and {said}"
        )

    def _open_reader(self):
        """The input as a bag's message stream: a rosbag2 is read by BagReader as always; a ROS 1
        bag, a folder of scans and a --gt file by dipr_ros.io.readers."""
        o = self.o
        if o.gt_file is not None:
            o.gt_topic = GT_TOPIC
        return open_source(
            o.bag, o.rate, o.times, o.gt_file, o.gt_format, o.calib, o.topic, target=o.target_folder
        )

    def _request_stop(self) -> None:
        """SIGINT / SIGTERM: stop after the current scan (a second one stops at once). A flag
        rather than KeyboardInterrupt inside the registration: the outputs stay consistent."""
        self._stop = True
        print(
            "\ndipr_replay: stopping after the current scan (again to stop now)", file=sys.stderr, flush=True
        )

    def _make_frontend(self) -> None:
        """The consecutive or pair front-end of the options (ConfigError for bad odometry options)."""
        from ...app.frontend import ConsecutiveFrontend, PairFrontend

        o = self.o
        diag_kw = dict(min_inliers_warn=o.min_inliers_warn, late_stage_warn=o.late_stage_warn)
        if o.mode == "consecutive":
            self.frontend = ConsecutiveFrontend(
                self.pipeline,
                o.keyframe_policy,
                o.keyframe_distance,
                o.keyframe_angle_deg,
                o.odom_frame,
                o.sensor_frame,
                **diag_kw,
            )
            self._kf = None  # (index, stamp ns) of the keyframe
            self._tracked = None  # (index, stamp ns) of the last scan with a pose
            self.gaps: list[dict] = []  # re-anchors ('tracking lost'): where tracking stopped and resumed
        else:
            self.frontend = PairFrontend(self.pipeline, **diag_kw)
            self.matcher = PairMatcher(o.sync_slop, o.pair_policy, o.sync_buffer)

    def _loop(self, reader: BagReader) -> None:
        o = self.o
        topics = (
            [o.topic] + ([o.target_topic] if o.target_topic else []) + ([o.gt_topic] if o.gt_topic else [])
        )
        ahead = ThreadPoolExecutor(1, "dipr_prepare") if o.mode == "consecutive" and o.prefetch else None
        pending = None  # (message, its preparation): finished once the next scan is under way
        clouds = 0
        try:
            for m in reader.messages(topics):  # the bag is read on this thread only
                if self._stop:
                    break
                lo, hi = self.bag_span_ns
                self.bag_span_ns = [
                    m.timestamp if lo is None else min(lo, m.timestamp),
                    m.timestamp if hi is None else max(hi, m.timestamp),
                ]
                if m.topic == o.gt_topic:
                    self._on_gt(reader, m)
                    continue
                if o.max_scans and clouds >= o.max_scans and m.topic == o.topic:
                    break
                clouds += m.topic == o.topic
                if ahead is None:
                    self._on_cloud(reader, m)
                    continue
                # consecutive mode: deserialise, decode and prepare this scan on the second thread
                # while the previous one is registered here
                ready = ahead.submit(self._read_scan, reader, m)
                if pending is not None:
                    self._on_cloud(reader, *pending)
                pending = (m, ready)
            if pending is not None and not self._stop:
                self._on_cloud(reader, *pending)
        finally:
            if ahead is not None:
                ahead.shutdown(wait=False, cancel_futures=True)

    def _read_ahead_gt(self, reader) -> None:
        """After an early stop: the ground truth recorded up to gt_max_gap after the last pose
        (it is often written just after its cloud)."""
        if not self.o.gt_topic or not self.poses or reader.damaged:
            return
        limit = max(s for s, _ in self.poses) + int(self.o.gt_max_gap * 1e9)
        have = {s for s, _ in self.gt}
        try:
            for m in reader.messages([self.o.gt_topic]):
                if m.timestamp > limit:
                    break
                stamp, T, _ = pose_of(reader.deserialize(m), m.msgtype)
                stamp = stamp or m.timestamp
                if stamp not in have:
                    self.gt.append((stamp, T))
                    have.add(stamp)
                    self.counts["gt_messages"] += 1
        except (DiprError, KeyboardInterrupt):
            pass

    def _on_gt(self, reader, m) -> None:
        try:
            stamp, T, _ = pose_of(reader.deserialize(m), m.msgtype)
            if stamp == 0:
                stamp = m.timestamp
            self.gt.append((stamp, T))
            self.counts["gt_messages"] += 1
        except DiprError as exc:
            self.counts["gt_errors"] += 1
            self._problem(f"ground truth at t={m.timestamp} ns skipped: {exc}")

    def _problem(self, text: str) -> None:
        if len(self.problems) < 200:
            self.problems.append(text)
        elif len(self.problems) == 200:
            self.problems.append("(further problems not listed)")

    def _read_scan(self, reader, m):
        """A scan's prepared job (the first phase of the frontend), or the BagError reading it."""
        if m.topic != self.o.topic:
            return None
        try:
            msg = reader.deserialize(m)
        except BagError as exc:  # never reaches the node (DDS drops such bytes)
            return exc
        return self.frontend.prepare(_job(msg, m.timestamp))

    def _on_cloud(self, reader, m, ready=None) -> None:
        o = self.o
        is_source = m.topic == o.topic
        if is_source:
            self.counts["clouds"] += 1
            index = self.counts["clouds"] - 1
        else:
            self._targets += 1
            index = self._targets - 1
        if o.mode == "consecutive":
            prepared = ready.result() if ready is not None else self._read_scan(reader, m)
            if isinstance(prepared, BagError):
                self._bad_cloud(m, index, m.timestamp, "", diagnose(None, error=str(prepared)))
            else:
                self._consecutive(m, index, prepared)
            self.progress.update(self.counts["clouds"], self._note())
            return
        try:
            msg = reader.deserialize(m)
        except BagError as exc:  # never reaches the node (DDS drops such bytes)
            self._bad_cloud(m, index, m.timestamp, "", diagnose(None, error=str(exc)))
            return
        job = _job(msg, m.timestamp)
        item = (msg, index, m.timestamp)
        pairs = (
            self.matcher.add_source(job.stamp, item)
            if is_source
            else self.matcher.add_target(job.stamp, item)
        )
        for p in pairs:
            self._pair(p.source, p.target)
        if is_source:
            self._after(index, self.rows[-1] if self.rows else {})
        self.progress.update(self.counts["clouds"], self._note())

    def _bad_cloud(self, m, index: int, stamp_ns: int, frame: str, diagnosis) -> None:
        self.counts["cloud_errors"] += 1
        self._problem(
            f"{m.topic} cloud at t={m.timestamp} ns skipped: {diagnosis.message.removeprefix('bad input: ')}"
        )
        self._write_diag(m.timestamp, stamp_ns, diagnosis, frame, None)
        self._bump("error")
        self._after(
            index, {"index": index, "topic": m.topic, "stamp": stamp_ns / 1e9, "error": diagnosis.message}
        )

    def _note(self) -> str:
        return f"{self.counts['registered']} ok, {self.counts['failed']} failed" + (
            f", {self.counts['cloud_errors']} bad clouds" if self.counts["cloud_errors"] else ""
        )

    def _bump(self, stage: str) -> None:
        self.exit_stages[stage] = self.exit_stages.get(stage, 0) + 1

    def _after(self, index: int, row: dict) -> None:
        hook = self.hooks.get("after_scan")
        if hook is not None:
            hook(index, row)

    def _process(self, job):
        """(the frontend's outcome of `job` (a Job or a PreparedJob), the pipeline's Result or None
        when none ran)."""
        self.counts["jobs"] += 1
        out = self.frontend.process(job) if isinstance(job, Job) else self.frontend.finish(job)
        return out, out.result

    def _consecutive(self, m, index: int, prepared) -> None:
        job = prepared.job
        out, res = self._process(prepared)
        stamp = stamp_to_ns(job.msg.header.stamp) or m.timestamp
        if res is None and out.transform is None:  # undecodable / unusable scan
            self._bad_cloud(m, index, stamp, job.frame_id, out.diagnosis)
            return
        self.counts["decoded"] += 1
        if out.transform is not None:
            self._write_pose(m.timestamp, stamp, out.frame_id, out.child_frame_id, out.transform, out.twist)
            if self.map is not None:  # the scan as registered (deskewed), at its published pose
                self.map.insert(out.points, self.poses[-1][1])
            due = self.clouds.update(out)
            self.outputs.write_clouds(m.timestamp, stamp, out.frame_id, out.child_frame_id, due)
        row = None
        if res is not None:
            # the registration's target: the keyframe, or the previous scan it was retried against
            target_index, target_stamp = self._tracked if out.recovery == "previous_scan" else self._kf
            row = self._row(index, stamp, target_stamp, target_index, res, out, out.keyframe)
            if out.recovery == "reanchor":
                self._gap(index, stamp)
        self._write_diag(m.timestamp, stamp, out.diagnosis, job.frame_id, out)
        if out.keyframe:
            self._kf = (index, stamp)
            self.counts["keyframes"] += 1
        if out.transform is not None:
            self._tracked = (index, stamp)
        self._after(index, row or {"index": index, "stamp": stamp / 1e9, "first": True})

    def _gap(self, index: int, stamp: int) -> None:
        """A re-anchor on scan `index`: the scans since the last one with a pose had none."""
        last_index, last_stamp = self._tracked
        self.gaps.append(
            {
                "reanchor_index": index,
                "reanchor_stamp": stamp / 1e9,
                "last_tracked_index": last_index,
                "last_tracked_stamp": last_stamp / 1e9,
                "scans_without_pose": index - last_index - 1,
            }
        )
        self._problem(
            f"tracking lost: scans {last_index + 1}..{index - 1} had no pose; re-anchored on scan "
            f"{index} at t={stamp} ns (the trajectory goes on from a predicted pose)"
        )

    def _pair(self, src: tuple, tgt: tuple) -> None:
        s_msg, s_index, s_bag_t = src
        t_msg, t_index, _ = tgt
        s_job, t_job = _job(s_msg, s_bag_t), _job(t_msg, s_bag_t)
        job = Job(
            "pair",
            s_msg,
            s_job.stamp,
            s_job.stamp_str,
            s_job.frame_id,
            target_msg=t_msg,
            target_stamp=t_job.stamp,
            target_stamp_str=t_job.stamp_str,
            target_frame_id=t_job.frame_id,
        )
        out, res = self._process(job)
        s_stamp = stamp_to_ns(s_msg.header.stamp) or s_bag_t
        t_stamp = stamp_to_ns(t_msg.header.stamp) or s_bag_t
        if res is None:
            self.counts["cloud_errors"] += 1
            self._problem(
                f"pair source t={s_stamp} ns / target t={t_stamp} ns not registered: {out.diagnosis.message}"
            )
            self._write_diag(s_bag_t, s_stamp, out.diagnosis, job.frame_id, out)
            self._bump("error")
            return
        self.counts["decoded"] += 1
        if out.transform is not None:
            self._write_pose(s_bag_t, s_stamp, out.frame_id, out.child_frame_id, out.transform)
        self._row(s_index, s_stamp, t_stamp, t_index, res, out, None)
        self._write_diag(s_bag_t, s_stamp, out.diagnosis, job.frame_id, out)

    # -- writing --------------------------------------------------------------------------------
    def _write_pose(self, bag_t: int, stamp: int, frame: str, child: str, T: np.ndarray, twist=None) -> None:
        T = _as_published(T)
        self.outputs.write_pose(bag_t, stamp, frame, child, T, twist)
        self.poses.append((int(stamp), T))

    def _write_diag(self, bag_t: int, stamp: int, d, frame: str, outcome) -> None:
        """The node's DiagnosticStatus: its diagnosis values plus the node's own keys that are
        meaningful offline (latency and queue keys are left out)."""
        values = dict(d.values)
        values.update(
            {
                "mode": self.o.mode,
                "preset": self.pipeline.cfg.name,
                "matcher": self.pipeline.cfg.matcher.name,
                "stamp": f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}",
                "frame_id": frame,
            }
        )
        if outcome is not None:
            values["decode_s"] = f"{outcome.timings.get('decode_s', 0.0):.4f}"
            values["processing_s"] = f"{outcome.timings.get('processing_s', 0.0):.4f}"
        values["messages_received"] = str(self.counts["clouds"] + self._targets)
        values["jobs_processed"] = str(self.counts["jobs"])
        self.outputs.write_diagnostics(bag_t, stamp, [(d.level, self.status_name, d.message, frame, values)])

    def _row(
        self, index: int, stamp: int, target_stamp: int, target_index: int, res: Result, outcome, keyframe
    ) -> dict:
        kept = next((s for s in res.stages if s.accepted), None)
        row = {
            "index": index,
            "stamp": stamp / 1e9,
            "target_index": target_index,
            "target_stamp": target_stamp / 1e9,
            "success": bool(res.success),
            "exit_stage": res.exit_stage,
            "stages_run": res.stages_run,
            "stop_reason": res.stop_reason,
            "inliers": kept.num_inliers if kept else 0,
            "time_s": res.timings.get("total", 0.0),
            "processing_s": outcome.timings.get("processing_s", 0.0),
            "level": LEVEL_NAMES.get(outcome.diagnosis.level, str(outcome.diagnosis.level)),
            "timings": dict(res.timings),
            "transform": res.transform.tolist(),
        }
        if keyframe is not None:
            row["keyframe"] = bool(keyframe)
        if outcome.recovery:  # consecutive mode: a failed step saved by a retry, or a re-anchor
            row["recovery"] = outcome.recovery
        if res.failure_reason:
            row["failure_reason"] = res.failure_reason
        self.counts["pairs"] += 1
        self.counts["registered" if res.success else "failed"] += 1
        self._bump(res.exit_stage)
        self.rows.append(row)
        self.outputs.write_row(row)
        now = time.perf_counter()
        if now - self._last_summary > 2.0:
            self._last_summary = now
            self.outputs.flush()
            self.outputs.write_summary(build_summary(self, None))
        return row

    # -- end ------------------------------------------------------------------------------------
    def _finalise(self) -> dict:
        """Close every output, then the ground truth files, the metrics and summary.json: each
        step whatever happened before it."""
        if self.o.mode == "pair":
            self.counts["unpaired_sources"] = len(self.matcher.sources)
            self.counts["unpaired_targets"] = len(self.matcher.targets)
        for exc in self.outputs.close():
            self._fail(exc)
        if self.status in ("interrupted", "error", "failed") or self.o.max_scans:
            self._read_ahead_gt(self.reader)
        gt = gt_metrics(self.o, self.rows, self.poses, self.gt, self.benchmark) if self.o.gt_topic else None
        metrics = gt.metrics if gt is not None else None
        if gt is not None and gt.gt_stamps is not None:
            self._guarded(self.outputs.write_gt, gt.gt_stamps, gt.gt_poses)
        if metrics is not None:  # the rows again, now with their RRE / RTE
            self._guarded(self.outputs.rewrite_rows, self.rows)
        if self.status == "complete" and self.reader.damaged:
            self.status = "partial"
        if self.counts["clouds"] == 0 and self.status == "complete":
            self.status = "empty"
        summary = self._final_summary(metrics, gt.plot_data if gt is not None else None)
        self.summary_written, self.summary_error = True, ""
        try:
            self.outputs.write_final_summary(summary)
        except OutputError as exc:
            self.summary_written, self.summary_error = False, str(exc)
            self._fail(exc)
            summary["status"] = self.status
        return summary

    def _guarded(self, write, *args) -> None:
        """write(*args); an OutputError fails the replay but not the finalisation."""
        try:
            write(*args)
        except OutputError as exc:
            self._fail(exc)

    def _final_summary(self, metrics, plot_data) -> dict:
        summary = build_summary(self, metrics)
        summary["plot"] = self._plot(plot_data)
        if summary["plot"]:
            summary["outputs"]["plot"] = summary["plot"]
        if self.map is not None:
            summary["map"] = self._save_map()
            if summary["map"]["written"]:
                summary["outputs"]["map"] = summary["map"]["path"]
        if metrics is not None and self.outputs.gt_written:
            summary["outputs"].update({"gt_tum": "gt_tum.txt", "gt_kitti": "gt_kitti.txt"})
        if self.failure is not None:
            summary["failure"] = self.failure
        return summary

    def _save_map(self) -> dict:
        """Write --save-map (what the map holds, whatever stopped the replay); a map that cannot
        be written is a problem, not a lost replay."""
        m = self.map
        info = {"path": str(self.o.save_map), "points": len(m), "scans": m.scans, "voxel_m": m.voxel_size}
        try:
            write_map(self.o.save_map, m.points())
            info["written"] = True
        except OutputError as exc:
            info["written"] = False
            self.problems.append(f"no map: {exc}")
        return info

    def _plot(self, plot_data) -> str | None:
        if not self.o.plot or not self.poses:
            return None
        png, problem = plot_trajectory(
            self.poses, plot_data, self.o.ate_align, f"{self.o.bag.name}: {self.o.topic}", self.rows
        )
        if png is not None:
            try:
                self.outputs.write_png(PLOT_FILE, png)
                return PLOT_FILE
            except OutputError as exc:
                problem = f"no trajectory plot: {exc}"
        self.problems.append(problem)
        return None


def replay(opts: ReplayOptions, hooks: dict | None = None) -> dict:
    """Run a replay; returns the summary dict (also written to opts.out / summary.json)."""
    return Replay(opts, hooks).run()
