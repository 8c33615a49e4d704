"""dipr_replay: register the point clouds of a rosbag2 offline (as fast as the CPU allows).

Reads a bag (sqlite3 or mcap, any ROS 2 distro's metadata, or a bare .db3 / .mcap file) with
`rosbags`, runs each cloud through register_node's own ROS-free frontend (dipr_ros.ros.frontend:
ScanOdometry over DiprPipeline in consecutive mode, DiprPipeline on PairMatcher pairs in pair
mode) with the node's parameters, and writes into the output folder:

  poses_tum.txt, poses_kitti.txt (+ poses_times.txt)  estimated poses, TUM and KITTI (evo)
  gt_tum.txt, gt_kitti.txt                            ground truth at the same stamps (--gt-topic)
  bag/                                                rosbag2: /pose, /odometry, /diagnostics
                                                      (what register_node publishes)
  pairs.jsonl                                         one JSON row per registration
  summary.json                                        counts, rate, exit stages, stage times,
                                                      metrics (RRE/RTE, RR, ATE, RPE), problems
  trajectory.png                                      when matplotlib is installed

Outputs are written as the replay goes; a damaged bag is processed as far as it is readable and
Ctrl-C (or SIGTERM) finalises everything written so far.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.config import PRESETS
from ..core.diagnostics import LEVEL_NAMES, diagnose
from ..core.errors import DiprError
from ..core.evaluation import evaluate
from ..core.geometry import inverse_transform, quaternion_to_rotation, rotation_to_quaternion
from ..core.odometry import KEYFRAME_POLICIES
from ..core.pipeline import DiprPipeline, Result
from ..io import bag as bagio
from ..io import trajectory as traj
from ..io.sync import PAIR_POLICIES, PairMatcher
from .eval import ablation_overrides
from .reporting import Progress

MODES = ("consecutive", "pair")
# register_node's topics in the root namespace
DEFAULT_POSE_TOPIC = "/pose"
DEFAULT_ODOM_TOPIC = "/odometry"
DEFAULT_DIAG_TOPIC = "/diagnostics"
OUTPUT_FILES = ("poses_tum.txt", "poses_kitti.txt", "poses_times.txt", "gt_tum.txt",
                "gt_kitti.txt", "pairs.jsonl", "summary.json", "trajectory.png")


@dataclass
class ReplayOptions:
    """What to replay and how (the command-line switches)."""
    bag: Path
    topic: str
    out: Path
    target_topic: str | None = None
    mode: str = "consecutive"
    preset: str = "kitti"
    overrides: dict = field(default_factory=dict)
    gt_topic: str | None = None
    storage: str = "sqlite3"
    keyframe_policy: str = "distance"
    keyframe_distance: float = 1.0
    keyframe_angle_deg: float = 10.0
    sync_slop: float = 0.05
    pair_policy: str = "stamp"
    sync_buffer: int = 10
    odom_frame: str = "odom"
    sensor_frame: str = ""
    min_inliers_warn: int = 30
    late_stage_warn: int = 2
    node_name: str = "register_node"
    pose_topic: str = DEFAULT_POSE_TOPIC
    odom_topic: str = DEFAULT_ODOM_TOPIC
    diagnostics_topic: str = DEFAULT_DIAG_TOPIC
    gt_max_dt: float = 0.01
    gt_max_gap: float = 1.0
    ate_align: str = "se3"
    max_scans: int = 0
    progress: bool | None = None  # None: when stderr is a terminal
    plot: bool = True
    overwrite: bool = False


def _atomic_write_json(path: Path, data) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default))
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _stats(values) -> dict:
    v = np.asarray(list(values), dtype=np.float64)
    if len(v) == 0:
        return {"n": 0}
    return {"n": int(len(v)), "mean": float(v.mean()), "median": float(np.median(v)),
            "max": float(v.max()), "total": float(v.sum())}


class _RecordingPipeline:
    """A DiprPipeline stand-in that keeps the last Result (the frontend passes on only the
    diagnosis, the replay also wants the Result itself)."""

    def __init__(self, pipeline: DiprPipeline):
        self.pipeline = pipeline
        self.last: Result | None = None

    def register(self, source, target, **kwargs) -> Result:
        self.last = self.pipeline.register(source, target, **kwargs)
        return self.last

    def __getattr__(self, name):
        return getattr(self.pipeline, name)


def _job(msg, bag_t: int):
    """The node's Job of a (rosbags) PointCloud2 message: stamp from the header (the bag time
    when the header stamp is zero)."""
    from ..ros.jobs import Job
    ns = bagio.stamp_to_ns(msg.header.stamp) or int(bag_t)
    return Job("scan", msg, ns / 1e9, f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}",
               str(msg.header.frame_id))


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
        self.problems: list[str] = []
        self.counts = {"clouds": 0, "decoded": 0, "cloud_errors": 0, "jobs": 0, "pairs": 0,
                       "registered": 0,
                       "failed": 0, "keyframes": 0, "gt_messages": 0, "gt_errors": 0,
                       "unpaired_sources": 0, "unpaired_targets": 0}
        self.exit_stages: dict[str, int] = {}
        self.gt: list[tuple[int, np.ndarray]] = []
        self.poses: list[tuple[int, np.ndarray]] = []  # (stamp ns, pose) as written
        self.status = "running"
        self.wall_s = 0.0
        self.bag_span_ns = [None, None]
        self._last_summary = 0.0
        self._targets = 0  # target clouds seen (pair mode)
        self.status_name = f"dipr_ros: {opts.node_name.strip('/')}"  # as register_node names it

    # -- set-up ---------------------------------------------------------------------------------
    def _check_options(self) -> None:
        o = self.o
        if o.mode not in MODES:
            raise DiprError(f"--mode {o.mode!r}: expected one of {list(MODES)}")
        if o.mode == "pair":
            if not o.target_topic:
                raise DiprError("--mode pair needs --target-topic (the clouds the --topic clouds "
                                "are registered into)")
            if o.target_topic == o.topic:
                raise DiprError("--mode pair needs two different topics; to register a topic "
                                "against itself scan to scan use --mode consecutive")
        elif o.target_topic:
            raise DiprError("--target-topic is only used with --mode pair")
        if o.storage not in bagio.STORAGES:
            raise DiprError(f"--storage {o.storage!r}: expected one of {list(bagio.STORAGES)}")
        if o.ate_align not in traj.ALIGNMENTS:
            raise DiprError(f"--ate-align {o.ate_align!r}: expected one of {list(traj.ALIGNMENTS)}")

    def _prepare_out(self) -> None:
        out = self.o.out
        if out.exists() and not out.is_dir():
            raise DiprError(f"--out {out}: exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
        existing = [n for n in OUTPUT_FILES + ("bag",) if (out / n).exists()]
        if existing:
            if not self.o.overwrite:
                raise DiprError(f"--out {out} already holds replay outputs ({', '.join(existing)}); "
                                f"pass --overwrite to replace them or choose another folder")
            import shutil
            for n in existing:
                p = out / n
                shutil.rmtree(p) if p.is_dir() else p.unlink()

    # -- main loop ------------------------------------------------------------------------------
    def run(self) -> dict:
        o = self.o
        self._check_options()
        reader = bagio.BagReader(o.bag)
        with reader:
            self.reader = reader
            reader.require_topic(o.topic, [bagio.CLOUD_TYPE], "cloud (--topic)")
            if o.target_topic:
                reader.require_topic(o.target_topic, [bagio.CLOUD_TYPE], "target cloud (--target-topic)")
            if o.gt_topic:
                reader.require_topic(o.gt_topic, bagio.POSE_TYPES, "ground-truth (--gt-topic)")
            self.pipeline = DiprPipeline(o.preset, o.overrides)
            self.benchmark = self.pipeline.cfg.benchmark
            self._prepare_out()
            self._open_outputs()
            total = reader.topics[o.topic].count
            if o.max_scans:
                total = min(total, o.max_scans) if total else o.max_scans
            self.progress = Progress(total, enabled=o.progress)
            t0 = time.perf_counter()
            handlers = self._install_signal_handlers()
            error = None
            try:
                self._loop(reader)
                self.status = "interrupted" if self._stop else "complete"
            except KeyboardInterrupt:
                self.status = "interrupted"
            except Exception as exc:  # noqa: BLE001 - finalise what was written, then re-raise
                self.status, error = "error", exc
                self.problems.append(f"replay stopped by an error: {type(exc).__name__}: {exc}")
            finally:
                self.wall_s = time.perf_counter() - t0
                if self.status == "interrupted":
                    self.problems.append("interrupted (Ctrl-C / SIGTERM): the outputs hold what "
                                         "was processed until then")
                for sig in handlers:  # finalising is not interrupted
                    signal.signal(sig, signal.SIG_IGN)
                try:
                    self.progress.close()
                    self.problems[:0] = list(reader.problems)
                    summary = self._finalise()
                finally:
                    for sig, old in handlers.items():
                        if old is not None:  # None: a handler installed outside Python
                            signal.signal(sig, old)
            if error is not None:
                raise error
        return summary

    def _install_signal_handlers(self) -> dict:
        """SIGINT / SIGTERM: stop after the current scan (a second one stops at once). A flag
        rather than KeyboardInterrupt inside the registration: the outputs stay consistent."""
        self._stop = False
        if not _main_thread():
            return {}

        def handler(signum, frame):
            if self._stop:
                raise KeyboardInterrupt
            self._stop = True
            print("\ndipr_replay: stopping after the current scan (again to stop now)",
                  file=sys.stderr, flush=True)
        return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _open_outputs(self) -> None:
        out = self.o.out
        self.traj_writer = traj.TrajectoryWriter(out / "poses_tum.txt", out / "poses_kitti.txt",
                                                 out / "poses_times.txt")
        self.bag_writer = bagio.BagWriter(out / "bag", self.o.storage)
        self.bag_writer.add_topic(self.o.pose_topic, bagio.POSE_STAMPED)
        if self.o.mode == "consecutive":  # as the node: odometry in consecutive mode only
            self.bag_writer.add_topic(self.o.odom_topic, bagio.ODOMETRY)
        self.bag_writer.add_topic(self.o.diagnostics_topic, bagio.DIAGNOSTIC_ARRAY)
        self.rows_file = open(out / "pairs.jsonl", "w", encoding="utf-8")

    def _loop(self, reader: bagio.BagReader) -> None:
        from ..ros.frontend import ConsecutiveFrontend, PairFrontend
        o = self.o
        topics = [o.topic] + ([o.target_topic] if o.target_topic else []) + \
            ([o.gt_topic] if o.gt_topic else [])
        self.recorder = _RecordingPipeline(self.pipeline)
        diag_kw = dict(min_inliers_warn=o.min_inliers_warn, late_stage_warn=o.late_stage_warn)
        if o.mode == "consecutive":
            self.frontend = ConsecutiveFrontend(self.recorder, o.keyframe_policy,
                                                o.keyframe_distance, o.keyframe_angle_deg,
                                                o.odom_frame, o.sensor_frame, **diag_kw)
            self._kf = None  # (index, stamp ns) of the keyframe
        else:
            self.frontend = PairFrontend(self.recorder, **diag_kw)
            self.matcher = PairMatcher(o.sync_slop, o.pair_policy, o.sync_buffer)
        for m in reader.messages(topics):
            if self._stop:
                break
            lo, hi = self.bag_span_ns
            self.bag_span_ns = [m.timestamp if lo is None else min(lo, m.timestamp),
                                m.timestamp if hi is None else max(hi, m.timestamp)]
            if m.topic == o.gt_topic:
                self._on_gt(reader, m)
                continue
            if o.max_scans and self.counts["clouds"] >= o.max_scans and m.topic == o.topic:
                break
            self._on_cloud(reader, m)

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
                stamp, T, _ = bagio.pose_of(reader.deserialize(m), m.msgtype)
                stamp = stamp or m.timestamp
                if stamp not in have:
                    self.gt.append((stamp, T))
                    have.add(stamp)
                    self.counts["gt_messages"] += 1
        except (DiprError, KeyboardInterrupt):
            pass

    def _on_gt(self, reader, m) -> None:
        try:
            stamp, T, _ = bagio.pose_of(reader.deserialize(m), m.msgtype)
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

    def _on_cloud(self, reader, m) -> None:
        o = self.o
        is_source = m.topic == o.topic
        if is_source:
            self.counts["clouds"] += 1
            index = self.counts["clouds"] - 1
        else:
            self._targets += 1
            index = self._targets - 1
        try:
            msg = reader.deserialize(m)
        except bagio.BagError as exc:  # never reaches the node (DDS drops such bytes)
            self._bad_cloud(m, index, m.timestamp, "", diagnose(None, error=str(exc)))
            return
        job = _job(msg, m.timestamp)
        if o.mode == "consecutive":
            self._consecutive(m, index, job)
        else:
            item = (msg, index, m.timestamp)
            pairs = self.matcher.add_source(job.stamp, item) if is_source else \
                self.matcher.add_target(job.stamp, item)
            for p in pairs:
                self._pair(p.source, p.target)
            if is_source:
                self._after(index, self.rows[-1] if self.rows else {})
        self.progress.update(self.counts["clouds"], self._note())

    def _bad_cloud(self, m, index: int, stamp_ns: int, frame: str, diagnosis) -> None:
        self.counts["cloud_errors"] += 1
        self._problem(f"{m.topic} cloud at t={m.timestamp} ns skipped: "
                      f"{diagnosis.message.removeprefix('bad input: ')}")
        self._write_diag(m.timestamp, stamp_ns, diagnosis, frame, None)
        self._bump("error")
        self._after(index, {"index": index, "topic": m.topic, "stamp": stamp_ns / 1e9,
                            "error": diagnosis.message})

    def _note(self) -> str:
        return f"{self.counts['registered']} ok, {self.counts['failed']} failed" + \
            (f", {self.counts['cloud_errors']} bad clouds" if self.counts["cloud_errors"] else "")

    def _bump(self, stage: str) -> None:
        self.exit_stages[stage] = self.exit_stages.get(stage, 0) + 1

    def _after(self, index: int, row: dict) -> None:
        hook = self.hooks.get("after_scan")
        if hook is not None:
            hook(index, row)

    def _consecutive(self, m, index: int, job) -> None:
        self.counts["jobs"] += 1
        self.recorder.last = None
        out = self.frontend.process(job)
        res = self.recorder.last
        stamp = bagio.stamp_to_ns(job.msg.header.stamp) or m.timestamp
        if res is None and out.transform is None:  # undecodable / unusable scan
            self._bad_cloud(m, index, stamp, job.frame_id, out.diagnosis)
            return
        self.counts["decoded"] += 1
        if out.transform is not None:
            self._write_pose(m.timestamp, stamp, out.frame_id, out.child_frame_id, out.transform,
                             out.twist)
        row = None
        if res is not None:
            kf_index, kf_stamp = self._kf
            row = self._row(index, stamp, kf_stamp, kf_index, res, out, out.keyframe)
        self._write_diag(m.timestamp, stamp, out.diagnosis, job.frame_id, out)
        if out.keyframe:
            self._kf = (index, stamp)
            self.counts["keyframes"] += 1
        self._after(index, row or {"index": index, "stamp": stamp / 1e9, "first": True})

    def _pair(self, src: tuple, tgt: tuple) -> None:
        from ..ros.jobs import Job
        s_msg, s_index, s_bag_t = src
        t_msg, t_index, _ = tgt
        s_job, t_job = _job(s_msg, s_bag_t), _job(t_msg, s_bag_t)
        job = Job("pair", s_msg, s_job.stamp, s_job.stamp_str, s_job.frame_id, target_msg=t_msg,
                  target_stamp=t_job.stamp, target_stamp_str=t_job.stamp_str,
                  target_frame_id=t_job.frame_id)
        self.counts["jobs"] += 1
        self.recorder.last = None
        out = self.frontend.process(job)
        res = self.recorder.last
        s_stamp = bagio.stamp_to_ns(s_msg.header.stamp) or s_bag_t
        t_stamp = bagio.stamp_to_ns(t_msg.header.stamp) or s_bag_t
        if res is None:
            self.counts["cloud_errors"] += 1
            self._problem(f"pair source t={s_stamp} ns / target t={t_stamp} ns not registered: "
                          f"{out.diagnosis.message}")
            self._write_diag(s_bag_t, s_stamp, out.diagnosis, job.frame_id, out)
            self._bump("error")
            return
        self.counts["decoded"] += 1
        if out.transform is not None:
            self._write_pose(s_bag_t, s_stamp, out.frame_id, out.child_frame_id, out.transform)
        self._row(s_index, s_stamp, t_stamp, t_index, res, out, None)
        self._write_diag(s_bag_t, s_stamp, out.diagnosis, job.frame_id, out)

    # -- writing --------------------------------------------------------------------------------
    def _write_pose(self, bag_t: int, stamp: int, frame: str, child: str, T: np.ndarray,
                    twist=None) -> None:
        T = _as_published(T)
        self.traj_writer.add(int(stamp), T)
        self.poses.append((int(stamp), T))
        self.bag_writer.write(self.o.pose_topic, bag_t, bagio.pose_stamped(stamp, frame, T))
        if self.o.mode == "consecutive":
            lin, ang = twist if twist is not None else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            self.bag_writer.write(self.o.odom_topic, bag_t,
                                  bagio.odometry(stamp, frame, child, T, lin, ang))

    def _write_diag(self, bag_t: int, stamp: int, d, frame: str, outcome) -> None:
        """The node's DiagnosticStatus: its diagnosis values plus the node's own keys that are
        meaningful offline (latency and queue keys are left out)."""
        values = dict(d.values)
        values.update({"mode": self.o.mode, "preset": self.pipeline.cfg.name,
                       "matcher": self.pipeline.cfg.matcher.name,
                       "stamp": f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}",
                       "frame_id": frame})
        if outcome is not None:
            values["decode_s"] = f"{outcome.timings.get('decode_s', 0.0):.4f}"
            values["processing_s"] = f"{outcome.timings.get('processing_s', 0.0):.4f}"
        values["messages_received"] = str(self.counts["clouds"] + self._targets)
        values["jobs_processed"] = str(self.counts["jobs"])
        msg = bagio.diagnostic_array(stamp, [(d.level, self.status_name, d.message, frame,
                                              values)])
        self.bag_writer.write(self.o.diagnostics_topic, bag_t, msg)

    def _row(self, index: int, stamp: int, target_stamp: int, target_index: int, res: Result,
             outcome, keyframe) -> dict:
        kept = next((s for s in res.stages if s.accepted), None)
        row = {"index": index, "stamp": stamp / 1e9, "target_index": target_index,
               "target_stamp": target_stamp / 1e9, "success": bool(res.success),
               "exit_stage": res.exit_stage, "stages_run": res.stages_run,
               "stop_reason": res.stop_reason, "inliers": kept.num_inliers if kept else 0,
               "time_s": res.timings.get("total", 0.0),
               "processing_s": outcome.timings.get("processing_s", 0.0),
               "level": LEVEL_NAMES.get(outcome.diagnosis.level, str(outcome.diagnosis.level)),
               "timings": dict(res.timings), "transform": res.transform.tolist()}
        if keyframe is not None:
            row["keyframe"] = bool(keyframe)
        if res.failure_reason:
            row["failure_reason"] = res.failure_reason
        self.counts["pairs"] += 1
        self.counts["registered" if res.success else "failed"] += 1
        self._bump(res.exit_stage)
        self.rows.append(row)
        self.rows_file.write(json.dumps(row, default=_json_default) + "\n")
        self.rows_file.flush()
        now = time.perf_counter()
        if now - self._last_summary > 2.0:
            self._last_summary = now
            self.bag_writer.flush()
            _atomic_write_json(self.o.out / "summary.json", self._summary(None))
        return row

    # -- end ------------------------------------------------------------------------------------
    def _metrics(self) -> dict | None:
        if not self.o.gt_topic:
            return None
        gt = sorted(self.gt, key=lambda x: x[0])
        gs = np.array([g[0] / 1e9 for g in gt], dtype=np.float64)
        gp = np.array([g[1] for g in gt]) if gt else np.zeros((0, 4, 4))
        look = lambda s: traj.pose_at(gs, gp, s, self.o.gt_max_dt, self.o.gt_max_gap)  # noqa: E731
        with_gt = 0
        for r in self.rows:
            g_s, g_t = look(r["stamp"]), look(r["target_stamp"])
            if g_s is None or g_t is None:
                r["gt"] = None
                continue
            T_gt = inverse_transform(g_t) @ g_s
            m = evaluate(np.array(r["transform"]), T_gt, self.benchmark if self.benchmark in
                         ("KITTI", "LiDAR") else "KITTI", registered=r["success"])
            r.update({"rre_deg": m["rre_deg"], "rte_m": m["rte_m"], "gt_success": m["success"]})
            with_gt += 1
        ev = [r for r in self.rows if r.get("rre_deg") is not None]
        out = {"gt_topic": self.o.gt_topic, "gt_messages": len(gt), "pairs_with_gt": with_gt,
               "pairs_without_gt": len(self.rows) - with_gt,
               "success_rule": "RRE < 5 deg and RTE < 2 m (KITTI / LiDAR)",
               "rr": float(np.mean([r["gt_success"] for r in ev])) if ev else None,
               "rre_deg": _stats(r["rre_deg"] for r in ev), "rte_m": _stats(r["rte_m"] for r in ev),
               "ate_m": None, "rpe": None}
        if self.o.mode == "consecutive":
            est, ref, stamps = [], [], []
            for s, T in self.poses:
                g = look(s / 1e9)
                if g is not None:
                    est.append(T)
                    ref.append(g)
                    stamps.append(s)
            if est:
                ref_rel = traj.relative_to_first(ref)
                est_rel = traj.relative_to_first(est)
                out["ate_m"] = traj.ate(est_rel, ref_rel, self.o.ate_align)
                out["rpe"] = traj.rpe(est_rel, ref_rel, 1)
                traj.write_tum(self.o.out / "gt_tum.txt", stamps, ref_rel)
                traj.write_kitti(self.o.out / "gt_kitti.txt", ref_rel)
                out["gt_files_match_estimate"] = len(est) == len(self.poses)
                self._plot_data = (np.array(est_rel), np.array(ref_rel),
                                   np.array(out["ate_m"]["alignment"]))
        else:
            out["note"] = "ATE / RPE are for trajectories: not computed in pair mode"
        return out

    def _summary(self, metrics) -> dict:
        o = self.o
        lo, hi = self.bag_span_ns
        duration = (hi - lo) / 1e9 if lo is not None else 0.0
        wall = self.wall_s or (time.perf_counter() - self.progress.t0)
        stage_keys = dict.fromkeys(k for r in self.rows for k in r["timings"])
        return {
            "tool": "dipr_replay", "status": self.status,
            "bag": str(o.bag), "storage": self.reader.storage, "bag_damaged": self.reader.damaged,
            "mode": o.mode, "topic": o.topic, "target_topic": o.target_topic,
            "gt_topic": o.gt_topic, "preset": o.preset, "overrides": o.overrides,
            "keyframe": {"policy": o.keyframe_policy, "distance_m": o.keyframe_distance,
                         "angle_deg": o.keyframe_angle_deg} if o.mode == "consecutive" else None,
            "sync": {"slop_s": o.sync_slop, "policy": o.pair_policy} if o.mode == "pair" else None,
            "counts": dict(self.counts, poses=len(self.poses)),
            "rate": {"wall_s": wall, "pairs_per_s": self.counts["pairs"] / wall if wall > 0 else None,
                     "scans_per_s": self.counts["clouds"] / wall if wall > 0 else None,
                     "bag_duration_s": duration,
                     "realtime_factor": duration / wall if wall > 0 and duration > 0 else None},
            "exit_stages": dict(self.exit_stages),
            "stage_time_s": {k: _stats(r["timings"][k] for r in self.rows if k in r["timings"])
                             for k in stage_keys},
            "metrics": metrics,
            "problems": list(self.problems) + (list(self.reader.problems)
                                               if self.status == "running" else []),
            "outputs": {"tum": "poses_tum.txt", "kitti": "poses_kitti.txt",
                        "kitti_times": "poses_times.txt", "bag": "bag", "pairs": "pairs.jsonl",
                        "topics": {"pose": o.pose_topic, "diagnostics": o.diagnostics_topic,
                                   **({"odometry": o.odom_topic} if o.mode == "consecutive"
                                      else {})},
                        "diagnostic_status_name": self.status_name},
            "pairs": self.rows,
        }

    def _finalise(self) -> dict:
        if self.o.mode == "pair":
            self.counts["unpaired_sources"] = len(self.matcher.sources)
            self.counts["unpaired_targets"] = len(self.matcher.targets)
        for closer in (self.traj_writer.close, self.bag_writer.close, self.rows_file.close):
            try:
                closer()
            except Exception as exc:  # noqa: BLE001 - keep finalising the other outputs
                self.problems.append(f"closing an output failed: {exc}")
        self._plot_data = None
        if self.status in ("interrupted", "error") or self.o.max_scans:
            self._read_ahead_gt(self.reader)
        metrics = self._metrics()
        if metrics is not None:  # the rows again, now with their RRE / RTE
            tmp = self.o.out / "pairs.jsonl.tmp"
            tmp.write_text("".join(json.dumps(r, default=_json_default) + "\n"
                                   for r in self.rows))
            os.replace(tmp, self.o.out / "pairs.jsonl")
        if self.status == "complete" and self.reader.damaged:
            self.status = "partial"
        if self.counts["clouds"] == 0 and self.status == "complete":
            self.status = "empty"
        summary = self._summary(metrics)
        summary["plot"] = self._plot()
        if summary["plot"]:
            summary["outputs"]["plot"] = summary["plot"]
        if metrics is not None and (self.o.out / "gt_tum.txt").exists():
            summary["outputs"].update({"gt_tum": "gt_tum.txt", "gt_kitti": "gt_kitti.txt"})
        _atomic_write_json(self.o.out / "summary.json", summary)
        return summary

    def _plot(self) -> str | None:
        if not self.o.plot or not self.poses:
            return None
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            self.problems.append("no trajectory plot: matplotlib is not installed")
            return None
        try:
            fig, ax = plt.subplots(figsize=(6, 6))
            est = traj.relative_to_first([T for _, T in self.poses])
            if self._plot_data is not None:
                est_rel, ref_rel, S = self._plot_data
                p = est_rel[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
                ax.plot(ref_rel[:, 0, 3], ref_rel[:, 1, 3], "k--", label="ground truth")
                ax.plot(p[:, 0], p[:, 1], "b-", label=f"DIPR ({self.o.ate_align}-aligned)")
            else:
                ax.plot(est[:, 0, 3], est[:, 1, 3], "b-", label="DIPR")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_aspect("equal", adjustable="datalim")
            ax.legend()
            ax.set_title(f"{self.o.bag.name}: {self.o.topic}")
            fig.savefig(self.o.out / "trajectory.png", dpi=100)
            plt.close(fig)
            return "trajectory.png"
        except Exception as exc:  # noqa: BLE001 - a plot must never lose the other outputs
            self.problems.append(f"no trajectory plot: {exc}")
            return None


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


def replay(opts: ReplayOptions, hooks: dict | None = None) -> dict:
    """Run a replay; returns the summary dict (also written to opts.out / summary.json)."""
    return Replay(opts, hooks).run()


def format_table(summary: dict, max_rows: int = 40) -> str:
    """Human-readable per-pair rows (up to max_rows) and the summary."""
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    lines = []
    rows = summary["pairs"]
    if rows:
        lines.append(f"{'pair':>5s} {'target':>6s} {'stamp s':>14s} {'ok':>3s} {'exit':>9s} "
                     f"{'inliers':>7s} {'time s':>7s} {'RRE deg':>8s} {'RTE m':>7s}")
        half = max_rows // 2
        shown = rows if len(rows) <= max_rows else rows[:half] + [None] + rows[-half:]
        for r in shown:
            if r is None:
                lines.append(f"{'...':>5s} ({len(rows) - 2 * half} more rows in pairs.jsonl)")
                continue
            lines.append(f"{r['index']:5d} {r['target_index']:6d} {r['stamp']:14.3f} "
                         f"{'yes' if r['success'] else 'NO':>3s} {r['exit_stage']:>9s} "
                         f"{r['inliers']:7d} {r['time_s']:7.3f} {fmt(r.get('rre_deg'), '8.3f')} "
                         f"{fmt(r.get('rte_m'), '7.3f')}")
        lines.append("")
    c, rate = summary["counts"], summary["rate"]
    lines.append(f"status {summary['status']}: {c['clouds']} clouds, {c['pairs']} pairs "
                 f"({c['registered']} registered, {c['failed']} failed), {c['cloud_errors']} "
                 f"unusable clouds, {fmt(rate['pairs_per_s'], '.2f')} pairs/s over "
                 f"{rate['wall_s']:.1f} s (bag {rate['bag_duration_s']:.1f} s)")
    lines.append(f"exit stages: {summary['exit_stages']}")
    st = summary["stage_time_s"]
    if st:
        lines.append("stage time s (median): " + ", ".join(
            f"{k} {v['median']:.3f}" for k, v in st.items() if v.get("n")))
    m = summary.get("metrics")
    if m:
        lines.append(f"ground truth {m['gt_topic']}: {m['pairs_with_gt']} pairs, RR "
                     f"{fmt(None if m['rr'] is None else 100 * m['rr'], '.1f')} %, median RRE "
                     f"{fmt(m['rre_deg'].get('median'), '.3f')} deg, median RTE "
                     f"{fmt(m['rte_m'].get('median'), '.3f')} m")
        if m.get("ate_m"):
            a, r = m["ate_m"], m["rpe"]
            lines.append(f"ATE ({a['align']}) RMSE {fmt(a['rmse'], '.3f')} m, max "
                         f"{fmt(a['max'], '.3f')} m over {a['n']} poses; RPE (delta 1) "
                         f"{fmt(r['translation_m']['rmse'], '.3f')} m / "
                         f"{fmt(r['rotation_deg']['rmse'], '.3f')} deg RMSE")
    for p in summary["problems"][:20]:
        lines.append(f"problem: {p}")
    if len(summary["problems"]) > 20:
        lines.append(f"... {len(summary['problems']) - 20} more problems in summary.json")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dipr_replay", formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split("\n\n")[0].split(": ", 1)[1].strip(),
        epilog="Outputs:" + __doc__.split("folder:")[1].split("Outputs are")[0].rstrip() +
               "\n\nExit status: 0 complete, 1 finished with problems (damaged bag, nothing to "
               "register), 2 unusable arguments / bag / topic, 130 interrupted (outputs kept).")
    p.add_argument("bag", type=Path, help="rosbag2 folder (metadata.yaml) or a .db3 / .mcap file")
    p.add_argument("--topic", required=True, help="sensor_msgs/PointCloud2 topic to register")
    p.add_argument("--target-topic", help="pair mode: the PointCloud2 topic registered into")
    p.add_argument("--mode", choices=MODES, default="consecutive",
                   help="consecutive: scan-to-keyframe odometry on --topic (default); pair: "
                        "each --topic cloud into the --target-topic cloud matched by stamp")
    p.add_argument("--preset", default="kitti",
                   help=f"preset name ({', '.join(PRESETS)}) or a YAML path (default kitti)")
    p.add_argument("--matcher", choices=("fpfh",), help="matcher override")
    p.add_argument("--max-iterations", type=int, help="max local iterations (0-8)")
    p.add_argument("--no-classifier", action="store_true", help="run every local stage")
    p.add_argument("--refine", choices=("none", "icp"), help="final refinement")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"), help="torch device")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any config override, e.g. --set lgr.topk=3 (repeatable)")
    p.add_argument("--gt-topic", help="ground truth: PoseStamped, PoseWithCovarianceStamped, "
                   "Odometry or TransformStamped (world_T_sensor); adds RRE/RTE, RR, ATE, RPE")
    p.add_argument("--gt-max-dt", type=float, default=0.01,
                   help="GT nearer than this (s) is used as is, else interpolated (default 0.01)")
    p.add_argument("--gt-max-gap", type=float, default=1.0,
                   help="interpolate GT only between samples at most this far apart (s, default 1)")
    p.add_argument("--ate-align", choices=traj.ALIGNMENTS, default="se3",
                   help="ATE alignment: se3 (Horn/Umeyama, default), sim3, origin, none")
    p.add_argument("--out", type=Path, help="output folder (default ./dipr_replay_<bag name>)")
    p.add_argument("--overwrite", action="store_true", help="replace outputs already in --out")
    p.add_argument("--storage", choices=bagio.STORAGES, default="sqlite3",
                   help="storage of the output bag (default sqlite3)")
    p.add_argument("--keyframe-policy", choices=KEYFRAME_POLICIES, default="distance")
    p.add_argument("--keyframe-distance", type=float, default=1.0, help="m (default 1.0)")
    p.add_argument("--keyframe-angle", type=float, default=10.0, help="deg (default 10)")
    p.add_argument("--sync-slop", type=float, default=0.05, help="pair mode: s (default 0.05)")
    p.add_argument("--pair-policy", choices=PAIR_POLICIES, default="stamp")
    p.add_argument("--sync-buffer", type=int, default=10,
                   help="pair mode: unmatched clouds kept per side (default 10)")
    p.add_argument("--odom-frame", default="odom", help="frame of the output poses (consecutive)")
    p.add_argument("--sensor-frame", default="",
                   help="child frame of the odometry ('' = the cloud's frame_id)")
    p.add_argument("--min-inliers-warn", type=int, default=30,
                   help="diagnostics: WARN below this many inliers (default 30)")
    p.add_argument("--late-stage-warn", type=int, default=2,
                   help="diagnostics: WARN when more stages ran (default 2)")
    p.add_argument("--node-name", default="register_node",
                   help="node name in the diagnostic status name 'dipr_ros: NAME' "
                        "(default register_node, as the node in the root namespace)")
    p.add_argument("--pose-topic", default=DEFAULT_POSE_TOPIC)
    p.add_argument("--odom-topic", default=DEFAULT_ODOM_TOPIC)
    p.add_argument("--diagnostics-topic", default=DEFAULT_DIAG_TOPIC)
    p.add_argument("--max-scans", type=int, default=0, help="stop after N --topic clouds")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--progress", action="store_true", help="progress bar even when not a terminal")
    p.add_argument("--no-plot", action="store_true", help="no trajectory.png")
    p.add_argument("--json", type=Path, help="also write the summary here")
    return p


def options_from_args(args) -> ReplayOptions:
    """ReplayOptions of parsed command-line arguments."""
    ov = ablation_overrides(args.matcher, args.max_iterations, args.no_classifier, None,
                            args.refine, args.device, args.set)
    out = args.out or Path.cwd() / f"dipr_replay_{args.bag.resolve().name or 'bag'}"
    progress = False if args.no_progress else (True if args.progress else None)
    return ReplayOptions(
        bag=args.bag, topic=args.topic, out=out, target_topic=args.target_topic, mode=args.mode,
        preset=args.preset, overrides=ov, gt_topic=args.gt_topic, storage=args.storage,
        keyframe_policy=args.keyframe_policy, keyframe_distance=args.keyframe_distance,
        keyframe_angle_deg=args.keyframe_angle, sync_slop=args.sync_slop,
        pair_policy=args.pair_policy, sync_buffer=args.sync_buffer, odom_frame=args.odom_frame,
        sensor_frame=args.sensor_frame, min_inliers_warn=args.min_inliers_warn,
        late_stage_warn=args.late_stage_warn, node_name=args.node_name, pose_topic=args.pose_topic,
        odom_topic=args.odom_topic, diagnostics_topic=args.diagnostics_topic,
        gt_max_dt=args.gt_max_dt, gt_max_gap=args.gt_max_gap, ate_align=args.ate_align,
        max_scans=args.max_scans,
        progress=progress, plot=not args.no_plot, overwrite=args.overwrite)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        opts = options_from_args(args)
        summary = Replay(opts).run()
    except KeyboardInterrupt:
        print("dipr_replay: interrupted before any output was written", file=sys.stderr)
        return 130
    except (DiprError, ValueError, OSError) as exc:
        print(f"dipr_replay: error: {exc}", file=sys.stderr)
        return 2
    print(format_table(summary))
    print(f"wrote {opts.out}/ (summary.json, poses_tum.txt, poses_kitti.txt, bag/ ...)")
    if args.json:
        _atomic_write_json(args.json, summary)
    if summary["status"] == "interrupted":
        return 130
    return 0 if summary["status"] == "complete" else 1


if __name__ == "__main__":
    sys.exit(main())
