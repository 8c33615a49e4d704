"""Ground-truth metrics of a replay: RRE / RTE per pair and RR, and for a trajectory (consecutive
mode) ATE after alignment and RPE over consecutive poses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.evaluation import evaluate
from ...core.geometry import inverse_transform
from ...io import trajectory as traj


def stats(values) -> dict:
    """n, mean, median, max and total of `values` ({"n": 0} when empty)."""
    v = np.asarray(list(values), dtype=np.float64)
    if len(v) == 0:
        return {"n": 0}
    return {
        "n": int(len(v)),
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "max": float(v.max()),
        "total": float(v.sum()),
    }


@dataclass
class GroundTruthMetrics:
    """What the ground truth gives: the summary's `metrics`, the ground-truth trajectory at the
    estimated poses' stamps (relative to its first pose) and the aligned trajectories to plot."""

    metrics: dict
    gt_stamps: list | None = None  # ns, with gt_poses: the gt_tum.txt / gt_kitti.txt content
    gt_poses: np.ndarray | None = None
    plot_data: tuple | None = None  # (estimate, ground truth, alignment) relative to the first


def gt_metrics(o, rows: list[dict], poses: list, gt: list, benchmark: str) -> GroundTruthMetrics:
    """Metrics of the rows (each row gets its "gt", "rre_deg", "rte_m", "gt_success") and, in
    consecutive mode, of the trajectory `poses` [(stamp ns, pose)], against `gt`
    [(stamp ns, world_T_sensor)] looked up with o.gt_max_dt / o.gt_max_gap."""
    gt = sorted(gt, key=lambda x: x[0])
    gs = np.array([g[0] / 1e9 for g in gt], dtype=np.float64)
    gp = np.array([g[1] for g in gt]) if gt else np.zeros((0, 4, 4))
    look = lambda s: traj.pose_at(gs, gp, s, o.gt_max_dt, o.gt_max_gap)
    with_gt = 0
    for r in rows:
        g_s, g_t = look(r["stamp"]), look(r["target_stamp"])
        if g_s is None or g_t is None:
            r["gt"] = None
            continue
        T_gt = inverse_transform(g_t) @ g_s
        m = evaluate(
            np.array(r["transform"]),
            T_gt,
            benchmark if benchmark in ("KITTI", "LiDAR") else "KITTI",
            registered=r["success"],
        )
        r.update({"rre_deg": m["rre_deg"], "rte_m": m["rte_m"], "gt_success": m["success"]})
        with_gt += 1
    ev = [r for r in rows if r.get("rre_deg") is not None]
    out = {
        "gt_topic": o.gt_topic,
        "gt_messages": len(gt),
        "pairs_with_gt": with_gt,
        "pairs_without_gt": len(rows) - with_gt,
        "success_rule": "RRE < 5 deg and RTE < 2 m (KITTI / LiDAR)",
        "rr": float(np.mean([r["gt_success"] for r in ev])) if ev else None,
        "rre_deg": stats(r["rre_deg"] for r in ev),
        "rte_m": stats(r["rte_m"] for r in ev),
        "ate_m": None,
        "rpe": None,
    }
    result = GroundTruthMetrics(out)
    if o.mode == "consecutive":
        est, ref, stamps = [], [], []
        for s, T in poses:
            g = look(s / 1e9)
            if g is not None:
                est.append(T)
                ref.append(g)
                stamps.append(s)
        if est:
            ref_rel = traj.relative_to_first(ref)
            est_rel = traj.relative_to_first(est)
            out["ate_m"] = traj.ate(est_rel, ref_rel, o.ate_align)
            out["rpe"] = traj.rpe(est_rel, ref_rel, 1)
            result.gt_stamps, result.gt_poses = stamps, ref_rel
            out["gt_files_match_estimate"] = len(est) == len(poses)
            result.plot_data = (np.array(est_rel), np.array(ref_rel), np.array(out["ate_m"]["alignment"]))
    else:
        out["note"] = "ATE / RPE are for trajectories: not computed in pair mode"
    return result
