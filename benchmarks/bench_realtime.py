"""Real-time front-end benchmark: DIPR's consecutive mode beside KISS-ICP and small_gicp, quiet and
beside a CPU hog, on a real 10 Hz sequence and a simulated drive; the live node; pair mode.

Usage (`make bench-realtime` sets up .venv and .venv-anchors and runs this with the repo on
PYTHONPATH; extra flags: make bench-realtime REALTIME_ARGS="--no-node"):
    PYTHONPATH=. .venv-anchors/bin/python benchmarks/bench_realtime.py [--quick] [--no-anchors]
        [--no-node] [--no-hog] [--sim-scans N] [--variants NAME ...] [--out DIR]
    .venv/bin/python benchmarks/bench_realtime.py --quick --no-anchors --no-node   # smoke run

Sequences; every method gets the same serialised PointCloud2 messages, and a frame's time
includes deserialising and decoding its message (dipr_ros.io.pointcloud2.decode):
  raw22     ../shared/data/rosbag_kitti_raw22: 22 real KITTI-raw HDL-64 scans at 10 Hz; reference
            poses from /ground_truth/velodyne_pose (an ICP chain, not GT);
  sim       a simulated 10 Hz, 10 m/s HDL-64 drive (dipr_ros.sim.lidar_drive, --sim-scans scans);
  sim_gaps  the same drive with runs of 3-5 dropped scans and a few scans replaced by the scan
            from half the drive away (jumps); accuracy and the gate check only, no CPU hog.
Methods: the DIPR variants of DIPR_VARIANTS (ScanOdometry), KISS-ICP 1.3.0 (its own
register_frame loop and defaults) and small_gicp GICP frame to frame with a constant-velocity
guess. Each run is a fresh subprocess of the interpreter that imports the method (this one,
.venv or .venv-anchors): quiet, then beside one busy-looping process (the CPU hog).
The node: register_node (consecutive, queue_size 1, sim time) fed by dipr_play at rate 1 from
raw22 over loopback DDS: scans dropped, latency stamp -> pose. Pair mode: the KITTI 00 pair
registered repeatedly against the same target (PAIR_VARIANTS).

Writes <out>/realtime_<date>.json (default benchmarks/results/) and the `## Real-time front-end`
section of RESULTS.md (benchmarks/RESULTS.md, or <out>/RESULTS.md with --out).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from harness import JobRunner, add_run_args, worker_main
from markdown import fmt, replace_section
from methods import (NO_GROUND_Z, VOXEL, anchor_params, library_versions, odometry_stepper, set_threads,
                     timed_call)
from odometry import gap_plan, odometry_metrics
from scoring import percentile, score_rows, summarize
from dipr_ros.core.errors import DiprError
from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.geometry import (inverse_transform, relative_rotation_error,
                                    relative_translation_error)
from dipr_ros.io import bag as bagio
from dipr_ros.io.pointcloud2 import decode
from dipr_ros.io.trajectory import relative_to_first
from dipr_ros.tools.reporting import rss_mib, write_json

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Real-time front-end"
REAL_BAG = "rosbag_kitti_raw22"
KITTI_PAIR = "lidar_kitti00_f0_f1"
CLOUD_TOPIC, REFERENCE_TOPIC = "/velodyne_points", "/ground_truth/velodyne_pose"

# DIPR variants: name -> label, torch threads (torch.set_num_threads and OMP_NUM_THREADS), dotted
# config overrides of DiprPipeline("kitti", overrides), keyword arguments of ScanOdometry, extra
# environment of the worker process. Add a row to measure new code, e.g. (names of the new
# settings as the new code spells them)
#   "dipr_prior_t1": {"label": "DIPR + gated prior, 1 thread", "threads": 1,
#                     "overrides": {"runtime.threads": 1}, "odometry": {"motion_prior": True},
#                     "env": {"OMP_WAIT_POLICY": "PASSIVE"}},
DIPR_VARIANTS = {
    "dipr": {"label": "DIPR defaults (1 thread, gated prior, local map)", "threads": 1,
             "overrides": {}, "odometry": {}, "env": {}},
    "dipr_no_map": {"label": "DIPR, no local map", "threads": 1,
                    "overrides": {"odometry.local_map.enabled": False}, "odometry": {}, "env": {}},
    "dipr_no_prior": {"label": "DIPR, no motion prior", "threads": 1, "overrides": {},
                      "odometry": {"motion_prior": False}, "env": {}},
    "dipr_pipeline": {"label": "DIPR, no prior, no map (pipeline + cached keyframe)", "threads": 1,
                      "overrides": {"odometry.local_map.enabled": False},
                      "odometry": {"motion_prior": False}, "env": {}},
    "dipr_t2": {"label": "DIPR defaults, 2 threads", "threads": 2,
                "overrides": {"pipeline.threads": 2}, "odometry": {}, "env": {}},
}
DIPR_PRESET = "kitti"
# the alternatives: name -> label and the module it needs; they get every core of the machine.
# kiss_icp_no_ground: KISS-ICP on the points above NO_GROUND_Z (sensor frame), as in bench_compare:
# the simulated ground is exactly flat and holds KISS-ICP's point-to-point ICP near zero motion
ANCHORS = {"kiss_icp": {"label": "KISS-ICP 1.3.0", "module": "kiss_icp"},
           "kiss_icp_no_ground": {"label": f"KISS-ICP 1.3.0, points above z = {NO_GROUND_Z} m",
                                  "module": "kiss_icp"},
           "small_gicp": {"label": "small_gicp GICP, const. velocity", "module": "small_gicp"}}
ANCHOR_THREADS = os.cpu_count() or 1
# pair mode: name -> label, torch threads, overrides, runner (a PAIR_RUNNERS name, see there)
PAIR_VARIANTS = {
    "pair_t1": {"label": "register(source, target), 1 thread", "threads": 1, "overrides": {},
                "runner": "register"},
    "pair_cached_t1": {"label": "register(source, prepared target), 1 thread", "threads": 1,
                       "overrides": {}, "runner": "cached_target"},
    "pair_t2": {"label": "register(source, target), 2 threads", "threads": 2,
                "overrides": {"pipeline.threads": 2}, "runner": "register"},
    "pair_cached_t2": {"label": "register(source, prepared target), 2 threads", "threads": 2,
                       "overrides": {"pipeline.threads": 2}, "runner": "cached_target"},
}
# the live node: name -> label and ROS parameters on top of NODE_PARAMS (e.g. a threads setting)
NODE_PARAMS = {"mode": "consecutive", "queue_size": 1, "use_sim_time": True}
NODE_VARIANTS = {"node": {"label": "register_node, consecutive, defaults (prefetch)", "params": {}},
                 "node_no_prefetch": {"label": "register_node, prefetch off", "params": {"prefetch": False}}}

SIM = {"speed_mps": 10.0, "rate_hz": 10.0}
GAP_LENGTHS = (3, 4, 5)  # runs of dropped scans in sim_gaps (placed as bench_compare does)
JUMP_FRACTIONS = (0.15, 0.4, 0.65, 0.9)  # where the far-away scans replace the drive's own
# the goals of issues 10 and 14, checked per DIPR variant (quiet runs unless named)
GOALS = {"frame_median_s": 0.10, "x_kiss_icp": 1.5, "hog_over_quiet": 1.5}
GATE_TOLERANCE = (0.5, 2.0)  # m, deg: an accepted step further than this from the full pipeline's
WARMUP_FRAMES = 3  # run once untimed on a throw-away instance before the timed pass
PAIR_REPEAT = 10
QUICK = {"sim_scans": 10, "azimuth_steps": 600, "real_scans": 3, "gaps": (3,), "jumps": (0.2,),
         "pair_repeat": 1, "warmup_frames": 2}
# which modules a worker role needs (its interpreter is the first of this one, .venv,
# .venv-anchors that imports them); an anchor's role is its module
ROLE_MODULES = {"dipr": ("torch",), "node": ("rclpy",)}


# =============================================================================================
# worker side: the methods

def decode_message(cdr: np.ndarray) -> np.ndarray:
    """(N, 3) float32 finite points of one serialised (CDR) sensor_msgs/PointCloud2."""
    return decode_stamped(cdr)[0]


def decode_stamped(cdr: np.ndarray) -> tuple[np.ndarray, float]:
    """The points and the header stamp (s) of one serialised sensor_msgs/PointCloud2."""
    msg = bagio.typestore().deserialize_cdr(cdr.tobytes(), bagio.CLOUD_TYPE)
    return decode(msg).points, bagio.stamp_to_ns(msg.header.stamp) * 1e-9


def load_messages(npz: str) -> list[np.ndarray]:
    """The serialised clouds of a sequence, in order."""
    with np.load(npz) as z:
        return [z[f"cdr_{i}"] for i in range(int(z["count"]))]


class ConstantVelocityGicp:
    """small_gicp GICP frame to frame: each scan against the previous one, starting from the
    previous step (constant velocity); step(points) -> (pose, registered, info)."""

    def __init__(self, params: dict, threads: int):
        import small_gicp
        self.gicp, self.params, self.threads = small_gicp, params, threads
        self.previous = None  # (cloud, kd-tree) of the last scan
        self.pose, self.velocity = np.eye(4), np.eye(4)

    def __call__(self, points: np.ndarray, stamp: float | None = None):
        cloud = self.gicp.preprocess_points(np.asarray(points, np.float64),
                                            downsampling_resolution=self.params["voxel"],
                                            num_threads=self.threads)
        previous, self.previous = self.previous, cloud
        if previous is None:
            return self.pose.copy(), True, {}
        r = self.gicp.align(previous[0], cloud[0], previous[1], init_T_target_source=self.velocity,
                            registration_type="GICP",
                            max_correspondence_distance=self.params["icp_distance"],
                            num_threads=self.threads, max_iterations=self.params["gicp_iterations"])
        self.velocity = np.array(r.T_target_source)
        self.pose = self.pose @ self.velocity
        return self.pose.copy(), True, {"converged": bool(r.converged), "iterations": int(r.iterations)}


def make_stepper(job: dict):
    """step(points) -> (pose, registered, info) of the job's method (DIPR and KISS-ICP as in
    bench_compare's odometry)."""
    if job["method"] == "small_gicp":
        return ConstantVelocityGicp(job["params"], job["threads"])
    return odometry_stepper(job)


def run_frames(step, messages: list[np.ndarray]) -> dict:
    """Every message decoded and registered in order: poses, registered flags, per-frame info and
    times (decode, step, and the frame = both)."""
    out: dict = {k: [] for k in ("poses", "registered", "info", "decode_s", "step_s", "frame_s")}
    for cdr in messages:
        t0 = time.perf_counter()
        points, stamp = decode_stamped(cdr)
        t1 = time.perf_counter()
        pose, ok, info = step(points, stamp)
        t2 = time.perf_counter()
        out["poses"].append(np.asarray(pose, np.float64).tolist())
        out["registered"].append(bool(ok))
        out["info"].append(info)
        out["decode_s"].append(t1 - t0)
        out["step_s"].append(t2 - t1)
        out["frame_s"].append(t2 - t0)
    return out


def threads_in_use() -> dict:
    """What the process really runs with (torch's intra-op threads when torch is loaded)."""
    torch = sys.modules.get("torch")
    return {"torch": torch.get_num_threads() if torch else None,
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS")}


def worker_sequence(job: dict) -> dict:
    """One method over one sequence: a warm-up on its first frames, then the timed pass."""
    set_threads(job)
    messages = load_messages(job["npz"])
    run_frames(make_stepper(job), messages[:job["warmup_frames"]])
    step = make_stepper(job)
    base = rss_mib()
    out = run_frames(step, messages)
    out.update(baseline_rss_mib=base, versions=library_versions(job["method"]),
               threads_in_use=threads_in_use())
    return out


# =============================================================================================
# worker side: the gate check

def gate_check(odometry, reference, scans, tolerance=GATE_TOLERANCE, prior=None) -> dict:
    """Steps of `odometry` (a ScanOdometry) checked against the plain full pipeline: for every
    scan, `reference.register(scan, keyframe)` with the keyframe the odometry used. A violation
    is a step the odometry accepted that the reference rejects or places further than
    `tolerance` (m, deg) from its own transform; `missed` counts the opposite (rejected by the
    odometry, accepted by the reference). `prior(i)`, when given, is passed to the odometry's
    step of scan i as `prior=` (a motion prior from outside)."""
    keyframe, steps = None, []
    for i, (points, stamp) in enumerate(scans):
        kwargs = {} if prior is None else {"prior": prior(i)}
        try:
            update = odometry.step(points, stamp=stamp, **kwargs)
        except DiprError as exc:
            steps.append({"index": i, "accepted": False, "error": str(exc)})
            continue
        if update.result is not None:
            steps.append(check_step(i, update, reference.register(points, keyframe), tolerance))
        if update.keyframe:
            keyframe = points
    return summarize_gate(steps, tolerance)


def check_step(index: int, update, ref, tolerance) -> dict:
    """One step of the gate check: the odometry's decision against the reference result."""
    row = {"index": index, "accepted": bool(update.registered),
           "exit_stage": update.result.exit_stage, "reference_success": bool(ref.success)}
    if update.registered and ref.success:
        row["dt_m"] = relative_translation_error(update.relative, ref.transform)
        row["dr_deg"] = relative_rotation_error(update.relative, ref.transform)
    far = row.get("dt_m", 0.0) > tolerance[0] or row.get("dr_deg", 0.0) > tolerance[1]
    row["violation"] = bool(update.registered and (not ref.success or far))
    return row


def summarize_gate(steps: list[dict], tolerance) -> dict:
    """Counts of the gate check (the rows kept for the JSON)."""
    accepted = [s for s in steps if s["accepted"]]
    return {"steps": len(steps), "accepted": len(accepted),
            "violations": sum(s["violation"] for s in steps),
            "accepted_but_reference_rejected": sum(not s["reference_success"] for s in accepted),
            "accepted_but_disagreeing": sum(s["violation"] and s["reference_success"] for s in accepted),
            "missed": sum(not s["accepted"] and s.get("reference_success", False) for s in steps),
            "violation_indices": [s["index"] for s in steps if s["violation"]],
            "max_dt_m": max((s["dt_m"] for s in steps if "dt_m" in s), default=None),
            "max_dr_deg": max((s["dr_deg"] for s in steps if "dr_deg" in s), default=None),
            "exit_stages": dict(Counter(s.get("exit_stage", "error") for s in steps)),
            "tolerance_m_deg": list(tolerance), "rows": steps}


def dipr_odometry(job: dict):
    """The job's DIPR variant as a ScanOdometry."""
    from dipr_ros.core.odometry import ScanOdometry
    from dipr_ros.core.pipeline import DiprPipeline
    return ScanOdometry(DiprPipeline(job["preset"], job.get("overrides") or None),
                        **job.get("odometry", {}))


def worker_gate(job: dict) -> dict:
    """The gate check of one DIPR variant on one sequence (the preset's full pipeline as reference)."""
    from dipr_ros.core.pipeline import DiprPipeline
    set_threads(job)
    scans = [decode_stamped(m) for m in load_messages(job["npz"])]
    return gate_check(dipr_odometry(job), DiprPipeline(job["preset"]), scans)


# =============================================================================================
# worker side: pair mode and the node

def register_runner(pipeline, target):
    """Every call registers against the raw target (prepared again each time)."""
    return lambda source: pipeline.register(source, target)


# pair-mode runners: name -> factory(pipeline, target) -> register(source) -> Result. The factory
# runs once per variant, untimed (its time is reported as setup_s).
def cached_target_runner(pipeline, target):
    """The target prepared once (pyramid, descriptors, nodes), every source registered into it."""
    prepared = pipeline.prepare(target, "target")
    return lambda source: pipeline.register(source, prepared)


PAIR_RUNNERS = {"register": register_runner, "cached_target": cached_target_runner}


def worker_pair(job: dict) -> dict:
    """One pair registered `repeat` times against the same target (after one untimed warm-up)."""
    from dipr_ros.core.pipeline import DiprPipeline
    from dipr_ros.tools.datasets import read_pairs
    set_threads(job)
    sample = read_pairs(job["pairs_json"])[0]
    pipe = DiprPipeline(job["preset"], job.get("overrides") or None)
    t0 = time.perf_counter()
    register = PAIR_RUNNERS[job["runner"]](pipe, sample.target)
    setup_s = time.perf_counter() - t0

    def run(source, _target):
        r = register(source)
        return r.transform, r.success, {"exit_stage": r.exit_stage}
    timed_call(run, sample.source, sample.target)
    rows = [dict(id=f"{sample.id}#{k}", **timed_call(run, sample.source, sample.target))
            for k in range(job["repeat"])]
    return {"rows": rows, "setup_s": setup_s, "versions": library_versions("dipr"),
            "threads_in_use": threads_in_use()}


def bag_times(bag: str) -> dict:
    """Header stamp key ("sec.nanosec") -> the bag time (ns) at which dipr_play publishes it."""
    from dipr_ros.ros.messages import stamp_key
    with bagio.BagReader(bag) as r:
        return {stamp_key(r.deserialize(m).header.stamp): m.timestamp
                for m in r.messages([CLOUD_TOPIC])}


def play_bag(bag: str, namespace: str, timeout: float) -> dict:
    """dipr_play at rate 1 into the node's namespace (its points and clock); exit code and output."""
    cmd = [sys.executable, "-m", "dipr_ros.tools.play", bag, "--topics", CLOUD_TOPIC, "--rate", "1",
           "--wait-for-subscribers", "30", "--ros-args", "-r", f"{CLOUD_TOPIC}:={namespace}/points",
           "-r", f"/clock:={namespace}/clock"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))
    return {"exit_code": p.returncode, "output": (p.stdout + p.stderr).strip().splitlines()[-8:]}


def record_clock(client, namespace: str) -> list:
    """(receive time, clock ns) of every /clock message the player sends to the node."""
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock
    ticks: list = []
    client.node.create_subscription(
        Clock, f"{namespace}/clock",
        lambda m: ticks.append((time.monotonic(), m.clock.sec * 10**9 + m.clock.nanosec)),
        QoSProfile(depth=1000))
    return ticks


def wait_settled(client, timeout: float = 120.0) -> None:
    """Until the node's last diagnostic accounts for every scan it received (processed or
    dropped from its queue); call it once the player has ended."""
    def settled():
        if not client.diagnostics:
            return False
        v = client.diagnostics[-1][2]
        return int(v["jobs_processed"]) + int(v["queue_drops"]) >= int(v["messages_received"])
    client.wait_until(settled, timeout)
    time.sleep(1.0)  # the last pose and diagnostic travel on different topics


def node_rows(client, ticks: list, bag_ns: dict) -> list[dict]:
    """Per processed scan: latency from its publication (the /clock tick of its bag time) to
    its pose arriving, and what the node's diagnostic says."""
    rows = []
    for _t, _status, v in client.diagnostics:
        key = v.get("stamp", "")
        sent = next((t for t, ns in ticks if ns >= bag_ns.get(key, np.inf)), None)
        pose = client.pose_by_stamp.get(key)
        rows.append({"stamp": key, "exit_stage": v.get("exit_stage"),
                     "latency_wall_s": (pose[0] - sent) if pose and sent is not None else None,
                     "node_latency_s": float(v["latency_s"]), "processing_s": float(v["processing_s"]),
                     "decode_s": float(v["decode_s"]), "queue_wait_s": float(v["queue_wait_s"]),
                     "queue_drops": int(v["queue_drops"]), "received": int(v["messages_received"]),
                     "processed": int(v["jobs_processed"])})
    return rows


def worker_node(job: dict) -> dict:
    """register_node with the job's parameters fed by dipr_play from the bag (sim time)."""
    import rclpy
    from dipr_ros.ros.harness import NodeProcess, RegistrationClient, setup_ros_environ, unique_namespace
    env = setup_ros_environ()
    bag_ns = bag_times(job["bag"])
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ns = unique_namespace("bench_rt")
    node = NodeProcess(ns, job["params"], remaps={"/clock": "clock"}).start()
    client, play = None, None
    try:
        client = RegistrationClient(ns, context=ctx)
        ticks = record_clock(client, ns)
        if not client.wait_connected(("points",), 90.0, node=node):
            raise RuntimeError(f"register_node did not connect:\n{node.output()[-2000:]}")
        play = play_bag(job["bag"], ns, timeout=180.0)
        wait_settled(client)
        rows = node_rows(client, ticks, bag_ns)
    finally:
        if client is not None:
            client.close()
        rc = node.stop(signal.SIGINT)
        ctx.try_shutdown()
    return {"rows": rows, "published": len(bag_ns), "poses": len(client.pose_by_stamp),
            "node_exit_code": rc, "play": play, "ros_domain_id": env["ROS_DOMAIN_ID"],
            "versions": library_versions("dipr")}


WORKERS = {"sequence": worker_sequence, "gate": worker_gate, "pair": worker_pair,
           "node": worker_node}


# =============================================================================================
# parent side: interpreters, running, the CPU hog

def imports(python: str, modules) -> bool:
    """Whether `python` (with the repo on PYTHONPATH) imports every module; this interpreter is
    asked in-process (it has loaded torch with dipr_ros already)."""
    if python == sys.executable:
        try:
            for m in modules:
                importlib.import_module(m)
            return True
        except Exception:  # noqa: BLE001 - ImportError, OSError (a missing .so), ...
            return False
    code = "; ".join(f"import {m}" for m in modules) or "pass"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    try:
        return subprocess.run([python, "-c", code], env=env, capture_output=True,
                              timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def find_interpreters(roles, notes: list[str]) -> dict:
    """role -> the first interpreter of this one, .venv, .venv-anchors that imports its modules."""
    candidates = list(dict.fromkeys([sys.executable] + [str(ROOT / v / "bin" / "python") for v in
                                                         (".venv", ".venv-anchors")]))
    candidates = [c for c in candidates if Path(c).is_file()]
    out = {}
    for role in roles:
        modules = ROLE_MODULES.get(role, (role,))
        out[role] = next((c for c in candidates if imports(c, modules)), None)
        if out[role] is None:
            notes.append(f"{role} skipped: no interpreter of {candidates} imports "
                         f"{', '.join(modules)} (`make bench-realtime` sets them up)")
    return out


@contextlib.contextmanager
def cpu_hog(enabled: bool):
    """One busy-looping process beside the measured one while the block runs (when enabled)."""
    if not enabled:
        yield None
        return
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def uptime() -> str:
    """The `uptime` line (load averages), or the load averages alone where there is no uptime."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return "load average: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def run_job(runner: JobRunner, job: dict, label: str, python: str, threads: int, hog: bool,
            env: dict | None = None) -> dict:
    """The worker's result, quiet or beside the CPU hog, with the load average before and after."""
    load0 = os.getloadavg()
    with cpu_hog(hog):
        res = runner(job, label + (" + CPU hog" if hog else ""), python=python, threads=threads, env=env)
    res.update(hog=hog, loadavg_before=list(load0), loadavg_after=list(os.getloadavg()))
    return res


# =============================================================================================
# parent side: sequences

def encode_cdr(stamp_ns: int, points: np.ndarray, intensity: np.ndarray | None) -> np.ndarray:
    """A cloud as the CDR bytes of a sensor_msgs/PointCloud2 (frame velodyne)."""
    msg = bagio.pointcloud(stamp_ns, "velodyne", points, intensity)
    return np.frombuffer(bagio.typestore().serialize_cdr(msg, bagio.CLOUD_TYPE), np.uint8)


def write_sequence(cache: Path, name: str, messages: list[np.ndarray]) -> str:
    """The messages of a sequence as one .npz for the workers."""
    path = cache / f"{name}.npz"
    np.savez(path, count=len(messages), **{f"cdr_{i}": m for i, m in enumerate(messages)})
    return str(path)


def sequence(name: str, label: str, npz: str, slot_poses, slots, frame_poses, gaps=(), jumps=(),
             hog=True, gate=False, points=None) -> dict:
    """A sequence descriptor: slots = the original scan index of every frame, slot_poses the
    reference pose of every original index, frame_poses the reference of what each frame shows
    (a jump frame shows another place), gaps the dropped index runs, jumps the replaced frames."""
    gt = relative_to_first(np.asarray(slot_poses)[list(slots)])
    return {"name": name, "label": label, "npz": npz, "frames": len(slots), "slots": list(slots),
            "slot_poses": np.asarray(slot_poses), "frame_poses": np.asarray(frame_poses),
            "gaps": [list(g) for g in gaps], "jumps": list(jumps), "hog": hog, "gate": gate,
            "path_m": float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))),
            "points_median": percentile(points or [], 50)}


def real_sequence(data: Path, max_scans: int | None, cache: Path, notes: list[str]) -> dict | None:
    """raw22: the bag's clouds as recorded, their reference poses by header stamp."""
    path = data / REAL_BAG
    if not (path / "metadata.yaml").is_file():
        notes.append(f"real sequence skipped: {path} not found")
        return None
    with bagio.BagReader(path) as r:
        refs = {}
        for m in r.messages([REFERENCE_TOPIC]):
            stamp, T, _ = bagio.pose_of(r.deserialize(m), r.topics[REFERENCE_TOPIC].msgtype)
            refs[stamp] = T
        clouds = [(bagio.stamp_to_ns(r.deserialize(m).header.stamp), np.frombuffer(m.data, np.uint8))
                  for m in r.messages([CLOUD_TOPIC])][:max_scans]
    poses = np.array([refs[s] for s, _ in clouds])
    points = [len(decode_message(c)) for _, c in clouds]
    npz = write_sequence(cache, "raw22", [c for _, c in clouds])
    return sequence("raw22", f"KITTI-raw, {len(clouds)} real HDL-64 scans at 10 Hz (reference: ICP "
                    "chain)", npz, poses, range(len(clouds)), poses, points=points)


def jump_plan(num_scans: int, fractions, taken: set) -> list[dict]:
    """Frames replaced by the scan from half the drive away: {'slot', 'source'} per jump."""
    out = []
    for f in fractions:
        slot = int(round(f * num_scans))
        while slot in taken and slot < num_scans - 1:
            slot += 1
        if 0 < slot < num_scans and slot not in taken:
            out.append({"slot": slot, "source": (slot + num_scans // 2) % num_scans})
            taken.add(slot)
    return out


def sim_sequences(num_scans: int, seed: int, azimuth_steps, gap_lengths, jump_fractions,
                  cache: Path) -> list[dict]:
    """sim (the drive as simulated) and sim_gaps (dropped runs and jumps) over the same scans."""
    from dipr_ros.sim import lidar_drive
    drive = lidar_drive(seed, num_scans, azimuth_steps=azimuth_steps, **SIM)
    stamps = [int(round(s * 1e9)) for s in drive["stamps"]]
    messages = [encode_cdr(stamps[k], drive["scans"][k], drive["intensities"][k])
                for k in range(num_scans)]
    poses, points = np.asarray(drive["poses"]), [len(s) for s in drive["scans"]]
    sim = sequence("sim", f"simulated HDL-64 drive, {num_scans} scans at 10 Hz, 10 m/s (seed {seed})",
                   write_sequence(cache, "sim", messages), poses, range(num_scans), poses, points=points)
    gaps = gap_plan(num_scans, list(gap_lengths))
    dropped = {i for g in gaps for i in g}
    jumps = jump_plan(num_scans, jump_fractions, dropped | {0} | {g[-1] + 1 for g in gaps})
    frame_poses = poses.copy()
    for j in jumps:
        s = j["source"]
        messages[j["slot"]] = encode_cdr(stamps[j["slot"]], drive["scans"][s], drive["intensities"][s])
        frame_poses[j["slot"]] = poses[s]
    slots = [i for i in range(num_scans) if i not in dropped]
    gapped = sequence(
        "sim_gaps", f"the simulated drive with {len(gaps)} dropped runs ("
        + "/".join(str(len(g)) for g in gaps) + f" scans) and {len(jumps)} jumps (a scan from "
        f"{num_scans // 2 * SIM['speed_mps'] / SIM['rate_hz']:.0f} m away)",
        write_sequence(cache, "sim_gaps", [messages[i] for i in slots]), poses, slots,
        frame_poses[slots], gaps, jumps, hog=False, gate=True, points=[points[i] for i in slots])
    return [sim, gapped]


def describe(seq: dict) -> dict:
    """The JSON part of a sequence descriptor."""
    keep = ("name", "label", "frames", "slots", "gaps", "jumps", "hog", "gate", "path_m",
            "points_median")
    return {k: seq[k] for k in keep}


# =============================================================================================
# parent side: scoring

def timing(res: dict) -> dict:
    """Per-frame time statistics (the first frame only initialises and is left out)."""
    frames, steps = res["frame_s"][1:], res["step_s"][1:]
    return {"frames": len(frames), "frame_median_s": percentile(frames, 50),
            "frame_p90_s": percentile(frames, 90), "frame_max_s": max(frames, default=None),
            "step_median_s": percentile(steps, 50), "decode_median_s": percentile(res["decode_s"], 50),
            "loadavg_before": res["loadavg_before"], "loadavg_after": res["loadavg_after"]}


def step_metrics(est: np.ndarray, gt: np.ndarray, registered: list[bool]) -> dict:
    """Frame-to-frame errors (RPE over consecutive frames: median, p90) and the steps that were
    registered within the KITTI rule (RRE < 5 deg, RTE < 2 m)."""
    rows = [evaluate(inverse_transform(est[a - 1]) @ est[a], inverse_transform(gt[a - 1]) @ gt[a],
                     "KITTI", registered=registered[a]) for a in range(1, len(est))]
    t, r = [x["rte_m"] for x in rows], [x["rre_deg"] for x in rows]
    return {"steps": len(rows), "steps_ok": sum(x["success"] for x in rows),
            "failed_steps": [a for a, x in enumerate(rows, 1) if not x["success"]],
            "rpe_t_median_m": percentile(t, 50), "rpe_t_p90_m": percentile(t, 90),
            "rpe_r_median_deg": percentile(r, 50), "rpe_r_p90_deg": percentile(r, 90)}


def jump_outcomes(est: np.ndarray, seq: dict, registered: list[bool]) -> list[dict]:
    """Per jump frame: rejected, or accepted and right / wrong by the KITTI rule on the step."""
    out = []
    for j in seq["jumps"]:
        f = seq["slots"].index(j["slot"])
        ref = seq["frame_poses"]
        m = evaluate(inverse_transform(est[f - 1]) @ est[f], inverse_transform(ref[f - 1]) @ ref[f],
                     "KITTI")
        outcome = "rejected" if not registered[f] else "accepted, right" if m["success"] else \
            "accepted, wrong"
        out.append({"slot": j["slot"], "source": j["source"], "outcome": outcome,
                    "rte_m": m["rte_m"], "rre_deg": m["rre_deg"]})
    return out


def on_so3(poses) -> np.ndarray:
    """Poses with their rotation blocks projected onto the nearest rotation. DIPR's come from
    float32 arithmetic, orthonormal to ~1e-7 only, and the arccos of the trace in
    relative_rotation_error turns that alone into up to ~0.05 deg (RRE(T, T) > 0)."""
    from scipy.spatial.transform import Rotation
    out = np.array(poses, dtype=np.float64)
    out[:, :3, :3] = Rotation.from_matrix(out[:, :3, :3]).as_matrix()
    return out


def accuracy(res: dict, seq: dict) -> dict:
    """Drift, ATE, RPE, the gap steps (bench_compare's odometry metrics) and the steps registered,
    over the frames that are not jumps; the jumps' own outcomes."""
    est = on_so3(res["poses"])
    jump_slots = {j["slot"] for j in seq["jumps"]}
    keep = [f for f, s in enumerate(seq["slots"]) if s not in jump_slots]
    reg = [res["registered"][f] for f in keep]
    scored = {"poses": est[keep].tolist(), "times_s": [res["frame_s"][f] for f in keep],
              "registered": reg, "peak_rss_mib": res["peak_rss_mib"],
              "baseline_rss_mib": res["baseline_rss_mib"], "versions": res["versions"]}
    drive = {"poses": seq["slot_poses"], "kept": [seq["slots"][f] for f in keep], "gaps": seq["gaps"]}
    out = odometry_metrics(scored, drive)
    gt = relative_to_first(seq["slot_poses"][drive["kept"]])
    out.update(step_metrics(est[keep], gt, reg))
    out["jumps"] = jump_outcomes(est, seq, res["registered"])
    out["exit_stages"] = dict(Counter(i.get("exit_stage") for i in res["info"] if i.get("exit_stage")))
    return out


def frame_rows(res: dict) -> list[dict]:
    """Per-frame record for the JSON: times, registered, exit stage."""
    return [{"frame_s": f, "decode_s": d, "step_s": s, "registered": r,
             "exit_stage": i.get("exit_stage")}
            for f, d, s, r, i in zip(res["frame_s"], res["decode_s"], res["step_s"],
                                     res["registered"], res["info"])]


def score_run(res: dict, seq: dict) -> dict:
    """What the report keeps of one method's run over a sequence."""
    if "error" in res:
        return {"error": res["error"], "hog": res.get("hog")}
    return {"timing": timing(res), "accuracy": accuracy(res, seq), "frames": frame_rows(res),
            "peak_rss_mib": res["peak_rss_mib"], "threads_in_use": res["threads_in_use"],
            "versions": res["versions"], "hog": res["hog"]}


def ratio(a, b):
    """a / b, None when either is missing."""
    return a / b if a is not None and b else None


def add_ratios(odometry: dict) -> None:
    """Per sequence and method: hog / quiet (median, p90) and x KISS-ICP in the same condition."""
    for methods in odometry.values():
        kiss = methods.get("kiss_icp", {})
        for runs in methods.values():
            t = {c: r.get("timing", {}) for c, r in runs.items() if c in ("quiet", "hog")}
            runs["ratios"] = {
                "hog_over_quiet_median": ratio(t.get("hog", {}).get("frame_median_s"),
                                               t.get("quiet", {}).get("frame_median_s")),
                "hog_over_quiet_p90": ratio(t.get("hog", {}).get("frame_p90_s"),
                                            t.get("quiet", {}).get("frame_p90_s")),
                **{f"over_kiss_icp_{c}": ratio(t.get(c, {}).get("frame_median_s"),
                                               kiss.get(c, {}).get("timing", {}).get("frame_median_s"))
                   for c in ("quiet", "hog")}}


def summarize_pair(res: dict, sample) -> dict:
    """Pair-mode rows scored (bench_compare's rules) and summarized."""
    if "error" in res:
        return {"error": res["error"], "hog": res.get("hog")}
    rows = score_rows([sample] * len(res["rows"]), res["rows"])
    return {"summary": summarize(rows), "rows": rows, "setup_s": res["setup_s"], "hog": res["hog"],
            "loadavg_before": res["loadavg_before"], "loadavg_after": res["loadavg_after"],
            "threads_in_use": res["threads_in_use"]}


def summarize_node(res: dict) -> dict:
    """Drops and latency of one node run."""
    if "error" in res:
        return {"error": res["error"], "hog": res.get("hog")}
    rows = res["rows"]
    last = rows[-1] if rows else {}
    # the first scan only initialises (exit stage none); dipr_play's /clock also sits at its
    # bag time while waiting for subscribers, so its publish time is not known either
    scans = [r for r in rows if r["exit_stage"] != "none"]
    col = lambda k: [r[k] for r in scans if r[k] is not None]  # noqa: E731
    return {"published": res["published"], "received": last.get("received", 0),
            "processed": last.get("processed", 0), "queue_drops": last.get("queue_drops", 0),
            "lost_in_transport": res["published"] - last.get("received", 0), "poses": res["poses"],
            **{f"{k}_{q}": percentile(col(k), p) for k in ("latency_wall_s", "node_latency_s",
                                                           "processing_s", "decode_s")
               for q, p in (("median", 50), ("p90", 90))},
            "node_exit_code": res["node_exit_code"], "play": res["play"], "hog": res["hog"],
            "loadavg_before": res["loadavg_before"], "loadavg_after": res["loadavg_after"],
            "rows": rows}


# =============================================================================================
# parent side: the plan

def method_table(variants: list[str], anchors: list[str], warmup_frames: int) -> dict:
    """name -> (label, role, job fields, threads, env) of every method of the run."""
    out = {}
    for v in variants:
        d = DIPR_VARIANTS[v]
        out[v] = {"label": d["label"], "role": "dipr", "threads": d["threads"], "env": d.get("env") or {},
                  "job": {"method": "dipr_fpfh", "variant": v, "preset": DIPR_PRESET,
                          "overrides": d["overrides"], "odometry": d["odometry"],
                          "warmup_frames": warmup_frames}}
    from dipr_ros.core.config import load_config
    params = anchor_params("lidar", load_config(DIPR_PRESET).icp.max_correspondence_distance)
    for a in anchors:
        out[a] = {"label": ANCHORS[a]["label"], "role": ANCHORS[a]["module"], "threads": ANCHOR_THREADS,
                  "env": {},
                  "job": {"method": a, "warmup_frames": warmup_frames,
                          "params": {k: params[k] for k in ("voxel", "icp_distance", "gicp_iterations")}}}
    return out


def conditions(hog: bool) -> list[str]:
    """quiet, then (unless disabled) beside the CPU hog."""
    return ["quiet", "hog"] if hog else ["quiet"]


def run_odometry(runner, sequences: list[dict], methods: dict, pythons: dict, hog: bool) -> dict:
    """{sequence: {method: {condition: scored run}}}: each method quiet then with the hog, one
    after the other on the same messages."""
    out: dict = {}
    for seq in sequences:
        out[seq["name"]] = {}
        for name, m in methods.items():
            runs = {}
            for cond in conditions(hog and seq["hog"]):
                job = dict(m["job"], task="sequence", npz=seq["npz"])
                res = run_job(runner, job, f"{seq['name']}: {m['label']} ({seq['frames']} frames)",
                              pythons[m["role"]], m["threads"], cond == "hog", m["env"])
                runs[cond] = score_run(res, seq)
            out[seq["name"]][name] = runs
    add_ratios(out)
    return out


def gate_groups(methods: dict) -> list[list[str]]:
    """The DIPR variants grouped by what the gate check depends on (preset, overrides,
    ScanOdometry arguments): variants that differ only in threads or environment share one."""
    groups: dict = {}
    for name, m in methods.items():
        if m["role"] == "dipr":
            key = json.dumps([m["job"][k] for k in ("preset", "overrides", "odometry")], sort_keys=True)
            groups.setdefault(key, []).append(name)
    return list(groups.values())


def run_gate_checks(runner, sequences: list[dict], methods: dict, python: str) -> dict:
    """{sequence: {DIPR variant: gate check}} on the sequences marked for it; one run per group
    of gate_groups, reported under each of its variants (with `same_as`)."""
    out: dict = {}
    for seq in (s for s in sequences if s["gate"]):
        for names in gate_groups(methods):
            m = methods[names[0]]
            job = dict(m["job"], task="gate", npz=seq["npz"])
            res = run_job(runner, job, f"{seq['name']}: gate check of {m['label']}", python,
                          m["threads"], False, m["env"])
            for name in names:
                out.setdefault(seq["name"], {})[name] = dict(res, same_as=names[0])
    return out


def run_pair_mode(runner, data: Path, variants: list[str], repeat: int, python: str, hog: bool,
                  notes: list[str]) -> dict:
    """{variant: {condition: summary}} of the KITTI 00 pair against the same target."""
    from dipr_ros.tools.datasets import read_pairs
    path = data / KITTI_PAIR / "pairs.json"
    if not variants:
        return {}
    if not path.is_file():
        notes.append(f"pair mode skipped: {path} not found")
        return {}
    sample = read_pairs(path)[0]
    out: dict = {}
    for name in variants:
        v = PAIR_VARIANTS[name]
        job = {"task": "pair", "method": "dipr_pair", "pairs_json": str(path), "preset": DIPR_PRESET,
               "overrides": v["overrides"], "runner": v["runner"], "repeat": repeat}
        out[name] = {c: summarize_pair(run_job(runner, job, f"pair mode: {v['label']} x{repeat}",
                                               python, v["threads"], c == "hog"), sample)
                     for c in conditions(hog)}
    return out


def run_node(runner, data: Path, python: str, hog: bool, notes: list[str]) -> dict:
    """{variant: {condition: summary}} of the live node fed from the real bag."""
    bag = data / REAL_BAG
    if not (bag / "metadata.yaml").is_file():
        notes.append(f"node skipped: {bag} not found")
        return {}
    out: dict = {}
    for name, v in NODE_VARIANTS.items():
        job = {"task": "node", "method": "dipr_node", "bag": str(bag),
               "params": dict(NODE_PARAMS, **v["params"])}
        out[name] = {c: summarize_node(run_job(runner, job, f"node: {v['label']}", python,
                                               ANCHOR_THREADS, c == "hog"))
                     for c in conditions(hog)}
    return out


# =============================================================================================
# report: Markdown

def md_table(columns: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table (and a blank line after it)."""
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)] \
        + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows] + [""]


def pair_of(d: dict | None, median: str, p90: str, spec: str = ".3f") -> str:
    """'median / p90' of two keys of d; '-' without d."""
    return f"{fmt(d.get(median), spec)} / {fmt(d.get(p90), spec)}" if d else "-"


def load_text(r: dict | None) -> str:
    """'1.2 -> 1.9': the 1-minute load average before and after a run; '-' without one."""
    return f"{r['loadavg_before'][0]:.1f} -> {r['loadavg_after'][0]:.1f}" if r else "-"


def md_timing(report: dict) -> list[str]:
    """Per timed sequence: frame time quiet / hog, the ratios, decode, load."""
    L = []
    for seq in report["sequences"]:
        runs = report["odometry"].get(seq["name"], {})
        if not seq["hog"] or not runs:
            continue
        rows = []
        for name, r in runs.items():
            q, h, x = r.get("quiet", {}).get("timing"), r.get("hog", {}).get("timing"), r["ratios"]
            rows.append([report["methods"][name]["label"],
                         pair_of(q, "frame_median_s", "frame_p90_s"),
                         pair_of(h, "frame_median_s", "frame_p90_s"), fmt(x["hog_over_quiet_median"]),
                         f"{fmt(x['over_kiss_icp_quiet'])} / {fmt(x['over_kiss_icp_hog'])}",
                         fmt(q and q["decode_median_s"], ".4f"), f"{load_text(q)}; {load_text(h)}"])
        L += [f"#### {seq['label']}", ""] + md_table(
            ["method", "frame med / p90 s quiet", "with CPU hog", "hog / quiet (med)",
             "x KISS-ICP quiet / hog", "decode med s", "load 1 min quiet; hog"], rows)
    return L


def accuracy_row(seq: dict, label: str, a: dict) -> list[str]:
    """One row of the accuracy table."""
    drift = seq["name"] != "raw22"
    jumps = Counter(j["outcome"] for j in a["jumps"])
    return [seq["name"], label, pair_of(a, "rpe_t_median_m", "rpe_t_p90_m"),
            pair_of(a, "rpe_r_median_deg", "rpe_r_p90_deg"),
            fmt(a["translation_drift_pct"]) if drift else "-",
            fmt(a["rotation_drift_deg_per_100m"]) if drift else "-", fmt(a["ate_m"]["rmse"], ".3f"),
            f"{a['steps_ok']}/{a['steps']} ({100 * a['steps_ok'] / max(a['steps'], 1):.0f} %)",
            f"{a['gap_steps_ok']}/{len(a['gaps'])}" if a["gaps"] else "-",
            f"{jumps['rejected']} / {jumps['accepted, right']} / {jumps['accepted, wrong']}"
            if a["jumps"] else "-"]


def md_accuracy(report: dict) -> list[str]:
    """Per sequence (quiet runs): RPE, drift, ATE, steps registered, gaps, jumps."""
    rows, segments = [], {}
    for seq in report["sequences"]:
        for name, runs in report["odometry"].get(seq["name"], {}).items():
            a = runs.get("quiet", {}).get("accuracy")
            if a:
                rows.append(accuracy_row(seq, report["methods"][name]["label"], a))
                segments.setdefault(seq["name"], a["drift_segments"])
    segments.pop("raw22", None)
    return md_table(["sequence", "method", "RPE t med / p90 m", "RPE r med / p90 deg", "drift %",
                     "drift deg/100 m", "ATE m", "steps ok", "gap steps ok",
                     "jumps rejected / right / wrong"], rows) \
        + ["Drift segments: " + "; ".join(f"{k}: {v}" for k, v in segments.items()), ""]


def md_gate(report: dict) -> list[str]:
    """The gate check per DIPR variant."""
    L = []
    for seq, variants in report["gate_check"].items():
        for name, g in variants.items():
            if g.get("same_as", name) != name:
                continue  # reported with the variant that ran it
            label = " = ".join(report["methods"][n]["label"] for n, x in variants.items()
                               if x.get("same_as", n) == name)
            if "error" in g:
                L.append(f"- {seq}, {label}: failed ({g['error']})")
                continue
            L.append(f"- {seq}, {label}: {g['accepted']} of {g['steps']} steps accepted; "
                     f"**{g['violations']} violations** ({g['accepted_but_reference_rejected']} "
                     f"the full pipeline rejects, {g['accepted_but_disagreeing']} further than "
                     f"{g['tolerance_m_deg'][0]} m / {g['tolerance_m_deg'][1]} deg from it); "
                     f"{g['missed']} missed (rejected, the full pipeline accepts); exit stages "
                     f"{g['exit_stages']}; load {load_text(g)}")
    return L + [""] if L else []


def md_pair(report: dict) -> list[str]:
    """Pair mode per variant: time quiet / hog, ratio, accuracy."""
    rows = []
    for name, runs in report["pair_mode"].items():
        q, h = runs.get("quiet", {}), runs.get("hog", {})
        qs, hs = q.get("summary"), h.get("summary")
        rows.append([PAIR_VARIANTS[name]["label"], pair_of(qs, "time_median_s", "time_p90_s"),
                     pair_of(hs, "time_median_s", "time_p90_s"),
                     fmt(ratio((hs or {}).get("time_median_s"), (qs or {}).get("time_median_s"))),
                     fmt((qs or {}).get("rre_median_deg")), fmt((qs or {}).get("rte_median_m"), ".3f"),
                     fmt(q.get("setup_s"), ".3f"),
                     f"{load_text(q if qs else None)}; {load_text(h if hs else None)}"])
    return md_table(["variant", "time med / p90 s quiet", "with CPU hog", "hog / quiet", "RRE deg",
                     "RTE m", "setup s", "load quiet; hog"], rows) if rows else []


def node_row(label: str, cond: str, s: dict) -> list[str]:
    """One row of the node table."""
    if "error" in s:
        return [label, cond, f"failed: {s['error']}"] + [""] * 5
    return [label, cond, f"{s['published']} / {s['received']} / {s['processed']}", s["queue_drops"],
            pair_of(s, "latency_wall_s_median", "latency_wall_s_p90"),
            pair_of(s, "node_latency_s_median", "node_latency_s_p90"),
            fmt(s["processing_s_median"], ".3f"), load_text(s)]


def md_node(report: dict) -> list[str]:
    """The live node per variant and condition: drops, latency."""
    rows = [node_row(NODE_VARIANTS[name]["label"], cond, s)
            for name, runs in report["node"].items() for cond, s in runs.items()]
    return md_table(["node", "condition", "published / received / processed", "queue drops",
                     "latency stamp -> pose med / p90 s", "node latency med / p90 s (sim clock)",
                     "processing med s", "load"], rows) if rows else []


def goal(name: str, subject: str, value, target: str, met: bool) -> list[dict]:
    """One goal check ([] when there is no value to check)."""
    return [] if value is None else [{"goal": name, "subject": subject, "value": value,
                                      "target": target, "met": bool(met)}]


def odometry_goals(subject: str, runs: dict, kiss: dict | None, timed: bool) -> list[dict]:
    """The goals of one DIPR variant on one sequence (quiet run; time goals on timed sequences)."""
    t, a, x = runs["quiet"]["timing"], runs["quiet"]["accuracy"], runs["ratios"]
    out = goal("steps ok %", subject, 100 * a["steps_ok"] / max(a["steps"], 1), "100",
               a["steps_ok"] == a["steps"])
    if kiss:
        out += goal("RPE t median m", subject, a["rpe_t_median_m"],
                    f"<= KISS-ICP's {kiss['rpe_t_median_m']:.3f}",
                    a["rpe_t_median_m"] <= kiss["rpe_t_median_m"])
    if not timed:
        return out
    med, over, hog = t["frame_median_s"], x["over_kiss_icp_quiet"], x["hog_over_quiet_median"]
    return out + goal("frame median s", subject, med, f"<= {GOALS['frame_median_s']}",
                      med is not None and med <= GOALS["frame_median_s"]) \
        + goal("x KISS-ICP (median)", subject, over, f"<= {GOALS['x_kiss_icp']}",
               over is not None and over <= GOALS["x_kiss_icp"]) \
        + goal("CPU hog / quiet (median)", subject, hog, f"<= {GOALS['hog_over_quiet']}",
               hog is not None and hog <= GOALS["hog_over_quiet"])


def goal_checks(report: dict) -> list[dict]:
    """The goals of issues 10 / 14: every DIPR variant and sequence, the gate check, the node."""
    out, timed = [], {s["name"] for s in report["sequences"] if s["hog"]}
    for seq, methods in report["odometry"].items():
        kiss = methods.get("kiss_icp", {}).get("quiet", {}).get("accuracy")
        for name, runs in methods.items():
            if report["methods"][name]["role"] == "dipr" and "accuracy" in runs.get("quiet", {}):
                out += odometry_goals(f"{seq}: {report['methods'][name]['label']}", runs, kiss,
                                      seq in timed)
    for seq, variants in report["gate_check"].items():
        for name, g in variants.items():
            out += goal("gate violations", f"{seq}: {report['methods'][name]['label']}",
                        g.get("violations"), "0", g.get("violations") == 0)
    for name, runs in report["node"].items():
        drops = runs.get("quiet", {}).get("queue_drops")
        out += goal("node queue drops (quiet)", NODE_VARIANTS[name]["label"], drops, "0", drops == 0)
    return out


def md_goals(report: dict) -> list[str]:
    """The goal checks as a table."""
    return md_table(["goal", "run", "value", "target", "met"],
                    [[g["goal"], g["subject"], f"{g['value']:.3g}", g["target"],
                      "yes" if g["met"] else "NO"] for g in report["goals"]])


def md_section(report: dict) -> str:
    """The `## Real-time front-end` section of RESULTS.md."""
    m = report["machine"]
    L = [SECTION, "",
         f"Generated by `benchmarks/bench_realtime.py` on {report['date']} ({report['mode']}; "
         f"`{report['command']}`); every number in this section comes from that run "
         f"({report['json']}). Machine: {m['cpu_count']} CPU cores, shared; `uptime` at the start: "
         f"{m['uptime_start']}; at the end: {m['uptime_end']}.", "",
         "Every method gets the same serialised PointCloud2 messages; a frame's time is "
         "deserialising + decoding + the method's step (the first frame, which only initialises, "
         "is left out). Methods run one after the other, each in a fresh process, quiet and then "
         "beside one busy-looping process (CPU hog). KISS-ICP and small_gicp use "
         f"{ANCHOR_THREADS} threads (KISS-ICP: its defaults, voxel = max_range / 100; small_gicp: "
         f"GICP to the previous scan from the last step, voxel {VOXEL['lidar']} m). DIPR: "
         "ScanOdometry (kitti preset, keyframe every 1 m / 10 deg), torch threads as named.", "",
         "### Per-frame time", ""]
    L += md_timing(report)
    L += ["### Accuracy (quiet runs)", "",
          "RPE: frame-to-frame error against the reference (real bag: an ICP chain, not GT). "
          "Steps ok: registered and within the KITTI rule (RRE < 5 deg, RTE < 2 m), the steps "
          "across dropped runs included; jump frames (a scan from far away) are scored apart and "
          "left out of the other columns. Drift: KITTI devkit style (translation %, rotation "
          "deg / 100 m), not given for the short real sequence. Estimated rotations are projected "
          "onto SO(3) before scoring (DIPR's are orthonormal to ~1e-7 only, worth up to 0.05 deg "
          "of RRE by itself).", ""]
    L += md_accuracy(report)
    gate = md_gate(report)
    if gate:
        L += ["### Gate check (each accepted step against the full pipeline on the same pair)", ""]
        L += gate
    node = md_node(report)
    if node:
        L += ["### The live node (dipr_play at rate 1 from the real bag, queue_size 1, sim time)", "",
              "Latency stamp -> pose: from the /clock tick at which dipr_play publishes the scan to "
              "its pose arriving at the client (wall clock); the node's own figure is on the sim "
              "clock, which stops when the bag ends. Both leave out the first scan (it only "
              "initialises).", ""]
        L += node
    L += ["### Goals (issues 10 and 14)", ""] + md_goals(report)
    pair = md_pair(report)
    if pair:
        L += [f"### Pair mode (KITTI 00 pair, the same target, {report['settings']['pair_repeat']} "
              "repeats after a warm-up)", ""]
        L += pair
    if report["notes"]:
        L += ["Notes: " + "; ".join(report["notes"]), ""]
    return "\n".join(L)


def write_results_section(md_path: Path, report: dict) -> Path:
    """Write or update the `## Real-time front-end` section of `md_path` (the rest is kept)."""
    text = md_path.read_text() if md_path.is_file() else ""
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(replace_section(text, SECTION, md_section(report)).lstrip("\n"))
    print(f"wrote {md_path} ({SECTION})")
    return md_path


# =============================================================================================
# main

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"smoke test: {QUICK['sim_scans']} small "
                   f"simulated scans, {QUICK['real_scans']} real ones, no CPU hog, no node")
    p.add_argument("--no-anchors", action="store_true", help="DIPR only (no KISS-ICP / small_gicp)")
    p.add_argument("--no-node", action="store_true", help="skip the live node")
    p.add_argument("--no-hog", action="store_true", help="quiet runs only")
    p.add_argument("--sim-scans", type=int, help="scans of the simulated drive (default 200)")
    p.add_argument("--variants", nargs="+", choices=list(DIPR_VARIANTS),
                   help="DIPR variants to run (default all of DIPR_VARIANTS)")
    p.add_argument("--pair-variants", nargs="*", choices=list(PAIR_VARIANTS),
                   help="pair-mode variants (default all of PAIR_VARIANTS; none: no pair mode)")
    p.add_argument("--pair-repeat", type=int, help=f"pair-mode repeats (default {PAIR_REPEAT})")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated drive")
    p.add_argument("--data", type=Path, default=Path(os.environ.get(
        "DIPR_SHARED_DATA", ROOT.parent / "shared" / "data")), help="the real data folder")
    add_run_args(p, "the JSON and RESULTS.md")
    return p


def resolve(args) -> dict:
    """The sizes of this run from --quick and the flags."""
    q = args.quick
    return {"sim_scans": args.sim_scans or (QUICK["sim_scans"] if q else 200),
            "azimuth_steps": QUICK["azimuth_steps"] if q else None,
            "real_scans": QUICK["real_scans"] if q else None,
            "gaps": QUICK["gaps"] if q else GAP_LENGTHS,
            "jumps": QUICK["jumps"] if q else JUMP_FRACTIONS,
            "pair_repeat": args.pair_repeat or (QUICK["pair_repeat"] if q else PAIR_REPEAT),
            "warmup_frames": QUICK["warmup_frames"] if q else WARMUP_FRAMES,
            "hog": not (q or args.no_hog), "node": not (q or args.no_node),
            "variants": args.variants or list(DIPR_VARIANTS),
            "pair_variants": list(PAIR_VARIANTS) if args.pair_variants is None else args.pair_variants,
            "anchors": [] if args.no_anchors else list(ANCHORS)}


def output_paths(args, date: str) -> tuple[Path, Path]:
    """(json, markdown) paths."""
    if args.out:
        return args.out / f"realtime_{date}.json", args.out / "RESULTS.md"
    return ROOT / "benchmarks" / "results" / f"realtime_{date}.json", ROOT / "benchmarks" / "RESULTS.md"


def reproduce_command(argv: list[str]) -> str:
    """The command line that repeats this run from the repository root."""
    python = os.path.relpath(sys.executable, ROOT) if sys.executable.startswith(str(ROOT)) \
        else sys.executable
    return " ".join(["PYTHONPATH=.", python, "benchmarks/bench_realtime.py"] + argv)


def worker_roles(size: dict) -> list[str]:
    """The worker roles this run needs: DIPR, the anchors' modules, the node."""
    return ["dipr"] + sorted({ANCHORS[a]["module"] for a in size["anchors"]}) \
        + (["node"] if size["node"] else [])


def measure(args, size: dict, methods: dict, pythons: dict, notes: list[str]) -> dict:
    """Every measurement of the run, one after the other: the sequences through every method,
    the gate checks, pair mode, the node."""
    with tempfile.TemporaryDirectory(prefix="bench_realtime_") as tmp:
        work = Path(tmp)
        runner = JobRunner(work, 1, args.job_timeout, script=Path(__file__))
        print("sequences: reading the bag, simulating the drive")
        real = real_sequence(args.data, size["real_scans"], work, notes)
        sequences = ([real] if real else []) + sim_sequences(
            size["sim_scans"], args.seed, size["azimuth_steps"], size["gaps"], size["jumps"], work)
        return {
            "sequences": [describe(s) for s in sequences],
            "odometry": run_odometry(runner, sequences, methods, pythons, size["hog"]),
            "gate_check": run_gate_checks(runner, sequences, methods, pythons["dipr"]),
            "pair_mode": run_pair_mode(runner, args.data, size["pair_variants"], size["pair_repeat"],
                                       pythons["dipr"], size["hog"], notes),
            "node": run_node(runner, args.data, pythons["node"], size["hog"], notes)
            if pythons.get("node") else {}}


def settings(args, size: dict) -> dict:
    """What the run measured with: sizes, the variant tables, the anchors, the node, the sim."""
    return {**size, "dipr_variant_table": {v: DIPR_VARIANTS[v] for v in size["variants"]},
            "dipr_preset": DIPR_PRESET, "anchor_table": {a: ANCHORS[a] for a in size["anchors"]},
            "anchor_threads": ANCHOR_THREADS,
            "pair_variant_table": {v: PAIR_VARIANTS[v] for v in size["pair_variants"]},
            "node_params": NODE_PARAMS, "node_variant_table": NODE_VARIANTS, "sim": SIM,
            "seed": args.seed, "gate_tolerance_m_deg": list(GATE_TOLERANCE),
}


def machine(pythons: dict, start: tuple) -> dict:
    """The machine, the interpreters and its load at the start (`start`: uptime, loadavg) and now."""
    return {"cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "interpreters": pythons,
            "uptime_start": start[0], "uptime_end": uptime(), "loadavg_start": list(start[1]),
            "loadavg_end": list(os.getloadavg())}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.worker:
        return worker_main(*args.worker, workers=WORKERS)
    size, notes = resolve(args), []
    date = str(datetime.date.today())
    json_path, md_path = output_paths(args, date)
    start = (uptime(), os.getloadavg())
    print(f"start: {start[0]}")
    pythons = find_interpreters(worker_roles(size), notes)
    if pythons["dipr"] is None:
        print("\n".join(notes), file=sys.stderr)
        return 2
    methods = method_table(size["variants"], [a for a in size["anchors"]
                                              if pythons[ANCHORS[a]["module"]]], size["warmup_frames"])
    results = measure(args, size, methods, pythons, notes)
    for n in notes:
        print(f"note: {n}")
    report = {"date": date, "mode": "quick" if args.quick else "full",
              "command": reproduce_command(sys.argv[1:] if argv is None else list(argv)),
              "json": os.path.relpath(json_path, md_path.parent), "machine": machine(pythons, start),
              "settings": settings(args, size),
              "methods": {k: {kk: vv for kk, vv in m.items() if kk != "job"} for k, m in methods.items()},
              **results, "notes": notes}
    report["goals"] = goal_checks(report)
    print(md_section(report))
    write_json(json_path, report)
    write_results_section(md_path, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
