"""Pipeline speed on real pairs: median end-to-end time, stage breakdown, classifier savings, ICP.

Usage: .venv/bin/python benchmarks/bench_pipeline.py [--data ../shared/data] [--repeat 7]
       [--json benchmarks/results/pipeline.json]
Prints a table and writes JSON. Variants are run interleaved in one process, so their ratios are
measured under the same machine load.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
from pathlib import Path

import numpy as np
import torch

from dipr_ros.core.evaluation import preset_for_benchmark
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.io.pairs import read_pairs
from dipr_ros.io.reporting import write_json

ROOT = Path(__file__).resolve().parents[1]

VARIANTS = {
    "dipr": {},
    "no_classifier": {"classifier.enabled": False},
    "dipr+icp": {"pipeline.refine": "icp"},
}
STAGE_KEYS = ("pyramid", "features", "global", "local_1", "local_2", "local_3", "local_4", "refine")


def bench_pair(sample, repeat: int) -> dict:
    preset = preset_for_benchmark(sample.benchmark)
    pipes = {name: DiprPipeline(preset, ov) for name, ov in VARIANTS.items()}
    for pipe in pipes.values():  # warm-up (allocator, thread pools)
        pipe.register(sample.source, sample.target)
    runs: dict = {name: [] for name in pipes}
    for _ in range(repeat):
        for name, pipe in pipes.items():
            runs[name].append(pipe.register(sample.source, sample.target))
    out = {
        "dataset": sample.dataset,
        "id": sample.id,
        "preset": preset,
        "points": [len(sample.source), len(sample.target)],
        "variants": {},
    }
    for name, results in runs.items():
        last = results[-1]
        m = sample.score(last)
        stages = {k: float(np.median([r.timings.get(k, 0.0) for r in results])) for k in STAGE_KEYS}
        out["variants"][name] = {
            "median_time_s": float(np.median([r.timings["total"] for r in results])),
            "p90_time_s": float(np.percentile([r.timings["total"] for r in results], 90)),
            "stage_median_s": {k: v for k, v in stages.items() if v > 0},
            "exit_stage": last.exit_stage,
            "stages_run": last.stages_run,
            "rre_deg": m["rre_deg"],
            "rte_m": m["rte_m"],
            "rmse_m": m["rmse_m"],
            "success": m["success"],
        }
    base = out["variants"]["dipr"]["median_time_s"]
    out["classifier_saving_s"] = out["variants"]["no_classifier"]["median_time_s"] - base
    out["no_classifier_over_dipr"] = out["variants"]["no_classifier"]["median_time_s"] / base
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    p.add_argument(
        "--datasets", nargs="*", default=["lidar_kitti00_f0_f1", "lidar_koide_pair", "rgbd_3dmatch_dev"]
    )
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument(
        "--json",
        type=Path,
        default=ROOT / "benchmarks" / "results" / f"pipeline_{datetime.date.today()}.json",
    )
    args = p.parse_args(argv)
    rows = []
    for ds in args.datasets:
        path = args.data / ds / "pairs.json"
        if not path.is_file():
            print(f"skip {ds}: {path} not found")
            continue
        for sample in read_pairs(path):
            rows.append(bench_pair(sample, args.repeat))
    print(
        f"{'pair':26s} {'points':>15s} {'variant':14s} {'median s':>9s} {'p90 s':>7s} {'exit':>8s} "
        f"{'RRE':>6s} {'RTE':>6s}  stage medians (s)"
    )
    for r in rows:
        for name, v in r["variants"].items():
            st = " ".join(f"{k}={t:.3f}" for k, t in v["stage_median_s"].items())
            print(
                f"{r['id'][:26]:26s} {r['points'][0]:>7d}/{r['points'][1]:<7d} {name:14s} "
                f"{v['median_time_s']:9.3f} {v['p90_time_s']:7.3f} {v['exit_stage']:>8s} "
                f"{v['rre_deg']:6.2f} {v['rte_m']:6.3f}  {st}"
            )
        print(
            f"{'':26s} classifier saves {r['classifier_saving_s']:.3f} s "
            f"(no-classifier / dipr = {r['no_classifier_over_dipr']:.2f}x)"
        )
    report = {
        "date": str(datetime.date.today()),
        "machine": {
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(),
        },
        "repeat": args.repeat,
        "pairs": rows,
    }
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
