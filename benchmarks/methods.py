"""The registration methods the benchmarks measure, as callables a worker process times.

Pair methods: make_adapter(job) -> run(source, target) -> (T_target_source, registered, info),
for DIPR, small_gicp GICP, KISS-ICP used pairwise and Open3D FPFH + RANSAC (+ ICP). Odometry
methods: odometry_stepper(job) -> step(points, stamp) -> (odom_T_sensor, registered, info), for
DIPR's ScanOdometry, KISS-ICP's own loop and small_gicp frame to frame. Set-up happens when the
callable is made; everything a user pays per pair or scan happens in the call.

Of the libraries, only numpy is imported with this module: a method's own (torch, small_gicp,
kiss_icp, open3d) load when the method is made, so that a worker's RSS is that method's.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

VOXEL = {"lidar": 0.3, "rgbd": 0.025}  # the presets' level-0 voxel: kitti 0.3 m, 3dmatch 2.5 cm
# kiss_icp_no_ground: KISS-ICP on the scans without the points below this height (sensor frame,
# the simulated sensor is 1.73 m above the ground): the simulated ground is exactly flat and scanned
# by the same beams every sweep, and its rings, which move with the sensor, hold KISS-ICP's
# point-to-point ICP near zero motion; the variant shows how it copes with the gaps otherwise
NO_GROUND_Z = -1.4


def anchor_params(kind: str, icp_distance: float) -> dict:
    """Shared preprocessing of the anchors on one kind of data: the preset's voxel; Open3D's
    tutorial radii (normals 2 voxels, FPFH 5, RANSAC inliers 1.5); ICP / GICP correspondence
    distance = DIPR's own ICP setting (config icp.max_correspondence_distance)."""
    v = VOXEL[kind]
    return {
        "voxel": v,
        "normal_radius": 2.0 * v,
        "fpfh_radius": 5.0 * v,
        "ransac_distance": 1.5 * v,
        "ransac_iterations": 100000,
        "ransac_confidence": 0.999,
        "icp_distance": icp_distance,
        "icp_iterations": 30,
        "gicp_iterations": 50,
    }


# =============================================================================================
# pair methods


def pipeline_run(pipe):
    """run(source, target) of a DiprPipeline: its transform, success, exit stage and stages run."""

    def run(source, target):
        r = pipe.register(source, target)
        info = {"exit_stage": r.exit_stage, "stages_run": r.stages_run, "failure_reason": r.failure_reason}
        if r.acceptance is not None:
            a = r.acceptance
            info.update(
                sc_fraction=a.sc_fraction, sc_ratio=a.sc_ratio, overlap=a.overlap, residual=a.residual
            )
        return r.transform, r.success, info

    return run


def make_dipr(job: dict):
    """DIPR with the job's preset and overrides (matcher fpfh or learned)."""
    from dipr_ros.core.pipeline import DiprPipeline

    return pipeline_run(DiprPipeline(job["preset"], job.get("overrides") or None))


def make_small_gicp(job: dict):
    """small_gicp.align, GICP from identity (it downsamples and estimates covariances itself)."""
    import small_gicp

    p, threads = job["params"], job["threads"]

    def run(source, target):
        r = small_gicp.align(
            np.asarray(target, np.float64),
            np.asarray(source, np.float64),
            np.eye(4),
            registration_type="GICP",
            downsampling_resolution=p["voxel"],
            max_correspondence_distance=p["icp_distance"],
            num_threads=threads,
            max_iterations=p["gicp_iterations"],
        )
        return (
            np.array(r.T_target_source),
            True,
            {"converged": bool(r.converged), "iterations": int(r.iterations)},
        )

    return run


def kiss_config(voxel: float | None, threads: int, max_range: float | None = None):
    """KISS-ICP config: its defaults (max_range 100 m, voxel = max_range / 100) unless `voxel` /
    `max_range`; no deskewing (the simulated sweeps are cast from one pose, and the pairs carry
    no per-point times)."""
    from kiss_icp.config import load_config

    cfg = load_config(None)
    cfg.data.deskew = False
    if max_range is not None:  # as a config file would set it: the voxel follows (max_range / 100)
        cfg.data.max_range = float(max_range)
        cfg.mapping.voxel_size = float(max_range) / 100.0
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
        fpfh = reg.compute_fpfh_feature(
            down, geo.KDTreeSearchParamHybrid(radius=p["fpfh_radius"], max_nn=100)
        )
        return down, fpfh

    def run(source, target):
        o3d.utility.random.seed(int(job["seed"]))  # per pair: independent of the pair order
        src, src_f = features(source)
        tgt, tgt_f = features(target)
        d = p["ransac_distance"]
        r = reg.registration_ransac_based_on_feature_matching(
            src,
            tgt,
            src_f,
            tgt_f,
            True,
            d,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(d)],
            reg.RANSACConvergenceCriteria(p["ransac_iterations"], p["ransac_confidence"]),
        )
        T = np.array(r.transformation)
        info = {"fitness": float(r.fitness), "inlier_rmse": float(r.inlier_rmse)}
        if refine:
            icp = reg.registration_icp(
                src,
                tgt,
                p["icp_distance"],
                T,
                reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(max_iteration=p["icp_iterations"]),
            )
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


def timed_call(run, source, target) -> dict:
    """One registration: transform, registered flag, wall time, info or the error."""
    t0 = time.perf_counter()
    try:
        T, ok, info = run(source, target)
        err = None
    except Exception as exc:  # a failing pair is a result, not a crash
        T, ok, info, err = np.eye(4), False, {}, f"{type(exc).__name__}: {exc}"
    dt = time.perf_counter() - t0
    row = {"T": np.asarray(T, dtype=np.float64).tolist(), "registered": bool(ok), "time_s": dt, "info": info}
    if err:
        row["error"] = err
    return row


def pairs_worker(job: dict) -> dict:
    """Worker task 'pairs': job['method'] on every pair of job['npz'] (pair_sets.write_pairs_npz)."""
    from pair_sets import load_pairs_npz

    set_threads(job)
    run = make_adapter(job)
    rows = []
    for pid, source, target in load_pairs_npz(job["npz"]):
        row = timed_call(run, source, target)
        row["id"] = pid
        rows.append(row)
    return {"rows": rows, "versions": library_versions(job["method"])}


# =============================================================================================
# odometry methods


def dipr_odometry(job: dict):
    """The job's DIPR as a ScanOdometry: its preset, config `overrides` and `odometry`
    (ScanOdometry keyword arguments)."""
    from dipr_ros.core.odometry import ScanOdometry
    from dipr_ros.core.pipeline import DiprPipeline

    return ScanOdometry(DiprPipeline(job["preset"], job.get("overrides") or None), **job.get("odometry", {}))


class ConstantVelocityGicp:
    """small_gicp GICP frame to frame: each scan against the previous one, starting from the
    previous step (constant velocity); step(points) -> (pose, registered, info)."""

    def __init__(self, params: dict, threads: int):
        import small_gicp

        self.gicp, self.params, self.threads = small_gicp, params, threads
        self.previous = None  # (cloud, kd-tree) of the last scan
        self.pose, self.velocity = np.eye(4), np.eye(4)

    def __call__(self, points: np.ndarray, stamp: float | None = None):
        cloud = self.gicp.preprocess_points(
            np.asarray(points, np.float64),
            downsampling_resolution=self.params["voxel"],
            num_threads=self.threads,
        )
        previous, self.previous = self.previous, cloud
        if previous is None:
            return self.pose.copy(), True, {}
        r = self.gicp.align(
            previous[0],
            cloud[0],
            previous[1],
            init_T_target_source=self.velocity,
            registration_type="GICP",
            max_correspondence_distance=self.params["icp_distance"],
            num_threads=self.threads,
            max_iterations=self.params["gicp_iterations"],
        )
        self.velocity = np.array(r.T_target_source)
        self.pose = self.pose @ self.velocity
        return self.pose.copy(), True, {"converged": bool(r.converged), "iterations": int(r.iterations)}


def odometry_stepper(job: dict):
    """step(points, stamp=None) -> (odom_T_sensor, registered, info) of the job's odometry method.

    DIPR: dipr_odometry(job); info holds the exit stage and the keyframe flag. KISS-ICP: its own
    register_frame loop (kiss_icp_no_ground: on the points above NO_GROUND_Z). small_gicp:
    ConstantVelocityGicp with the job's params."""
    if job["method"] == "dipr_fpfh":
        from dipr_ros.core.errors import DiprError

        odo = dipr_odometry(job)

        def step(points, stamp=None):
            try:
                u = odo.step(points, stamp=stamp)
            except DiprError as exc:
                return odo.pose.copy(), False, {"exit_stage": "error", "error": str(exc)}
            stage = u.result.exit_stage if u.result is not None else "first_scan"
            info = {"exit_stage": stage, "keyframe": u.keyframe, "recovery": getattr(u, "recovery", "")}
            return u.pose, u.registered, info

        return step
    if job["method"] in ("kiss_icp", "kiss_icp_no_ground"):
        from kiss_icp.kiss_icp import KissICP

        kiss = KissICP(kiss_config(None, job["threads"], job.get("max_range")))
        no_times = np.zeros(0)
        z_min = NO_GROUND_Z if job["method"] == "kiss_icp_no_ground" else -np.inf

        def step(points, stamp=None):
            points = np.asarray(points, np.float64)
            kiss.register_frame(points[points[:, 2] > z_min], no_times)
            return np.array(kiss.last_pose), True, {}

        return step
    if job["method"] == "small_gicp":
        return ConstantVelocityGicp(job["params"], job["threads"])
    raise ValueError(f"no odometry for method {job['method']!r}")


# =============================================================================================
# what a method runs with


def set_threads(job: dict) -> None:
    """Thread count for torch (DIPR); the others take it per call or from OMP_NUM_THREADS."""
    if job["method"].startswith("dipr"):
        import torch

        torch.set_num_threads(int(job["threads"]))


def threads_in_use() -> dict:
    """What the process really runs with (torch's intra-op threads when torch is loaded)."""
    torch = sys.modules.get("torch")
    return {
        "torch": torch.get_num_threads() if torch else None,
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
    }


def library_versions(method: str) -> dict:
    """Versions of the libraries a method ran on (read after it ran: already imported)."""
    mods = {"dipr": ["torch"], "small_gicp": ["small_gicp"], "kiss_icp": ["kiss_icp"], "o3d": ["open3d"]}
    out = {"numpy": np.__version__}
    for prefix, names in mods.items():
        if method.startswith(prefix):
            for n in names:
                mod = sys.modules.get(n)
                out[n] = str(getattr(mod, "__version__", "?")) if mod else None
    return out
