"""dipr_demo: a simulated LiDAR drive registered scan to scan, with errors, exit stages and timing.

Runs on an embedded default (a procedural street scanned by a simulated HDL-64), so it needs no
data or weights.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..core.config import PRESETS, config_field
from ..core.config_fields import field_default
from ..core.errors import DiprError
from ..core.evaluation import evaluate
from ..core.geometry import inverse_transform, relative_rotation_error, relative_translation_error
from ..core.pipeline import DiprPipeline
from ..io.reporting import write_json
from .pipeline_args import add_pipeline_args, overrides_from_args


def run_drive(
    num_scans: int, seed: int, preset: str, overrides: dict, step: int, speed: float, out=print
) -> dict:
    """Simulate, register consecutive scans (every `step`-th), print a line per pair."""
    from ..sim import lidar_drive

    t0 = time.perf_counter()
    drive = lidar_drive(seed=seed, num_scans=num_scans, speed_mps=speed, rate_hz=10.0 / step)
    sim_s = time.perf_counter() - t0
    scans, poses = drive["scans"], drive["poses"]
    out(
        f"simulated {len(scans)} HDL-64 scans (seed {seed}, {speed:.0f} m/s, every {step} frame(s), "
        f"{np.mean([len(s) for s in scans]):.0f} points per scan) in {sim_s:.1f} s"
    )
    pipe = DiprPipeline(preset, overrides)
    pipe.register(scans[1], scans[0])  # warm-up, not timed
    out(
        f"{'pair':>5s} {'baseline m':>10s} {'RRE deg':>8s} {'RTE m':>7s} {'ok':>3s} {'exit':>8s} "
        f"{'SC per stage':>18s} {'inliers':>7s} {'time s':>7s}"
    )
    rows, T_est_world, T_gt_world = [], np.eye(4), np.eye(4)
    for k in range(1, len(scans)):
        T_gt = inverse_transform(poses[k - 1]) @ poses[k]  # T_{k-1, k}: scan k into scan k-1
        try:
            res = pipe.register(scans[k], scans[k - 1])
        except DiprError as exc:
            out(f"{k:5d} error: {exc}")
            rows.append({"pair": k, "error": str(exc), "success": False})
            continue
        m = evaluate(res.transform, T_gt, "KITTI", registered=res.success)
        T_est_world = T_est_world @ (res.transform if res.success else np.eye(4))
        T_gt_world = T_gt_world @ T_gt
        scores = "/".join(f"{s.score:.0f}" for s in res.stages)
        kept = next((s for s in res.stages if s.accepted), None)
        out(
            f"{k:5d} {np.linalg.norm(T_gt[:3, 3]):10.2f} {m['rre_deg']:8.3f} {m['rte_m']:7.3f} "
            f"{'yes' if m['success'] else 'NO':>3s} {res.exit_stage:>8s} {scores:>18s} "
            f"{kept.num_inliers if kept else 0:7d} {res.timings['total']:7.3f}"
        )
        rows.append(
            {
                "pair": k,
                "baseline_m": float(np.linalg.norm(T_gt[:3, 3])),
                **m,
                "exit_stage": res.exit_stage,
                "sc": [s.score for s in res.stages],
                "time_s": res.timings["total"],
                "timings": res.timings,
            }
        )
    ok = [r for r in rows if "rre_deg" in r]
    exits: dict = {}
    for r in ok:
        exits[r["exit_stage"]] = exits.get(r["exit_stage"], 0) + 1
    summary = {
        "pairs": len(rows),
        "rr": float(np.mean([r["success"] for r in rows])) if rows else 0.0,
        "median_rre_deg": float(np.median([r["rre_deg"] for r in ok])) if ok else None,
        "median_rte_m": float(np.median([r["rte_m"] for r in ok])) if ok else None,
        "median_time_s": float(np.median([r["time_s"] for r in ok])) if ok else None,
        "p90_time_s": float(np.percentile([r["time_s"] for r in ok], 90)) if ok else None,
        "exit_stages": exits,
        "drift_translation_m": relative_translation_error(T_est_world, T_gt_world),
        "drift_rotation_deg": relative_rotation_error(T_est_world, T_gt_world),
        "path_length_m": float(sum(r.get("baseline_m", 0.0) for r in rows)),
    }
    out("")
    out(
        f"pairs {summary['pairs']}  RR {100 * summary['rr']:.1f}%  median RRE "
        f"{summary['median_rre_deg']:.3f} deg  median RTE {summary['median_rte_m']:.3f} m  "
        f"median time {summary['median_time_s']:.3f} s (p90 {summary['p90_time_s']:.3f} s)"
    )
    out(f"exit stages {exits}")
    out(
        f"end-point drift over {summary['path_length_m']:.1f} m: {summary['drift_translation_m']:.3f} m, "
        f"{summary['drift_rotation_deg']:.3f} deg"
    )
    return {"preset": preset, "overrides": overrides, "seed": seed, "pairs": rows, "summary": summary}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dipr_demo", description=__doc__.strip().splitlines()[0])
    p.add_argument("--scans", type=int, default=12, help="scans to register (default 12)")
    p.add_argument(
        "--step",
        type=int,
        default=5,
        help="use every STEP-th 10 Hz frame (default 5: about 5 m between scans at 10 m/s)",
    )
    p.add_argument("--speed", type=float, default=10.0, help="vehicle speed in m/s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", choices=PRESETS, default=field_default(config_field("name")))
    p.add_argument("--json", type=Path, help="write the per-pair report here")
    add_pipeline_args(p, ablations=False)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if args.scans < 2 or args.step < 1:
        p.error("--scans must be >= 2 and --step >= 1")
    try:
        ov = overrides_from_args(args)
        report = run_drive(args.scans, args.seed, args.preset, ov, args.step, args.speed)
        if args.json:
            write_json(args.json, report)
    except DiprError as exc:
        print(f"dipr_demo: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
