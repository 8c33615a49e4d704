"""Scan odometry over a simulated drive with runs of dropped scans (bench_compare), and the
trajectory metrics both benchmarks score odometry with: KITTI drift, ATE, RPE, frame times and
the steps across the gaps."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dipr_ros.io.reporting import rss_mib

from harness import JobRunner
from methods import library_versions, odometry_stepper, set_threads
from scoring import percentile

ODOMETRY_METHODS = ("dipr_fpfh", "kiss_icp", "kiss_icp_no_ground")


# =============================================================================================
# the drive


def make_drive(num_scans: int, gap_lengths: list[int], seed: int, cache: Path) -> dict:
    """The simulated drive minus the gaps: kept indices, GT poses, stamps, cached scans."""
    from dipr_ros.sim import lidar_drive

    drive = lidar_drive(seed, num_scans, speed_mps=10.0, rate_hz=10.0)
    gaps = gap_plan(num_scans, gap_lengths)
    dropped = {i for g in gaps for i in g}
    kept = [i for i in range(num_scans) if i not in dropped]
    npz = cache / "drive.npz"
    np.savez(npz, count=len(kept), **{f"scan_{j}": drive["scans"][i] for j, i in enumerate(kept)})
    return {
        "npz": str(npz),
        "kept": kept,
        "gaps": gaps,
        "poses": np.asarray(drive["poses"]),
        "stamps": [drive["stamps"][i] for i in kept],
        "num_scans": num_scans,
        "seed": seed,
        "meta": {k: v for k, v in drive["meta"].items() if isinstance(v, (int, float, str))},
    }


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


# =============================================================================================
# parent side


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
    return {
        "frames": len(est),
        "path_m": path,
        "drift_segments": note,
        "translation_drift_pct": drift["translation_pct"],
        "rotation_drift_deg_per_100m": drift["rotation_deg_per_100m"],
        "drift": drift,
        "ate_m": ate(est, gt, "se3"),
        "rpe": rpe(est, gt, 1),
        "end_error_m": float(np.linalg.norm(est[-1, :3, 3] - gt[-1, :3, 3])),
        "frame_time_median_s": percentile(times, 50),
        "frame_time_p90_s": percentile(times, 90),
        "registered_frames": int(sum(res["registered"])),
        "gaps": gaps,
        "gap_steps_ok": int(sum(g["ok"] for g in gaps)),
        "peak_rss_mib": res["peak_rss_mib"],
        "baseline_rss_mib": res["baseline_rss_mib"],
        "versions": res["versions"],
    }


def drift_lengths(path_m: float) -> tuple[list[float], str]:
    """KITTI's 100-800 m segments that fit in the path, else 1/4 and 1/2 of it (short drives)."""
    from dipr_ros.io.trajectory import KITTI_SEGMENT_LENGTHS

    fit = [L for L in KITTI_SEGMENT_LENGTHS if L < path_m]
    if fit:
        return fit, "KITTI segments " + ", ".join(f"{L:.0f}" for L in fit) + " m"
    short = [round(path_m / 4, 1), round(path_m / 2, 1)]
    return short, f"short drive ({path_m:.0f} m): segments of {short[0]} and {short[1]} m"


def gap_steps(
    est: np.ndarray, gt: np.ndarray, kept: list[int], gaps: list[list[int]], registered: list[bool]
) -> list[dict]:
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
        out.append(
            {
                "dropped": len(g),
                "first_dropped": g[0],
                "gt_step_m": jump,
                "rte_m": m["rte_m"],
                "rre_deg": m["rre_deg"],
                "ok": m["success"],
                "registered": bool(registered[j]),
                "next3_max_rte_m": max((a["rte_m"] for a in after), default=None),
            }
        )
    return out


# =============================================================================================
# worker side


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
    return {
        "poses": poses,
        "times_s": times,
        "registered": registered,
        "baseline_rss_mib": base,
        "versions": library_versions(job["method"]),
    }
