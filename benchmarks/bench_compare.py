"""DIPR against the registration tools users would pick instead, scan odometry, and DIPR ablations.

Usage (the anchors live in their own venv; `make bench` sets it up and runs this):
    .venv-anchors/bin/python benchmarks/bench_compare.py [--quick] [--out DIR] [--methods ...]
    .venv/bin/python benchmarks/bench_compare.py --no-anchors --quick     # DIPR only

Pairs: every ../shared/data/*/pairs.json (skipped when absent) plus simulated LiDAR pairs
(1-12 m baseline, up to 90 deg yaw) and indoor RGB-D fragments (10-70 % overlap). Methods: DIPR
with the training-free `fpfh` matcher and, with a checkpoint, the `learned` one; small_gicp GICP
from identity; KISS-ICP used pairwise; Open3D FPFH + RANSAC without and with point-to-plane ICP.
Each method runs in a fresh subprocess per dataset, so its peak RSS is its own; the time of a pair
is the wall time of the method's call (its preprocessing included, loading excluded).

Odometry: a simulated 10 Hz drive with runs of dropped scans, through DIPR's ScanOdometry and
through KISS-ICP's own register_frame loop: KITTI drift, ATE, per-frame time, the steps across the
gaps. Ablations (DIPR only): local iterations 0-4 with the classifier on and off, classifier on /
off, Refined Nodes dbscan / random / average centre, and learned checkpoints given with
--ablation-weights (shared vs separate encoders, Deeper Sampling on / off).

Writes <out>/<date>.json, a Markdown report (benchmarks/RESULTS.md by default, <out>/RESULTS.md
with --out) and, when matplotlib imports, a time-vs-RR plot.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dipr_ros.tools.reporting import rss_mib, write_json  # noqa: E402  (json / pathlib only)

BASE_METHOD = "dipr_fpfh"
PAIR_METHODS = ("dipr_fpfh", "dipr_learned", "small_gicp", "kiss_icp", "o3d_ransac", "o3d_ransac_icp")
ODOMETRY_METHODS = ("dipr_fpfh", "kiss_icp", "kiss_icp_no_ground")
# kiss_icp_no_ground: KISS-ICP on the scans without the points below this height (sensor frame,
# the simulated sensor is 1.73 m above the ground): the simulated ground is exactly flat and scanned
# by the same beams every sweep, and its rings, which move with the sensor, hold KISS-ICP's
# point-to-point ICP near zero motion; the variant shows how it copes with the gaps otherwise
NO_GROUND_Z = -1.4
# the module each anchor needs (probed in a subprocess: an import may fail on a missing system lib)
ANCHOR_MODULES = {"small_gicp": "small_gicp", "kiss_icp": "kiss_icp", "o3d_ransac": "open3d",
                  "o3d_ransac_icp": "open3d"}
METHOD_LABELS = {
    "dipr_fpfh": "DIPR (fpfh)", "dipr_learned": "DIPR (learned)", "small_gicp": "small_gicp GICP",
    "kiss_icp": "KISS-ICP (pairwise)", "o3d_ransac": "Open3D FPFH+RANSAC",
    "o3d_ransac_icp": "Open3D FPFH+RANSAC+ICP", "kiss_icp_no_ground": "KISS-ICP, ground removed"}
VOXEL = {"lidar": 0.3, "rgbd": 0.025}  # the presets' level-0 voxel: kitti 0.3 m, 3dmatch 2.5 cm
SIM_LIDAR = {"baseline": (1.0, 12.0), "max_yaw_deg": 90.0}
SIM_RGBD = {"overlap": (0.1, 0.7)}
RGBD_RULE = ("3DMatch", "3DLoMatch")
ABLATION_GROUPS = ("iterations", "classifier", "refined_nodes", "learned")


# =============================================================================================
# small helpers (both sides)

def percentile(values, q: float):
    """q-th percentile of the finite values, None when there are none."""
    v = [float(x) for x in values if x is not None and np.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def load_pairs_npz(path: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(id, source, target) of every pair cached by write_pairs_npz, loaded into memory."""
    with np.load(path) as z:
        ids = [str(x) for x in z["ids"]]
        return [(pid, z[f"source_{i}"], z[f"target_{i}"]) for i, pid in enumerate(ids)]


def write_pairs_npz(path: Path, samples) -> Path:
    """Cache the clouds of PairSamples for the worker processes (one .npz per dataset)."""
    arrays = {"ids": np.array([s.id for s in samples])}
    for i, s in enumerate(samples):
        arrays[f"source_{i}"] = np.asarray(s.source, dtype=np.float32)
        arrays[f"target_{i}"] = np.asarray(s.target, dtype=np.float32)
    np.savez(path, **arrays)
    return path


# =============================================================================================
# method adapters: make_<method>(job) -> run(source, target) -> (T_target_source, registered, info)
# (set-up outside the timed call; everything a user pays per pair inside it)

def make_dipr(job: dict):
    """DIPR with the job's preset and overrides (matcher fpfh or learned)."""
    from dipr_ros.core.pipeline import DiprPipeline
    pipe = DiprPipeline(job["preset"], job.get("overrides") or None)

    def run(source, target):
        r = pipe.register(source, target)
        return r.transform, r.success, {"exit_stage": r.exit_stage, "stages_run": r.stages_run}
    return run


def make_small_gicp(job: dict):
    """small_gicp.align, GICP from identity (it downsamples and estimates covariances itself)."""
    import small_gicp
    p, threads = job["params"], job["threads"]

    def run(source, target):
        r = small_gicp.align(np.asarray(target, np.float64), np.asarray(source, np.float64),
                             np.eye(4), registration_type="GICP",
                             downsampling_resolution=p["voxel"],
                             max_correspondence_distance=p["icp_distance"], num_threads=threads,
                             max_iterations=p["gicp_iterations"])
        return (np.array(r.T_target_source), True,
                {"converged": bool(r.converged), "iterations": int(r.iterations)})
    return run


def kiss_config(voxel: float | None, threads: int):
    """KISS-ICP config: its defaults (voxel = max_range / 100) unless `voxel`; no deskewing
    (the simulated sweeps are cast from one pose, and the pairs carry no per-point times)."""
    from kiss_icp.config import load_config
    cfg = load_config(None)
    cfg.data.deskew = False
    cfg.registration.max_num_threads = int(threads)
    if voxel is not None:
        cfg.mapping.voxel_size = float(voxel)
    return cfg


def make_kiss_icp(job: dict):
    """KISS-ICP pairwise: a fresh KissICP per pair, register the target then the source; the
    last pose (the source in the target's frame) is T_target_source."""
    from kiss_icp.kiss_icp import KissICP
    cfg = kiss_config(job["params"]["voxel"], job["threads"])
    no_times = np.zeros(0)

    def run(source, target):
        odo = KissICP(cfg)
        odo.register_frame(np.asarray(target, np.float64), no_times)
        odo.register_frame(np.asarray(source, np.float64), no_times)
        return np.array(odo.last_pose), True, {}
    return run


def make_open3d(job: dict, refine: bool):
    """Open3D's global-registration recipe: voxel downsampling, normals, FPFH, mutual-filtered
    RANSAC on feature matches; with `refine`, point-to-plane ICP from the RANSAC result."""
    import open3d as o3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    reg, geo = o3d.pipelines.registration, o3d.geometry
    p = job["params"]

    def features(points):
        pcd = geo.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
        down = pcd.voxel_down_sample(p["voxel"])
        down.estimate_normals(geo.KDTreeSearchParamHybrid(radius=p["normal_radius"], max_nn=30))
        fpfh = reg.compute_fpfh_feature(down, geo.KDTreeSearchParamHybrid(radius=p["fpfh_radius"],
                                                                          max_nn=100))
        return down, fpfh

    def run(source, target):
        o3d.utility.random.seed(int(job["seed"]))  # per pair: independent of the pair order
        src, src_f = features(source)
        tgt, tgt_f = features(target)
        d = p["ransac_distance"]
        r = reg.registration_ransac_based_on_feature_matching(
            src, tgt, src_f, tgt_f, True, d, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(d)],
            reg.RANSACConvergenceCriteria(p["ransac_iterations"], p["ransac_confidence"]))
        T = np.array(r.transformation)
        info = {"fitness": float(r.fitness), "inlier_rmse": float(r.inlier_rmse)}
        if refine:
            icp = reg.registration_icp(src, tgt, p["icp_distance"], T,
                                       reg.TransformationEstimationPointToPlane(),
                                       reg.ICPConvergenceCriteria(max_iteration=p["icp_iterations"]))
            T = np.array(icp.transformation)
            info["icp_fitness"] = float(icp.fitness)
        return T, True, info
    return run


def make_adapter(job: dict):
    """The run(source, target) callable of job['method']."""
    m = job["method"]
    if m.startswith("dipr"):
        return make_dipr(job)
    if m == "small_gicp":
        return make_small_gicp(job)
    if m == "kiss_icp":
        return make_kiss_icp(job)
    if m in ("o3d_ransac", "o3d_ransac_icp"):
        return make_open3d(job, refine=(m == "o3d_ransac_icp"))
    raise ValueError(f"unknown method {m!r}")


def library_versions(method: str) -> dict:
    """Versions of the libraries a method ran on (read after it ran: already imported)."""
    mods = {"dipr": ["torch"], "small_gicp": ["small_gicp"], "kiss_icp": ["kiss_icp"],
            "o3d": ["open3d"]}
    out = {"numpy": np.__version__}
    for prefix, names in mods.items():
        if method.startswith(prefix):
            for n in names:
                mod = sys.modules.get(n)
                out[n] = str(getattr(mod, "__version__", "?")) if mod else None
    return out


# =============================================================================================
# worker side (one subprocess per job)

def set_threads(job: dict) -> None:
    """Thread count for torch (DIPR); the others take it per call or from OMP_NUM_THREADS."""
    if job["method"].startswith("dipr"):
        import torch
        torch.set_num_threads(int(job["threads"]))


def timed_call(run, source, target) -> dict:
    """One registration: transform, registered flag, wall time, info or the error."""
    t0 = time.perf_counter()
    try:
        T, ok, info = run(source, target)
        err = None
    except Exception as exc:  # noqa: BLE001 - a failing pair is a result, not a crash
        T, ok, info, err = np.eye(4), False, {}, f"{type(exc).__name__}: {exc}"
    dt = time.perf_counter() - t0
    row = {"T": np.asarray(T, dtype=np.float64).tolist(), "registered": bool(ok), "time_s": dt,
           "info": info}
    if err:
        row["error"] = err
    return row


def worker_pairs(job: dict) -> dict:
    """Register every pair of one dataset with one method (first pair once, untimed, as warm-up)."""
    set_threads(job)
    run = make_adapter(job)
    pairs = load_pairs_npz(job["npz"])
    base = rss_mib()
    if pairs and job.get("warmup", True):
        timed_call(run, pairs[0][1], pairs[0][2])
    rows = [dict(id=pid, **timed_call(run, s, t)) for pid, s, t in pairs]
    return {"rows": rows, "baseline_rss_mib": base, "versions": library_versions(job["method"])}


def odometry_stepper(job: dict):
    """step(points) -> (odom_T_sensor, registered, info) of the job's odometry method.

    DIPR: ScanOdometry on the job's preset with its optional config `overrides` and
    `odometry` (ScanOdometry keyword arguments); info holds the exit stage and the keyframe flag."""
    if job["method"] == "dipr_fpfh":
        from dipr_ros.core.errors import DiprError
        from dipr_ros.core.odometry import ScanOdometry
        from dipr_ros.core.pipeline import DiprPipeline
        odo = ScanOdometry(DiprPipeline(job["preset"], job.get("overrides") or None),
                           **job.get("odometry", {}))

        def step(points, stamp=None):
            try:
                u = odo.step(points, stamp=stamp)
            except DiprError as exc:
                return odo.pose.copy(), False, {"exit_stage": "error", "error": str(exc)}
            stage = u.result.exit_stage if u.result is not None else "first_scan"
            return u.pose, u.registered, {"exit_stage": stage, "keyframe": u.keyframe}
        return step
    if job["method"] in ("kiss_icp", "kiss_icp_no_ground"):
        from kiss_icp.kiss_icp import KissICP
        kiss = KissICP(kiss_config(None, job["threads"]))
        no_times = np.zeros(0)
        z_min = NO_GROUND_Z if job["method"] == "kiss_icp_no_ground" else -np.inf

        def step(points, stamp=None):
            points = np.asarray(points, np.float64)
            kiss.register_frame(points[points[:, 2] > z_min], no_times)
            return np.array(kiss.last_pose), True, {}
        return step
    raise ValueError(f"no odometry for method {job['method']!r}")


def worker_odometry(job: dict) -> dict:
    """Run one odometry method over the kept scans of the drive; poses and per-frame times."""
    set_threads(job)
    step = odometry_stepper(job)
    with np.load(job["npz"]) as z:
        scans = [z[f"scan_{i}"] for i in range(int(z["count"]))]
    base = rss_mib()
    poses, times, registered = [], [], []
    for points in scans:
        t0 = time.perf_counter()
        pose, ok, _ = step(points)
        times.append(time.perf_counter() - t0)
        poses.append(np.asarray(pose, np.float64).tolist())
        registered.append(bool(ok))
    return {"poses": poses, "times_s": times, "registered": registered, "baseline_rss_mib": base,
            "versions": library_versions(job["method"])}


def worker_ablation(job: dict) -> dict:
    """Every DIPR variant on every dataset, interleaved per pair (ratios under the same load).

    Variants whose resolved configs are identical run once and are reported under each name."""
    from dipr_ros.core.pipeline import DiprPipeline
    set_threads(job)
    out: dict = {}
    for ds in job["datasets"]:
        groups: dict = {}  # resolved config -> (pipeline, [variant names])
        errors = {}
        for name, v in job["variants"].items():
            if v.get("voxel") is not None and not np.isclose(v["voxel"], ds["voxel"]):
                continue
            try:
                pipe = DiprPipeline(ds["preset"], v.get("overrides") or None)
            except Exception as exc:  # noqa: BLE001 - a bad checkpoint / override is reported
                errors[name] = f"{type(exc).__name__}: {exc}"
                continue
            key = json.dumps(pipe.cfg.to_dict(), sort_keys=True, default=str)
            groups.setdefault(key, (pipe, []))[1].append(name)
        pairs = load_pairs_npz(ds["npz"])
        rows: dict = {n: [] for _, names in groups.values() for n in names}
        if pairs and groups:
            timed_call(make_ablation_run(next(iter(groups.values()))[0]), pairs[0][1], pairs[0][2])
        for pid, s, t in pairs:
            for pipe, names in groups.values():
                row = dict(id=pid, **timed_call(make_ablation_run(pipe), s, t))
                for n in names:
                    rows[n].append(row)
        out[ds["name"]] = {"rows": rows, "errors": errors,
                           "aliases": [names for _, names in groups.values() if len(names) > 1]}
    return {"datasets": out}


def make_ablation_run(pipe):
    """run(source, target) of an existing pipeline (what the ablation rows record)."""
    def run(source, target):
        r = pipe.register(source, target)
        return r.transform, r.success, {"exit_stage": r.exit_stage, "stages_run": r.stages_run}
    return run


def worker_probe(job: dict) -> dict:
    """Which anchor modules import here (an import error is reported, not raised)."""
    out = {}
    for mod in job["modules"]:
        try:
            __import__(mod)
            out[mod] = "ok"
        except Exception as exc:  # noqa: BLE001 - ImportError, OSError (missing .so), ...
            out[mod] = f"{type(exc).__name__}: {exc}"
    return {"modules": out}


WORKERS = {"pairs": worker_pairs, "odometry": worker_odometry, "ablation": worker_ablation,
           "probe": worker_probe}


def worker_main(job_path: str, out_path: str, workers: dict | None = None) -> int:
    """Entry of a worker process: read the job, run it (by its task, from `workers`, default
    this script's WORKERS), write the result with the peak RSS."""
    job = json.loads(Path(job_path).read_text())
    t0 = time.perf_counter()
    out = (workers or WORKERS)[job["task"]](job)
    out["peak_rss_mib"] = rss_mib(peak=True)
    out["wall_s"] = time.perf_counter() - t0
    Path(out_path).write_text(json.dumps(out))
    return 0


# =============================================================================================
# parent side: running jobs

class JobRunner:
    """Runs jobs in fresh subprocesses, one at a time: `script --worker JOB OUT` (this script by
    default) under this interpreter and with the runner's thread count, unless a call names
    another interpreter, thread count or extra environment."""

    def __init__(self, workdir: Path, threads: int, timeout: float, script: Path | None = None):
        self.workdir, self.threads, self.timeout = workdir, threads, timeout
        self.script = Path(script or __file__).resolve()
        self.count = 0

    def __call__(self, job: dict, label: str, python: str | None = None, threads: int | None = None,
                 env: dict | None = None) -> dict:
        """The worker's result dict, or {'error': ...} when it failed or timed out."""
        self.count += 1
        threads = self.threads if threads is None else threads
        job = dict(job, threads=threads)
        job_path = self.workdir / f"job_{self.count:03d}.json"
        out_path = self.workdir / f"out_{self.count:03d}.json"
        job_path.write_text(json.dumps(job))
        env = dict(os.environ, OMP_NUM_THREADS=str(threads),
                   PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in
                                              os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]),
                   **(env or {}))
        cmd = [python or sys.executable, str(self.script), "--worker", str(job_path), str(out_path)]
        t0 = time.perf_counter()
        print(f"  {label} ...", end="", flush=True)
        try:
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=self.timeout)
        except subprocess.TimeoutExpired:
            print(f" timed out after {self.timeout:.0f} s")
            return {"error": f"timed out after {self.timeout:.0f} s"}
        dt = time.perf_counter() - t0
        if proc.returncode != 0 or not out_path.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            print(f" failed (exit {proc.returncode})")
            return {"error": f"worker exit {proc.returncode}: " + " | ".join(tail)}
        print(f" {dt:.1f} s")
        return json.loads(out_path.read_text())


# =============================================================================================
# parent side: data

def anchor_params(kind: str, icp_distance: float) -> dict:
    """Shared preprocessing of the anchors on one kind of data: the preset's voxel; Open3D's
    tutorial radii (normals 2 voxels, FPFH 5, RANSAC inliers 1.5); ICP / GICP correspondence
    distance = DIPR's own ICP setting (config icp.max_correspondence_distance)."""
    v = VOXEL[kind]
    return {"voxel": v, "normal_radius": 2.0 * v, "fpfh_radius": 5.0 * v,
            "ransac_distance": 1.5 * v, "ransac_iterations": 100000, "ransac_confidence": 0.999,
            "icp_distance": icp_distance, "icp_iterations": 30, "gicp_iterations": 50}


def real_samples(data: Path, names: list[str] | None, notes: list[str]) -> dict:
    """{dataset name: [PairSample]} of data/*/pairs.json (optionally only `names`)."""
    from dipr_ros.tools.datasets import read_pairs
    if not data.is_dir():
        notes.append(f"real data skipped: {data} not found")
        return {}
    out = {}
    for path in sorted(data.glob("*/pairs.json")):
        if names and path.parent.name not in names:
            continue
        samples = read_pairs(path)
        if samples:
            out[path.parent.name] = samples
    if not out:
        notes.append(f"real data skipped: no pairs.json under {data}")
    return out


def sim_samples(n_lidar: int, n_rgbd: int, seed: int) -> dict:
    """{'sim_lidar': [...], 'sim_rgbd': [...]}: the simulated sets (deterministic in `seed`)."""
    from dipr_ros.tools.datasets import simulated_pairs
    out = {}
    if n_lidar > 0:
        out["sim_lidar"] = simulated_pairs("lidar", n_lidar, seed, **SIM_LIDAR)
    if n_rgbd > 0:
        out["sim_rgbd"] = simulated_pairs("rgbd", n_rgbd, seed, **SIM_RGBD)
    return out


def describe_datasets(sets: dict, cache: Path) -> list[dict]:
    """One descriptor per dataset (kind, benchmark, preset, voxel, anchor parameters, npz)."""
    from dipr_ros.core.config import load_config
    from dipr_ros.core.evaluation import preset_for_benchmark
    out = []
    for name, samples in sets.items():
        benchmark, kind = samples[0].benchmark, samples[0].kind
        preset = preset_for_benchmark(benchmark)
        icp_d = load_config(preset).icp.max_correspondence_distance
        npz = write_pairs_npz(cache / f"{name}.npz", samples)
        out.append({"name": name, "kind": kind, "benchmark": benchmark, "preset": preset,
                    "voxel": VOXEL[kind], "n": len(samples), "npz": str(npz),
                    "params": anchor_params(kind, icp_d),
                    "simulated": name.startswith("sim_")})
    return out


# =============================================================================================
# parent side: scoring

def score_rows(samples, rows: list[dict]) -> list[dict]:
    """Per pair: the project's metrics (evaluate) of the worker's transform plus its time."""
    from dipr_ros.core.evaluation import evaluate
    out = []
    for s, r in zip(samples, rows):
        rgbd = s.benchmark in RGBD_RULE
        m = evaluate(np.asarray(r["T"]), s.T_target_source, s.benchmark,
                     s.source.astype(np.float64) if rgbd else None,
                     s.target.astype(np.float64) if rgbd else None, registered=r["registered"])
        row = {"id": r["id"], "rre_deg": m["rre_deg"], "rte_m": m["rte_m"], "rmse_m": m["rmse_m"],
               "success": m["success"], "registered": r["registered"], "time_s": r["time_s"],
               "info": r.get("info", {})}
        if s.overlap is not None:
            row["overlap"] = float(s.overlap)
        if r.get("error"):
            row["error"] = r["error"]
        out.append(row)
    return out


def summarize(rows: list[dict]) -> dict:
    """RR, median / p90 RRE, RTE (over all pairs), RMSE, time; RR by overlap when known."""
    if not rows:
        return {"n": 0}
    col = lambda k: [r[k] for r in rows]  # noqa: E731
    out = {"n": len(rows), "rr": float(np.mean(col("success"))),
           "rre_median_deg": percentile(col("rre_deg"), 50), "rre_p90_deg": percentile(col("rre_deg"), 90),
           "rte_median_m": percentile(col("rte_m"), 50), "rte_p90_m": percentile(col("rte_m"), 90),
           "rmse_median_m": percentile(col("rmse_m"), 50),
           "time_median_s": percentile(col("time_s"), 50), "time_p90_s": percentile(col("time_s"), 90),
           "errors": sum(1 for r in rows if r.get("error"))}
    ov = [r for r in rows if r.get("overlap") is not None]
    if ov:
        lo = [r["success"] for r in ov if r["overlap"] < 0.3]
        hi = [r["success"] for r in ov if r["overlap"] >= 0.3]
        out["rr_overlap_below_30"] = float(np.mean(lo)) if lo else None
        out["rr_overlap_30_up"] = float(np.mean(hi)) if hi else None
    stages = [r["info"].get("stages_run") for r in rows if r["info"].get("stages_run") is not None]
    if stages:
        out["mean_stages_run"] = float(np.mean(stages))
    return out


def identity_reference(samples) -> dict:
    """RR of not registering at all (T = identity): how easy the success rule is on a set."""
    rows = [dict(id=s.id, T=np.eye(4).tolist(), registered=True, time_s=0.0) for s in samples]
    return summarize(score_rows(samples, rows))


def add_time_ratios(results: dict) -> None:
    """time_ratio_vs_dipr_fpfh: each method's median time over DIPR (fpfh)'s on the same set."""
    for ds, methods in results.items():
        base = methods.get(BASE_METHOD, {}).get("summary", {}).get("time_median_s")
        for m in methods.values():
            t = m.get("summary", {}).get("time_median_s")
            m.setdefault("summary", {})["time_ratio_vs_dipr_fpfh"] = (t / base) if t and base else None


def pooled_by_kind(results: dict, datasets: list[dict]) -> dict:
    """Per kind (lidar / rgbd) and method: RR and median time over all pairs of that kind."""
    kinds = {d["name"]: d["kind"] for d in datasets}
    pooled: dict = {}
    for ds, methods in results.items():
        for m, r in methods.items():
            pooled.setdefault(kinds[ds], {}).setdefault(m, []).extend(r.get("pairs", []))
    return {k: {m: summarize(rows) for m, rows in ms.items()} for k, ms in pooled.items()}


# =============================================================================================
# parent side: learned checkpoints

def checkpoint_info(path: Path, preset: str | None = None) -> dict:
    """What a checkpoint is (voxel, preset, shared encoder, Deeper Sampling) and the pipeline
    overrides that fit it (network.config.pipeline_overrides); {'error': ...} when unreadable."""
    try:
        from dipr_ros.core.config import load_config
        from dipr_ros.network.checkpoint import read_checkpoint
        from dipr_ros.network.config import NetworkConfig, pipeline_overrides
        net = NetworkConfig.from_dict(read_checkpoint(path)["config"])
        base = preset or ("kitti" if np.isclose(net.backbone.voxel_size, VOXEL["lidar"]) else "3dmatch")
        ov = pipeline_overrides(net, load_config(base))
    except Exception as exc:  # noqa: BLE001 - CheckpointError, ImportError, ConfigError, ...
        return {"path": str(path), "error": f"{type(exc).__name__}: {exc}"}
    ov.update({"matcher.name": "learned", "matcher.weights": str(path)})
    return {"path": str(path), "network": net.name, "voxel": float(net.backbone.voxel_size),
            "shared_encoder": bool(net.encoder.shared_encoder),
            "deeper_sampling": bool(net.backbone.deeper_sampling),
            "local_stages": bool(net.encoder.local_stages), "overrides": ov}


def find_checkpoints(paths: list[str] | None, notes: list[str]) -> list[dict]:
    """Readable checkpoints of --weights, else dipr_ros/weights/*.pt; notes say what was skipped."""
    cands = [Path(p) for p in paths] if paths else sorted((ROOT / "dipr_ros" / "weights").glob("*.pt"))
    if not cands:
        notes.append("dipr_learned skipped: no checkpoint (pass --weights PATH or put one in "
                     "dipr_ros/weights/*.pt)")
    out = []
    for p in cands:
        info = checkpoint_info(p)
        if "error" in info:
            notes.append(f"dipr_learned: checkpoint {p} skipped ({info['error']})")
        else:
            out.append(info)
    return out


# =============================================================================================
# parent side: pair benchmark

def probe_anchors(runner: JobRunner, wanted: list[str], notes: list[str]) -> set:
    """The anchor methods whose module imports in this interpreter."""
    mods = sorted({ANCHOR_MODULES[m] for m in wanted})
    if not mods:
        return set()
    res = runner({"task": "probe", "method": "probe", "modules": mods}, "probe anchor imports")
    status = res.get("modules", {m: res.get("error", "probe failed") for m in mods})
    ok = set()
    for m in wanted:
        if status.get(ANCHOR_MODULES[m]) == "ok":
            ok.add(m)
        else:
            notes.append(f"{m} skipped: {ANCHOR_MODULES[m]} does not import in {sys.executable} "
                         f"({status.get(ANCHOR_MODULES[m])}); `make bench` sets up .venv-anchors")
    return ok


def pair_job(method: str, ds: dict, checkpoints: list[dict], seed: int):
    """The worker job of `method` on dataset `ds`, or a reason string why it cannot run there."""
    job = {"task": "pairs", "method": method, "npz": ds["npz"], "preset": ds["preset"],
           "params": ds["params"], "seed": seed}
    if method == "dipr_learned":
        fit = [c for c in checkpoints if np.isclose(c["voxel"], ds["voxel"])]
        if not fit:
            return f"no checkpoint for voxel {ds['voxel']} m"
        job["overrides"] = checkpoint_info(Path(fit[0]["path"]), ds["preset"])["overrides"]
        job["checkpoint"] = fit[0]["path"]
    return job


def run_pairs(runner: JobRunner, methods: list[str], datasets: list[dict], sets: dict,
              checkpoints: list[dict], seed: int, notes: list[str]) -> dict:
    """{dataset: {method: {'summary', 'pairs', 'peak_rss_mib', ...}}} for every method / set."""
    results: dict = {}
    for ds in datasets:
        results[ds["name"]] = {}
        for m in methods:
            job = pair_job(m, ds, checkpoints, seed)
            if isinstance(job, str):
                notes.append(f"{m} on {ds['name']} skipped: {job}")
                continue
            res = runner(job, f"{m} on {ds['name']} ({ds['n']} pairs)")
            if "error" in res:
                notes.append(f"{m} on {ds['name']} failed: {res['error']}")
                continue
            rows = score_rows(sets[ds["name"]], res["rows"])
            results[ds["name"]][m] = {
                "summary": summarize(rows), "pairs": rows, "peak_rss_mib": res["peak_rss_mib"],
                "baseline_rss_mib": res["baseline_rss_mib"], "versions": res["versions"],
                "worker_wall_s": res["wall_s"], "checkpoint": job.get("checkpoint")}
    add_time_ratios(results)
    return results


# =============================================================================================
# parent side: odometry

def gap_plan(num_scans: int, lengths: list[int]) -> list[list[int]]:
    """Runs of dropped scan indices: gap k of lengths[k] starts at (k + 1) / (G + 1) of the drive."""
    gaps, taken = [], {0}
    for k, n in enumerate(lengths):
        start = max(1, int(round((k + 1) * num_scans / (len(lengths) + 1))))
        run = [i for i in range(start, start + int(n)) if i < num_scans - 1 and i not in taken]
        if run:
            gaps.append(run)
            taken.update(run)
    return gaps


def make_drive(num_scans: int, gap_lengths: list[int], seed: int, cache: Path) -> dict:
    """The simulated drive minus the gaps: kept indices, GT poses, stamps, cached scans."""
    from dipr_ros.sim import lidar_drive
    drive = lidar_drive(seed, num_scans, speed_mps=10.0, rate_hz=10.0)
    gaps = gap_plan(num_scans, gap_lengths)
    dropped = {i for g in gaps for i in g}
    kept = [i for i in range(num_scans) if i not in dropped]
    npz = cache / "drive.npz"
    np.savez(npz, count=len(kept), **{f"scan_{j}": drive["scans"][i] for j, i in enumerate(kept)})
    return {"npz": str(npz), "kept": kept, "gaps": gaps, "poses": np.asarray(drive["poses"]),
            "stamps": [drive["stamps"][i] for i in kept], "num_scans": num_scans, "seed": seed,
            "meta": {k: v for k, v in drive["meta"].items() if isinstance(v, (int, float, str))}}


def drift_lengths(path_m: float) -> tuple[list[float], str]:
    """KITTI's 100-800 m segments that fit in the path, else 1/4 and 1/2 of it (short drives)."""
    from dipr_ros.io.trajectory import KITTI_SEGMENT_LENGTHS
    fit = [L for L in KITTI_SEGMENT_LENGTHS if L < path_m]
    if fit:
        return fit, "KITTI segments " + ", ".join(f"{L:.0f}" for L in fit) + " m"
    short = [round(path_m / 4, 1), round(path_m / 2, 1)]
    return short, f"short drive ({path_m:.0f} m): segments of {short[0]} and {short[1]} m"


def gap_steps(est: np.ndarray, gt: np.ndarray, kept: list[int], gaps: list[list[int]],
              registered: list[bool]) -> list[dict]:
    """Per gap: the step from the last scan before it to the first after it (KITTI rule), and
    the worst step error over the next 3 steps."""
    from dipr_ros.core.evaluation import evaluate
    from dipr_ros.core.geometry import inverse_transform
    out = []
    for g in gaps:
        j = kept.index(g[-1] + 1)  # first kept scan after the gap

        def step(a):
            rel_e = inverse_transform(est[a - 1]) @ est[a]
            rel_g = inverse_transform(gt[a - 1]) @ gt[a]
            return evaluate(rel_e, rel_g, "KITTI"), float(np.linalg.norm(rel_g[:3, 3]))
        m, jump = step(j)
        after = [step(a)[0] for a in range(j + 1, min(j + 4, len(kept)))]
        out.append({"dropped": len(g), "first_dropped": g[0], "gt_step_m": jump,
                    "rte_m": m["rte_m"], "rre_deg": m["rre_deg"], "ok": m["success"],
                    "registered": bool(registered[j]),
                    "next3_max_rte_m": max((a["rte_m"] for a in after), default=None)})
    return out


def odometry_metrics(res: dict, drive: dict) -> dict:
    """Drift, ATE, RPE, frame times and the gap steps of one method's trajectory."""
    from dipr_ros.io.trajectory import ate, kitti_drift, path_distances, relative_to_first, rpe
    est = np.asarray(res["poses"], dtype=np.float64)
    gt = relative_to_first(drive["poses"][drive["kept"]])
    path = float(path_distances(gt)[-1]) if len(gt) else 0.0
    lengths, note = drift_lengths(path)
    drift = kitti_drift(est, gt, lengths, step=10 if path >= 100 else 1)
    times = res["times_s"][1:]  # the first scan only initialises
    gaps = gap_steps(est, gt, drive["kept"], drive["gaps"], res["registered"])
    return {"frames": len(est), "path_m": path, "drift_segments": note,
            "translation_drift_pct": drift["translation_pct"],
            "rotation_drift_deg_per_100m": drift["rotation_deg_per_100m"],
            "drift": drift, "ate_m": ate(est, gt, "se3"), "rpe": rpe(est, gt, 1),
            "end_error_m": float(np.linalg.norm(est[-1, :3, 3] - gt[-1, :3, 3])),
            "frame_time_median_s": percentile(times, 50), "frame_time_p90_s": percentile(times, 90),
            "registered_frames": int(sum(res["registered"])), "gaps": gaps,
            "gap_steps_ok": int(sum(g["ok"] for g in gaps)),
            "peak_rss_mib": res["peak_rss_mib"], "baseline_rss_mib": res["baseline_rss_mib"],
            "versions": res["versions"]}


def run_odometry(runner: JobRunner, methods: list[str], drive: dict, notes: list[str]) -> dict:
    """{method: metrics} of the drive for each odometry method that is available."""
    out = {}
    for m in methods:
        job = {"task": "odometry", "method": m, "npz": drive["npz"], "preset": "kitti"}
        res = runner(job, f"odometry {m} ({len(drive['kept'])} scans)")
        if "error" in res:
            notes.append(f"odometry {m} failed: {res['error']}")
            continue
        out[m] = odometry_metrics(res, drive)
    return out


# =============================================================================================
# parent side: ablations

def ablation_groups(spec: str) -> list[str]:
    """--ablations value -> the groups to run ('all', 'none' or a comma list)."""
    if spec == "all":
        return list(ABLATION_GROUPS)
    if spec == "none":
        return []
    groups = [g.strip() for g in spec.split(",") if g.strip()]
    bad = [g for g in groups if g not in ABLATION_GROUPS]
    if bad:
        raise SystemExit(f"--ablations: unknown group(s) {bad}; choose from {list(ABLATION_GROUPS)}")
    return groups


def ablation_variants(ablation_weights: dict[str, dict], groups=ABLATION_GROUPS) -> dict:
    """name -> {'group', 'label', 'overrides', 'voxel'}: the DIPR ablations of the paper (the
    'default' reference and the variants of `groups`)."""
    v: dict = {"default": {"group": "reference", "label": "preset defaults (= dipr_fpfh)",
                           "overrides": {}}}
    v["iter0"] = {"group": "iterations", "label": "0 local iterations",
                  "overrides": {"pipeline.max_local_iterations": 0}}
    for cls in (False, True):
        for k in range(1, 5):
            v[f"iter{k}_cls_{'on' if cls else 'off'}"] = {
                "group": "iterations", "label": f"{k} local iteration{'s' if k > 1 else ''}, "
                                               f"classifier {'on' if cls else 'off'}",
                "overrides": {"pipeline.max_local_iterations": k, "classifier.enabled": cls}}
    v["classifier_off"] = {"group": "classifier", "label": "classifier off (preset iterations)",
                           "overrides": {"classifier.enabled": False}}
    for m, label in (("dbscan", "DBSCAN (paper)"), ("random", "random fine points"),
                     ("average", "average centre")):
        v[f"nodes_{m}"] = {"group": "refined_nodes", "label": f"Refined Nodes: {label}, classifier off",
                           "overrides": {"refined_nodes.method": m, "classifier.enabled": False}}
    for name, info in ablation_weights.items():
        v[f"learned_{name}"] = {
            "group": "learned", "label": f"learned '{name}' (shared encoder {info['shared_encoder']}, "
                                         f"Deeper Sampling {info['deeper_sampling']})",
            "overrides": info["overrides"], "voxel": info["voxel"], "checkpoint": info["path"]}
    return {k: x for k, x in v.items() if x["group"] == "reference" or x["group"] in groups}


def parse_ablation_weights(items: list[str], notes: list[str]) -> dict:
    """--ablation-weights name=PATH items -> {name: checkpoint info}; unreadable ones noted."""
    out = {}
    for item in items:
        if "=" not in item:
            notes.append(f"--ablation-weights {item!r} ignored: expected name=PATH")
            continue
        name, path = item.split("=", 1)
        info = checkpoint_info(Path(path))
        if "error" in info:
            notes.append(f"ablation '{name}' skipped: {info['error']}")
        else:
            out[name.strip()] = info
    if not out:
        notes.append("learned ablations (shared vs separate encoders, Deeper Sampling on / off) "
                     "skipped: they need checkpoints, e.g. --ablation-weights shared=a.pt "
                     "separate=b.pt no_deeper_sampling=c.pt")
    return out


def run_ablations(runner: JobRunner, variants: dict, datasets: list[dict], sets: dict,
                  notes: list[str]) -> dict:
    """{dataset: {variant: summary}} plus the time ratio to the 'default' variant."""
    job = {"task": "ablation", "method": "dipr_ablation", "variants": variants,
           "datasets": [{k: d[k] for k in ("name", "npz", "preset", "voxel")} for d in datasets]}
    res = runner(job, f"ablations ({len(variants)} variants, {sum(d['n'] for d in datasets)} pairs)")
    if "error" in res:
        notes.append(f"ablations failed: {res['error']}")
        return {}
    out = {}
    for ds, r in res["datasets"].items():
        for name, err in r["errors"].items():
            notes.append(f"ablation {name} on {ds} failed to set up: {err}")
        table = {name: summarize(score_rows(sets[ds], rows)) for name, rows in r["rows"].items()}
        for name, v in variants.items():
            if name not in table and name not in r["errors"]:
                notes.append(f"ablation {name} not run on {ds}: its checkpoint is for voxel "
                             f"{v.get('voxel')} m")
        base = table.get("default", {}).get("time_median_s")
        for s in table.values():
            t = s.get("time_median_s")
            s["time_ratio_vs_default"] = (t / base) if t and base else None
        out[ds] = {"variants": table, "same_config_as": r["aliases"]}
    return out


# =============================================================================================
# report: Markdown and plot

def fmt(v, spec: str = ".2f", none: str = "-") -> str:
    """Number formatting for tables; '-' for missing."""
    return none if v is None else format(v, spec)


def pct(v) -> str:
    """A fraction as a whole percentage; '-' for missing."""
    return "-" if v is None else f"{100 * v:.0f} %"


def md_pair_row(label: str, s: dict, rgbd: bool, tail: str) -> str:
    """One row of a dataset table: RR, RRE / RTE (RMSE) medians and p90, then `tail` cells."""
    rmse = f" {fmt(s['rmse_median_m'], '.3f')} |" if rgbd else ""
    return (f"| {label} | {pct(s['rr'])} | {fmt(s['rre_median_deg'])} / {fmt(s['rre_p90_deg'])} | "
            f"{fmt(s['rte_median_m'], '.3f')} / {fmt(s['rte_p90_m'], '.3f')} |{rmse} {tail} |")


def md_pairs(results: dict, datasets: list[dict], identity: dict) -> list[str]:
    """One table per dataset: RR, errors, time, time ratio, peak RSS per method."""
    lines = []
    for ds in datasets:
        methods = results.get(ds["name"], {})
        rgbd = ds["benchmark"] in RGBD_RULE
        rule = "RMSE < 0.2 m" if rgbd else "RRE < 5 deg and RTE < 2 m"
        lines += [f"### {ds['name']} ({ds['kind']}, {ds['benchmark']} rule: {rule}; {ds['n']} pairs)",
                  "", "| method | RR | RRE med / p90 deg | RTE med / p90 m |"
                  + (" RMSE med m |" if rgbd else "")
                  + " time med / p90 s | x DIPR (fpfh) | peak RSS MiB (over base) |",
                  "|---|---|---|---|" + ("---|" if rgbd else "") + "---|---|---|"]
        for m, r in methods.items():
            s = r["summary"]
            tail = (f"{fmt(s['time_median_s'], '.3f')} / {fmt(s['time_p90_s'], '.3f')} | "
                    f"{fmt(s['time_ratio_vs_dipr_fpfh'])} | {r['peak_rss_mib']:.0f} "
                    f"({r['peak_rss_mib'] - r['baseline_rss_mib']:+.0f})")
            lines.append(md_pair_row(METHOD_LABELS.get(m, m), s, rgbd, tail))
        if identity.get(ds["name"]):
            lines.append(md_pair_row("identity (no registration, reference)", identity[ds["name"]],
                                     rgbd, "- | - | -"))
        split = [(m, r["summary"]) for m, r in methods.items() if "rr_overlap_below_30" in r["summary"]]
        if split:
            lines += ["", "RR by overlap (< 30 % / >= 30 %): " + "; ".join(
                f"{METHOD_LABELS.get(m, m)} {pct(s['rr_overlap_below_30'])} / {pct(s['rr_overlap_30_up'])}"
                for m, s in split)]
        lines.append("")
    return lines


def md_pooled(pooled: dict) -> list[str]:
    """RR and median time per method pooled over all sets of a kind."""
    lines = ["| kind | method | pairs | RR | time med s |", "|---|---|---|---|---|"]
    for kind, ms in pooled.items():
        for m, s in ms.items():
            lines.append(f"| {kind} | {METHOD_LABELS.get(m, m)} | {s['n']} | {100 * s['rr']:.0f} % | "
                         f"{fmt(s['time_median_s'], '.3f')} |")
    return lines + [""]


def md_odometry(odo: dict, drive: dict | None) -> list[str]:
    """Drift / ATE / time table and the per-gap steps."""
    if not odo or drive is None:
        return ["(no odometry results)", ""]
    first = next(iter(odo.values()))
    lines = [f"{drive['num_scans']} simulated HDL-64 scans at 10 Hz, 10 m/s (seed {drive['seed']}); "
             f"dropped runs: " + ", ".join(f"{len(g)} scans from #{g[0]}" for g in drive["gaps"])
             + f"; {len(drive['kept'])} scans used, {first['path_m']:.0f} m. Drift: "
             f"{first['drift_segments']}.", "",
             "| method | t drift % | r drift deg/100 m | ATE RMSE m | end error m | RPE t med m | "
             "frame time med / p90 s | gap steps ok | peak RSS MiB |",
             "|---|---|---|---|---|---|---|---|---|"]
    for m, r in odo.items():
        lines.append(f"| {METHOD_LABELS.get(m, m).replace(' (pairwise)', '')} | "
                     f"{fmt(r['translation_drift_pct'])} | {fmt(r['rotation_drift_deg_per_100m'])} | "
                     f"{fmt(r['ate_m']['rmse'], '.3f')} | {fmt(r['end_error_m'], '.2f')} | "
                     f"{fmt(r['rpe']['translation_m']['median'], '.3f')} | "
                     f"{fmt(r['frame_time_median_s'], '.3f')} / {fmt(r['frame_time_p90_s'], '.3f')} | "
                     f"{r['gap_steps_ok']}/{len(r['gaps'])} | {r['peak_rss_mib']:.0f} |")
    lines += ["", "Steps across the gaps (last scan before -> first after; KITTI rule on the step):", "",
              "| method | gap | GT step m | RTE m | RRE deg | ok | worst RTE next 3 steps m |",
              "|---|---|---|---|---|---|---|"]
    for m, r in odo.items():
        for g in r["gaps"]:
            lines.append(f"| {METHOD_LABELS.get(m, m).replace(' (pairwise)', '')} | {g['dropped']} "
                         f"dropped from #{g['first_dropped']} | {g['gt_step_m']:.2f} | "
                         f"{g['rte_m']:.3f} | {g['rre_deg']:.2f} | {'yes' if g['ok'] else 'NO'} | "
                         f"{fmt(g['next3_max_rte_m'], '.3f')} |")
    return lines + [""]


def md_ablations(abl: dict, variants: dict) -> list[str]:
    """One table per ablation group: variants x datasets (RR, median time, x default, stages)."""
    if not abl:
        return ["(no ablation results)", ""]
    names = list(abl)
    lines = []
    titles = {"reference": "Reference", "iterations": "Local iterations",
              "classifier": "SC Classifier", "refined_nodes": "Refined Nodes",
              "learned": "Learned checkpoints"}
    for group, title in titles.items():
        rows = [n for n, v in variants.items() if v["group"] == group]
        if not rows:
            continue
        lines += [f"#### {title}", "", "| variant | " + " | ".join(names) + " |",
                  "|---|" + "---|" * len(names)]
        for n in rows:
            cells = []
            for ds in names:
                s = abl[ds]["variants"].get(n)
                cells.append("n/a" if not s or not s.get("n") else
                             f"{100 * s['rr']:.0f} % / {fmt(s['time_median_s'], '.3f')} s "
                             f"(x{fmt(s['time_ratio_vs_default'])}, "
                             f"{fmt(s.get('mean_stages_run'), '.1f')} st)")
            lines.append(f"| {variants[n]['label']} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


# sections of RESULTS.md that other scripts write (bench_realtime.py); kept when this one rewrites it
FOREIGN_SECTIONS = ("## Real-time front-end",)


def markdown_section(text: str, heading: str) -> str | None:
    """The section of `text` from the line `heading` to the next '## ' heading, or None."""
    lines = text.splitlines()
    if heading not in lines:
        return None
    start = lines.index(heading)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "\n".join(lines[start:end]).rstrip() + "\n"


def replace_section(text: str, heading: str, section: str) -> str:
    """`text` with its `heading` section replaced by `section` (appended when it has none)."""
    old = markdown_section(text, heading)
    if old is None:
        return text.rstrip() + "\n\n" + section.rstrip() + "\n"
    return text.replace(old, section.rstrip() + "\n", 1)


def foreign_sections(path: Path) -> list[str]:
    """The FOREIGN_SECTIONS present in the current file at `path`, as Markdown lines."""
    text = path.read_text() if path.is_file() else ""
    kept = [markdown_section(text, h) for h in FOREIGN_SECTIONS]
    return [line for sec in kept if sec for line in sec.splitlines() + [""]]


def write_markdown(path: Path, report: dict, plot: Path | None) -> Path:
    """The generated RESULTS.md (the sections other scripts wrote into it are kept)."""
    m, d = report["machine"], report["datasets"]
    L = ["# Registration benchmark: DIPR and the alternatives", "",
         f"Generated by `benchmarks/bench_compare.py` on {report['date']} ({report['mode']}); "
         f"every number below comes from that run ({report['json']}), except in the sections that "
         "name another script. Do not edit by hand.", "",
         f"Machine: {m['cpu_count']} CPU cores, {m['platform']}, Python {m['python']}; "
         f"{m['threads']} threads per method; load average {m['loadavg_start'][0]:.1f} at the start, "
         f"{m['loadavg_end'][0]:.1f} at the end (the machine may be shared).", "",
         "## How it was measured", "",
         "- Time: wall time of one method call per pair, the method's own preprocessing "
         "(downsampling, normals, features) included, loading and set-up excluded; median and p90 "
         "over the pairs; the first pair of each set is run once untimed before (warm-up).",
         "- Peak RSS: every method runs in a fresh subprocess per dataset; `peak` is that process's "
         "VmHWM (interpreter, libraries and the loaded dataset included), `over base` is the "
         "peak minus the RSS after imports and loading, i.e. what registering added.",
         "- Success: the project's rules (`dipr_ros.core.evaluation.evaluate`): LiDAR / KITTI "
         "RRE < 5 deg and RTE < 2 m, 3DMatch RMSE < 0.2 m over the GT overlap. DIPR counts a pair "
         "it declines (success=False, identity) as failed; the anchors always return a transform. "
         "RRE / RTE medians and p90 are over all pairs, failures included.",
         "- Preprocessing: the same voxel for every method that takes one (LiDAR 0.3 m, RGB-D "
         "2.5 cm; DIPR uses its kitti / 3dmatch preset with that level-0 voxel). Open3D: normals "
         "2 voxels, FPFH 5 voxels, RANSAC inlier distance 1.5 voxels, 100k iterations / 0.999, "
         "mutual filter; ICP / GICP correspondence distance = DIPR's icp.max_correspondence_distance "
         "(1.0 m / 0.1 m); GICP from identity, 50 iterations; KISS-ICP pairwise: fresh instance, "
         "target then source, its adaptive threshold, no deskewing.",
         f"- Simulated sets: LiDAR pairs baseline {SIM_LIDAR['baseline'][0]:.0f}-"
         f"{SIM_LIDAR['baseline'][1]:.0f} m, yaw up to {SIM_LIDAR['max_yaw_deg']:.0f} deg; RGB-D "
         f"fragments {100 * SIM_RGBD['overlap'][0]:.0f}-{100 * SIM_RGBD['overlap'][1]:.0f} % overlap; "
         f"seed {report['seed']}.", ""]
    if report["notes"]:
        L += ["## Skipped / notes", ""] + [f"- {n}" for n in report["notes"]] + [""]
    L += ["## Pair registration", ""] + md_pairs(report["pairs"], d, report["identity"])
    if report["pooled"]:
        L += ["### All sets of a kind, pooled", ""] + md_pooled(report["pooled"])
    if plot is not None:
        L += [f"![median time per pair vs RR]({os.path.relpath(plot, path.parent)})", ""]
    L += ["## Odometry (simulated drive with dropped scans)", "",
          "DIPR: `ScanOdometry` (scan to keyframe, keyframe every 1 m / 10 deg, no motion model; a "
          "failed scan keeps the last pose). KISS-ICP: its own `register_frame` loop (constant-velocity "
          "prediction per frame, adaptive threshold, local map; its default config, voxel = "
          "max_range / 100, no deskewing). KISS-ICP, ground removed: the same on the points above "
          f"z = {NO_GROUND_Z} m (sensor frame): the simulated ground is exactly flat and hit by the "
          "same beams every sweep, and its rings, which move with the sensor, hold KISS-ICP's "
          "point-to-point ICP near zero motion; real ground is not that regular. Drift as in the "
          "KITTI devkit (translation error / segment length, rotation error / segment length).", ""]
    L += md_odometry(report["odometry"], report.get("drive"))
    L += ["## Ablations (DIPR only, same pairs)", "",
          "Cells: RR / median time (x the preset defaults, mean stages run). Local iterations and "
          "Refined Nodes are also run with the classifier off so that every local stage really runs; "
          "variants with identical resolved configs ran once and are reported under each name.", ""]
    L += md_ablations(report["ablations"], report["ablation_variants"])
    L += foreign_sections(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")
    print(f"wrote {path}")
    return path


def plot_time_vs_rr(path: Path, results: dict, notes: list[str]) -> Path | None:
    """Median time per pair (log) against RR, a point per method and dataset."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        notes.append("plot skipped: matplotlib does not import")
        return None
    markers = "osD^vP*X"
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    methods = list(dict.fromkeys(m for ms in results.values() for m in ms))
    colours = {m: f"C{i}" for i, m in enumerate(methods)}
    for k, (ds, ms) in enumerate(results.items()):
        for m, r in ms.items():
            s = r["summary"]
            if s.get("time_median_s"):
                ax.scatter(s["time_median_s"], 100 * s["rr"], color=colours[m],
                           marker=markers[k % len(markers)], s=55, edgecolor="k", linewidth=0.4)
    for m in methods:
        ax.scatter([], [], color=colours[m], marker="o", label=METHOD_LABELS.get(m, m))
    for k, ds in enumerate(results):
        ax.scatter([], [], color="grey", marker=markers[k % len(markers)], label=ds)
    ax.set_xscale("log")
    ax.set_xlabel("median time per pair (s, log)")
    ax.set_ylabel("registration recall (%)")
    ax.set_ylim(-5, 105)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")
    return path


# =============================================================================================
# main

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (4 LiDAR, 2 RGB-D pairs, 30 scans)")
    p.add_argument("--sim-lidar", type=int, help="simulated LiDAR pairs (default 40, quick 4)")
    p.add_argument("--sim-rgbd", type=int, help="simulated RGB-D pairs (default 24, quick 2)")
    p.add_argument("--odometry-scans", type=int,
                   help="drive length in scans (default 320, quick 30; 0: no odometry)")
    p.add_argument("--gaps", help="lengths of the runs of dropped scans, e.g. 3,4,5 (default; quick 3)")
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data", help="real pair sets")
    p.add_argument("--real-datasets", nargs="*", help="only these real sets (folder names)")
    p.add_argument("--methods", nargs="*", help=f"only these methods, of {list(PAIR_METHODS)}")
    p.add_argument("--no-anchors", action="store_true", help="DIPR only (skip the other tools)")
    p.add_argument("--ablations", default="all",
                   help="ablation groups: all, none, or a comma list of " + ", ".join(ABLATION_GROUPS))
    p.add_argument("--weights", action="extend", nargs="+", help="learned checkpoint (repeatable; default "
                   "dipr_ros/weights/*.pt); applied to the sets whose voxel it was trained for")
    p.add_argument("--ablation-weights", action="extend", nargs="+", default=[], metavar="NAME=PATH",
                   help="learned checkpoint of an ablation (shared / separate encoders, Deeper "
                   "Sampling on / off), repeatable")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sets and the drive")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="threads per method")
    add_run_args(p, "the JSON, RESULTS.md and the plot")
    return p


def add_run_args(p: argparse.ArgumentParser, outputs: str) -> None:
    """--out (a folder for `outputs`), --job-timeout and the hidden --worker of a benchmark that
    runs its jobs in subprocesses (JobRunner)."""
    p.add_argument("--out", type=Path, help=f"folder for {outputs} (default: benchmarks/results/, "
                   "RESULTS.md in benchmarks/)")
    p.add_argument("--job-timeout", type=float, default=3600.0, help="seconds per subprocess")
    p.add_argument("--worker", nargs=2, metavar=("JOB", "OUT"), help=argparse.SUPPRESS)


def resolve_sizes(args) -> None:
    """Fill the size flags left unset from --quick or the full defaults."""
    q = args.quick
    args.sim_lidar = args.sim_lidar if args.sim_lidar is not None else (4 if q else 40)
    args.sim_rgbd = args.sim_rgbd if args.sim_rgbd is not None else (2 if q else 24)
    args.odometry_scans = args.odometry_scans if args.odometry_scans is not None else (30 if q else 320)
    args.gaps = [int(x) for x in (args.gaps or ("3" if q else "3,4,5")).split(",") if x.strip()]


def select_methods(args, notes: list[str]) -> list[str]:
    """Methods to run after --methods and --no-anchors."""
    unknown = [m for m in (args.methods or []) if m not in PAIR_METHODS]
    if unknown:
        raise SystemExit(f"unknown method(s) {unknown}; choose from {list(PAIR_METHODS)}")
    methods = list(args.methods or PAIR_METHODS)
    if args.no_anchors:
        skipped = [m for m in methods if m in ANCHOR_MODULES]
        if skipped:
            notes.append(f"anchors skipped (--no-anchors): {', '.join(skipped)}")
        methods = [m for m in methods if m not in ANCHOR_MODULES]
    return methods


def output_paths(args, date: str) -> tuple[Path, Path, Path]:
    """(json, markdown, png) paths."""
    if args.out:
        return args.out / f"{date}.json", args.out / "RESULTS.md", args.out / f"{date}_time_vs_rr.png"
    res = ROOT / "benchmarks" / "results"
    return res / f"{date}.json", ROOT / "benchmarks" / "RESULTS.md", res / f"{date}_time_vs_rr.png"


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.worker:
        return worker_main(*args.worker)
    resolve_sizes(args)
    notes: list[str] = []
    date = str(datetime.date.today())
    json_path, md_path, png_path = output_paths(args, date)
    load0 = os.getloadavg()
    methods = select_methods(args, notes)
    with tempfile.TemporaryDirectory(prefix="bench_compare_") as tmp:
        work = Path(tmp)
        runner = JobRunner(work, args.threads, args.job_timeout)
        anchors = [m for m in methods if m in ANCHOR_MODULES]
        ok = probe_anchors(runner, anchors, notes)
        methods = [m for m in methods if m not in ANCHOR_MODULES or m in ok]
        checkpoints = find_checkpoints(args.weights, notes) if "dipr_learned" in methods else []
        if not checkpoints and "dipr_learned" in methods:
            methods.remove("dipr_learned")
        print("data: real sets and simulated pairs")
        sets = real_samples(args.data, args.real_datasets, notes)
        sets.update(sim_samples(args.sim_lidar, args.sim_rgbd, args.seed))
        datasets = describe_datasets(sets, work)
        print(f"pairs: {len(methods)} methods x {len(datasets)} sets")
        pairs = run_pairs(runner, methods, datasets, sets, checkpoints, args.seed, notes)
        identity = {d["name"]: identity_reference(sets[d["name"]]) for d in datasets}
        odometry, drive = {}, None
        odo_methods = [m for m in ODOMETRY_METHODS if m in methods
                       or (m == "kiss_icp_no_ground" and "kiss_icp" in methods)]
        if args.odometry_scans > 0 and odo_methods:
            print(f"odometry: simulating {args.odometry_scans} scans")
            drive = make_drive(args.odometry_scans, args.gaps, args.seed, work)
            odometry = run_odometry(runner, odo_methods, drive, notes)
        variants, ablations = {}, {}
        groups = ablation_groups(args.ablations)
        if groups and datasets:
            weights = parse_ablation_weights(args.ablation_weights, notes) if "learned" in groups else {}
            variants = ablation_variants(weights, groups)
            ablations = run_ablations(runner, variants, datasets, sets, notes)
    for n in notes:
        print(f"note: {n}")
    png = plot_time_vs_rr(png_path, pairs, notes) if any(pairs.values()) else None
    report = {
        "date": date, "mode": "quick" if args.quick else "full", "seed": args.seed,
        "json": os.path.relpath(json_path, md_path.parent),
        "argv": sys.argv[1:] if argv is None else list(argv),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "executable": sys.executable,
                    "threads": args.threads, "loadavg_start": load0, "loadavg_end": os.getloadavg()},
        "methods": methods, "notes": notes,
        "measurement": {"time": "wall time of one call per pair (preprocessing included, loading "
                                "excluded), first pair warmed up untimed",
                        "peak_rss": "VmHWM of a fresh subprocess per method and dataset; "
                                    "baseline_rss = RSS after imports and loading"},
        "datasets": [{k: v for k, v in d.items() if k != "npz"} for d in datasets],
        "pairs": pairs, "identity": identity, "pooled": pooled_by_kind(pairs, datasets),
        "odometry": odometry,
        "drive": None if drive is None else {k: drive[k] for k in ("num_scans", "seed", "gaps",
                                                                  "kept", "meta")},
        "ablation_variants": variants, "ablations": ablations,
        "plot": None if png is None else str(png)}
    write_json(json_path, report)
    write_markdown(md_path, report, png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
