"""summary.json of a replay: status, options, counts, rate, exit stages, stage times, metrics,
problems and the output files."""

from __future__ import annotations

import time

from .metrics import stats


def build_summary(run, metrics: dict | None) -> dict:
    """The summary of `run` (a tools.replay.engine.Replay, running or finished)."""
    o = run.o
    lo, hi = run.bag_span_ns
    duration = (hi - lo) / 1e9 if lo is not None else 0.0
    wall = run.wall_s or (time.perf_counter() - run.progress.t0)
    stage_keys = dict.fromkeys(k for r in run.rows for k in r["timings"])
    return {
        "tool": "dipr_replay",
        "status": run.status,
        "bag": str(o.bag),
        "storage": run.reader.storage,
        "bag_damaged": run.reader.damaged,
        "mode": o.mode,
        "topic": o.topic,
        "target_topic": o.target_topic,
        "gt_topic": o.gt_topic,
        "preset": o.preset,
        "overrides": o.overrides,
        "keyframe": {
            "policy": o.keyframe_policy,
            "distance_m": o.keyframe_distance,
            "angle_deg": o.keyframe_angle_deg,
        }
        if o.mode == "consecutive"
        else None,
        "sync": {"slop_s": o.sync_slop, "policy": o.pair_policy} if o.mode == "pair" else None,
        "counts": dict(run.counts, poses=len(run.poses)),
        "rate": {
            "wall_s": wall,
            "pairs_per_s": run.counts["pairs"] / wall if wall > 0 else None,
            "scans_per_s": run.counts["clouds"] / wall if wall > 0 else None,
            "bag_duration_s": duration,
            "realtime_factor": duration / wall if wall > 0 and duration > 0 else None,
        },
        "exit_stages": dict(run.exit_stages),
        "tracking": tracking(run) if o.mode == "consecutive" else None,
        "stage_time_s": {
            k: stats(r["timings"][k] for r in run.rows if k in r["timings"]) for k in stage_keys
        },
        "metrics": metrics,
        "problems": list(run.problems) + (list(run.reader.problems) if run.status == "running" else []),
        "outputs": {
            "tum": "poses_tum.txt",
            "kitti": "poses_kitti.txt",
            "kitti_times": "poses_times.txt",
            "bag": "bag",
            "pairs": "pairs.jsonl",
            "topics": {
                "pose": o.pose_topic,
                "diagnostics": o.diagnostics_topic,
                **({"odometry": o.odom_topic} if o.mode == "consecutive" else {}),
            },
            "diagnostic_status_name": run.status_name,
        },
        "pairs": run.rows,
    }


def tracking(run) -> dict:
    """How the odometry kept track (core.odometry): the failed steps saved by each retry, the steps
    that no retry saved (no pose), the re-anchors ('tracking lost') and the gaps they closed."""
    c = getattr(run.frontend, "counters", {})
    return {
        "recovered": {k.removeprefix("recovered_"): v for k, v in c.items() if k.startswith("recovered_")},
        "steps_failed": c.get("steps_failed", 0),
        "tracking_lost": c.get("tracking_lost", 0),
        "gaps": list(getattr(run, "gaps", [])),
    }
