"""dipr_eval: register every pair of pair datasets and report the paper's metrics."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Iterable

import numpy as np

from ..core.config import PRESETS
from ..core.errors import DiprError
from ..core.evaluation import preset_for_benchmark
from ..core.overrides import overrides_from_switches  # the alias below
from ..core.pipeline import DiprPipeline
from ..io.reporting import write_json
from .datasets import PairSample, read_samples
from .pipeline_args import add_pipeline_args, overrides_from_args

# the former name of overrides_from_switches (register_node's settings use it)
ablation_overrides = overrides_from_switches


def evaluate_samples(
    samples: Iterable[PairSample], preset: str | None = None, overrides: dict | None = None, repeat: int = 1
) -> dict:
    """Register each sample; per-pair metrics and a per-dataset summary (the dipr_eval JSON)."""
    pipelines: dict[str, DiprPipeline] = {}
    rows = []
    for s in samples:
        name = preset or preset_for_benchmark(s.benchmark)
        if name not in pipelines:
            pipelines[name] = DiprPipeline(name, overrides)
        pipe = pipelines[name]
        row = {"dataset": s.dataset, "id": s.id, "benchmark": s.benchmark, "preset": name}
        try:
            times = []
            for _ in range(max(1, repeat)):
                res = pipe.register(s.source, s.target)
                times.append(res.timings["total"])
        except DiprError as exc:
            row.update(
                {
                    "rre_deg": None,
                    "rte_m": None,
                    "rmse_m": None,
                    "ir": None,
                    "success": False,
                    "time_s": None,
                    "exit_stage": "error",
                    "error": str(exc),
                    "stages": [],
                }
            )
            rows.append(row)
            continue
        m = s.score(res, correspondences=True)
        row.update(m)
        row.update(
            {
                "time_s": float(np.median(times)),
                "exit_stage": res.exit_stage,
                "registered": res.success,
                "stop_reason": res.stop_reason,
                "timings": res.timings,
                "stages": [st.to_dict() for st in res.stages],
            }
        )
        if res.failure_reason:
            row["failure_reason"] = res.failure_reason
        rows.append(row)
    return {"pairs": rows, "summary": summarize(rows)}


def summarize(rows: list[dict]) -> dict:
    """Per-dataset n, RR, median RRE / RTE (over all pairs with an estimate), median time, FMR."""
    out = {}
    for ds in dict.fromkeys(r["dataset"] for r in rows):
        sub = [r for r in rows if r["dataset"] == ds]
        est = [r for r in sub if r["rre_deg"] is not None]
        med = lambda key, rs: float(np.median([r[key] for r in rs])) if rs else None
        irs = [r["ir"] for r in est if r.get("ir") is not None]
        stages: dict = {}
        for r in sub:
            stages[r["exit_stage"]] = stages.get(r["exit_stage"], 0) + 1
        out[ds] = {
            "n": len(sub),
            "rr": float(np.mean([r["success"] for r in sub])),
            "median_rre_deg": med("rre_deg", est),
            "median_rte_m": med("rte_m", est),
            "median_time_s": med("time_s", est),
            "median_ir": float(np.median(irs)) if irs else None,
            "fmr": float(np.mean([ir > 0.05 for ir in irs])) if irs else None,
            "exit_stages": stages,
        }
    return out


def format_table(report: dict) -> str:
    """Human-readable per-pair table and summary."""
    lines = [
        f"{'dataset':22s} {'pair':26s} {'RRE deg':>8s} {'RTE m':>7s} {'RMSE m':>7s} {'IR':>5s} "
        f"{'ok':>3s} {'exit':>9s} {'time s':>7s}"
    ]
    fmt = lambda v, f: "-" if v is None else format(v, f)
    for r in report["pairs"]:
        lines.append(
            f"{r['dataset'][:22]:22s} {r['id'][:26]:26s} {fmt(r['rre_deg'], '8.3f')} "
            f"{fmt(r['rte_m'], '7.3f')} {fmt(r['rmse_m'], '7.3f')} {fmt(r.get('ir'), '5.2f')} "
            f"{'yes' if r['success'] else 'NO':>3s} {r['exit_stage']:>9s} "
            f"{fmt(r['time_s'], '7.3f')}"
        )
        if r.get("error"):
            lines.append(f"    error: {r['error']}")
    lines.append("")
    lines.append(f"{'dataset':22s} {'n':>4s} {'RR':>6s} {'med RRE':>8s} {'med RTE':>8s} {'med t':>7s}  exits")
    for ds, s in report["summary"].items():
        lines.append(
            f"{ds[:22]:22s} {s['n']:4d} {100 * s['rr']:5.1f}% {fmt(s['median_rre_deg'], '8.3f')} "
            f"{fmt(s['median_rte_m'], '8.3f')} {fmt(s['median_time_s'], '7.3f')}  "
            f"{s['exit_stages']}"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dipr_eval",
        description=__doc__.strip() + " Prints a table and "
        "optionally writes JSON (per-pair rows and a per-dataset summary).",
    )
    p.add_argument(
        "pairs",
        nargs="+",
        help="pairs.json files (or their folders), folders of .bin / .pcd / .ply / .npy scans with a "
        "KITTI poses.txt (+ calib.txt): consecutive pairs, or simulated sets sim:lidar:N[:SEED] / "
        "sim:rgbd:N[:SEED]",
    )
    p.add_argument("--preset", choices=PRESETS, help="preset for every pair (default: by benchmark)")
    add_pipeline_args(p)
    p.add_argument("--repeat", type=int, default=1, help="runs per pair; the median time is reported")
    p.add_argument("--json", type=Path, help="write the report here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        ov = overrides_from_args(args)
        samples = [s for spec in args.pairs for s in read_samples(spec)]
        report = evaluate_samples(samples, args.preset, ov, args.repeat)
        print(format_table(report))
        if args.json:
            write_json(args.json, report)
    except (DiprError, ValueError, OSError) as exc:
        print(f"dipr_eval: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
