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


def _published_at(poses: list) -> tuple[np.ndarray, np.ndarray]:
    """(stamps s (N,) sorted, poses (N, 4, 4)) of the published poses [(stamp ns, pose)]."""
    order = sorted(range(len(poses)), key=lambda k: poses[k][0])
    stamps = np.array([poses[k][0] / 1e9 for k in order], dtype=np.float64)
    return stamps, np.array([poses[k][1] for k in order]) if poses else np.zeros((0, 4, 4))


def _relative(published: tuple, row: dict, tolerance_s: float = 1e-6) -> np.ndarray | None:
    """target_T_source of the published poses of a row's target and source scans (None when one
    of them was not published)."""
    stamps, poses = published
    found = []
    for stamp in (row["target_stamp"], row["stamp"]):
        k = int(np.searchsorted(stamps, stamp))
        near = [j for j in (k - 1, k) if 0 <= j < len(stamps) and abs(stamps[j] - stamp) <= tolerance_s]
        if not near:
            return None
        found.append(poses[min(near, key=lambda j: abs(stamps[j] - stamp))])
    return inverse_transform(found[0]) @ found[1]


def gt_metrics(o, rows: list[dict], poses: list, gt: list, benchmark: str) -> GroundTruthMetrics:
    """Metrics of the rows (each row gets its "gt", "rre_deg", "rte_m" of the published poses,
    "registration_rre_deg", "registration_rte_m" of the registration, "gt_success") and, in
    consecutive mode, of the trajectory `poses` [(stamp ns, pose)], against `gt`
    [(stamp ns, world_T_sensor)] looked up with o.gt_max_dt / o.gt_max_gap."""
    gt = sorted(gt, key=lambda x: x[0])
    gs = np.array([g[0] / 1e9 for g in gt], dtype=np.float64)
    gp = np.array([g[1] for g in gt]) if gt else np.zeros((0, 4, 4))
    look = lambda s: traj.pose_at(gs, gp, s, o.gt_max_dt, o.gt_max_gap)
    rule = benchmark if benchmark in ("KITTI", "LiDAR") else "KITTI"
    published = _published_at(poses) if o.mode == "consecutive" else None
    with_gt = 0
    for r in rows:
        g_s, g_t = look(r["stamp"]), look(r["target_stamp"])
        if g_s is None or g_t is None:
            r["gt"] = None
            continue
        T_gt = inverse_transform(g_t) @ g_s
        reg = evaluate(np.array(r["transform"]), T_gt, rule, registered=r["success"])
        # the published poses' error: in consecutive mode the poses are the registration refined
        # against the local map (and a failed step holds the last pose), in pair mode the same
        pose = _relative(published, r) if published is not None else np.array(r["transform"])
        pub = evaluate(pose, T_gt, rule) if pose is not None else None
        r.update(
            {
                "rre_deg": None if pub is None else pub["rre_deg"],
                "rte_m": None if pub is None else pub["rte_m"],
                "registration_rre_deg": reg["rre_deg"],
                "registration_rte_m": reg["rte_m"],
                "gt_success": reg["success"],
            }
        )
        with_gt += 1
    ev = [r for r in rows if r.get("registration_rre_deg") is not None]
    pub_ev = [r for r in ev if r["rre_deg"] is not None]
    out = {
        "gt_topic": o.gt_topic,
        "gt_messages": len(gt),
        "pairs_with_gt": with_gt,
        "pairs_without_gt": len(rows) - with_gt,
        "success_rule": "RRE < 5 deg and RTE < 2 m (KITTI / LiDAR)",
        "rr": float(np.mean([r["gt_success"] for r in ev])) if ev else None,
        "rre_deg": stats(r["rre_deg"] for r in pub_ev),
        "rte_m": stats(r["rte_m"] for r in pub_ev),
        "registration_rre_deg": stats(r["registration_rre_deg"] for r in ev),
        "registration_rte_m": stats(r["registration_rte_m"] for r in ev),
        "errors_note": (
            "rre_deg / rte_m: the published poses (target to source); registration_*: the "
            "registration's own estimate before the local-map refinement (the same in pair mode); "
            "rr: of the registrations"
        ),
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
