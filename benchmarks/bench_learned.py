"""The learned matcher against the training-free one, and the DIPR network configuration against
the GeoTransformer configuration (no Deeper Sampling, encoder from level 0, no local stage).

Usage: .venv/bin/python benchmarks/bench_learned.py [--sim-lidar 100] [--sim-rgbd 24]
         [--kitti-weights W] [--geo-kitti-weights W] [--3dmatch-weights W] [--geo-3dmatch-weights W]
         [--json benchmarks/results/learned_<date>.json]
Part 1 registers every pair of ../shared/data and the simulated sets with both matchers.
Part 2 runs each network configuration in its own subprocess (so that peak RSS is its own) on the
dev pairs and a simulated subset: median time per pair, peak RSS above the loaded process, RR.
Prints tables and writes JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from dipr_ros.core.evaluation import preset_for_benchmark
from dipr_ros.io.reporting import rss_mib, write_json
from dipr_ros.tools.datasets import read_pairs, read_samples
from dipr_ros.tools.eval import evaluate_samples

ROOT = Path(__file__).resolve().parents[1]

DATA = ROOT.parent / "shared" / "data"


def real_samples(data: Path) -> list:
    """Every pair of <data>/*/pairs.json (none when the folder is missing)."""
    return [s for f in sorted(data.glob("*/pairs.json")) for s in read_pairs(f)] if data.is_dir() else []


def _fmt(v, f):
    return "-" if v is None else format(v, f)


# ---------------------------------------------------------------------------------------------
# part 1: matchers side by side


def side_by_side(groups: dict, weights: dict) -> dict:
    """{set: {matcher: summary}} for the fpfh and learned matchers on each set of samples."""
    out = {}
    for name, samples in groups.items():
        out[name] = {}
        preset = preset_for_benchmark(samples[0].benchmark)
        for matcher in ("fpfh", "learned"):
            ov = {"matcher.name": matcher}
            if matcher == "learned":
                if not weights.get(preset):
                    out[name][matcher] = {"skipped": f"no learned weights for preset {preset}"}
                    continue
                ov["matcher.weights"] = str(weights[preset])
            rep = evaluate_samples(samples, preset, ov)
            rows = rep["pairs"]
            ok = [r for r in rows if r["success"]]
            times = [r["time_s"] for r in rows if r["time_s"] is not None]
            med = lambda k, ok=ok: float(np.median([r[k] for r in ok])) if ok else None
            out[name][matcher] = {
                "n": len(rows),
                "rr": len(ok) / len(rows),
                "median_rre_deg": med("rre_deg"),
                "median_rte_m": med("rte_m"),
                "median_rmse_m": med("rmse_m"),
                "median_time_s": float(np.median(times)) if times else None,
                "exit_stages": dict(Counter(r["exit_stage"] for r in rows)),
                "pairs": [
                    {
                        k: r.get(k)
                        for k in ("id", "success", "rre_deg", "rte_m", "rmse_m", "time_s", "exit_stage")
                    }
                    for r in rows
                ],
            }
            s = out[name][matcher]
            print(
                f"  {name:18s} {matcher:8s} n={s['n']:3d} RR {100 * s['rr']:5.1f} %  "
                f"RRE {_fmt(s['median_rre_deg'], '.2f')} deg  RTE {_fmt(s['median_rte_m'], '.3f')} m  "
                f"RMSE {_fmt(s['median_rmse_m'], '.3f')} m  t {_fmt(s['median_time_s'], '.3f')} s  "
                f"{s['exit_stages']}",
                flush=True,
            )
    return out


# ---------------------------------------------------------------------------------------------
# part 2: network configurations, one subprocess each


def worker(spec: dict) -> dict:
    """Register spec['samples'] with spec['weights'] in this process; times, RR, memory."""
    import torch

    from dipr_ros.core.pipeline import DiprPipeline

    torch.set_num_threads(spec["threads"])
    samples = []
    for s in spec["samples"]:
        samples.extend(read_samples(s) if s.startswith("sim:") else read_pairs(s))
    pipe = DiprPipeline(spec["preset"], {"matcher.name": "learned", "matcher.weights": spec["weights"]})
    base = rss_mib()  # loaded: imports, data, network
    pipe.register(samples[0].source, samples[0].target)  # warm-up (counts towards the peak)
    rows = []
    for s in samples:
        times = []
        for _ in range(spec["repeat"] if not s.dataset.startswith("sim") else 1):
            t = time.perf_counter()
            res = pipe.register(s.source, s.target)
            times.append(time.perf_counter() - t)
        m = s.score(res)
        rows.append(
            {
                "dataset": s.dataset,
                "id": s.id,
                "time_s": float(np.median(times)),
                "success": m["success"],
                "rre_deg": m["rre_deg"],
                "rte_m": m["rte_m"],
                "rmse_m": m["rmse_m"],
                "exit": res.exit_stage,
                "stage_times": {k: v for k, v in res.timings.items()},
            }
        )
    peak = rss_mib(peak=True)
    return {
        "rows": rows,
        "rss_loaded_mib": base,
        "peak_rss_mib": peak,
        "working_mib": peak - base,
        "pyramid_levels": pipe.cfg.pyramid.num_levels,
        "local_iterations": pipe.cfg.pipeline.max_local_iterations,
    }


def compare_configs(configs: dict, threads: int, repeat: int) -> dict:
    """{benchmark: {config: worker result + summary}} and the GeoTransformer / DIPR time ratios."""
    out = {}
    for bench, cfgs in configs.items():
        out[bench] = {}
        for name, spec in cfgs.items():
            if not spec.get("weights"):
                out[bench][name] = {"skipped": "no weights"}
                continue
            spec = {**spec, "threads": threads, "repeat": repeat}
            proc = subprocess.run(
                [sys.executable, __file__, "--worker", json.dumps(spec)], capture_output=True, text=True
            )
            if proc.returncode != 0:
                out[bench][name] = {"error": proc.stderr[-2000:]}
                print(f"  {bench} {name}: worker failed:\n{proc.stderr[-2000:]}")
                continue
            res = json.loads(proc.stdout.strip().splitlines()[-1])
            rows = res["rows"]
            real = [r for r in rows if not r["dataset"].startswith("sim")]
            res["summary"] = {
                "n": len(rows),
                "rr": float(np.mean([r["success"] for r in rows])),
                "rr_real": float(np.mean([r["success"] for r in real])) if real else None,
                "median_time_s": float(np.median([r["time_s"] for r in rows])),
                "median_time_real_s": float(np.median([r["time_s"] for r in real])) if real else None,
            }
            out[bench][name] = res
            s = res["summary"]
            print(
                f"  {bench:8s} {name:16s} n={s['n']:3d} RR {100 * s['rr']:5.1f} % (real "
                f"{_fmt(None if s['rr_real'] is None else 100 * s['rr_real'], '.0f')} %)  t {s['median_time_s']:.3f} s "
                f"(real {_fmt(s['median_time_real_s'], '.3f')} s)  working memory {res['working_mib']:.0f} MiB "
                f"(peak RSS {res['peak_rss_mib']:.0f} MiB)",
                flush=True,
            )
        d, g = out[bench].get("dipr", {}), out[bench].get("geotransformer", {})
        if "summary" in d and "summary" in g:
            out[bench]["ratio_time_geo_over_dipr"] = (
                g["summary"]["median_time_s"] / d["summary"]["median_time_s"]
            )
            out[bench]["ratio_memory_geo_over_dipr"] = g["working_mib"] / max(d["working_mib"], 1e-9)
            print(
                f"  {bench}: GeoTransformer / DIPR time {out[bench]['ratio_time_geo_over_dipr']:.2f}x, "
                f"working memory {out[bench]['ratio_memory_geo_over_dipr']:.2f}x"
            )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--sim-lidar", type=int, default=100)
    ap.add_argument("--sim-rgbd", type=int, default=24)
    ap.add_argument("--config-sim", type=int, default=20, help="simulated pairs per benchmark in part 2")
    ap.add_argument("--kitti-weights", default=str(ROOT / "dipr_ros" / "weights" / "kitti_small_sim.pt"))
    ap.add_argument(
        "--cfg-kitti-weights",
        default="",
        help="DIPR side of part 2 (default --kitti-weights); "
        "give the checkpoint trained as long as the GeoTransformer one",
    )
    ap.add_argument(
        "--cfg-3dmatch-weights", default="", help="DIPR side of part 2 (default --3dmatch-weights)"
    )
    ap.add_argument("--geo-kitti-weights", default="")
    ap.add_argument(
        "--3dmatch-weights",
        dest="m_weights",
        default=str(ROOT / "dipr_ros" / "weights" / "3dmatch_small_sim.pt"),
    )
    ap.add_argument("--geo-3dmatch-weights", dest="geo_m_weights", default="")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-side-by-side", action="store_true")
    ap.add_argument(
        "--json",
        type=Path,
        default=ROOT / "benchmarks" / "results" / f"learned_{datetime.date.today().isoformat()}.json",
    )
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return 0
    exists = lambda p: p if p and Path(p).is_file() else ""
    weights = {"kitti": exists(args.kitti_weights), "3dmatch": exists(args.m_weights)}
    report = {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": platform.processor() or platform.machine(),
        "threads": args.threads,
        "weights": weights,
        "geo_weights": {"kitti": exists(args.geo_kitti_weights), "3dmatch": exists(args.geo_m_weights)},
        "config_weights": {
            "kitti": exists(args.cfg_kitti_weights) or weights["kitti"],
            "3dmatch": exists(args.cfg_3dmatch_weights) or weights["3dmatch"],
        },
    }
    real = real_samples(args.data)
    if not args.skip_side_by_side:
        print("part 1: fpfh vs learned matcher")
        groups: dict = {}
        for s in real:
            groups.setdefault(s.dataset, []).append(s)
        if args.sim_lidar:
            groups[f"sim_lidar_{args.sim_lidar}"] = read_samples(f"sim:lidar:{args.sim_lidar}:0")
        if args.sim_rgbd:
            groups[f"sim_rgbd_{args.sim_rgbd}"] = read_samples(f"sim:rgbd:{args.sim_rgbd}:0")
        report["side_by_side"] = side_by_side(groups, weights)
    print("part 2: DIPR vs GeoTransformer network configuration")
    real_files = {
        b: sorted(
            {str(f) for f in args.data.glob("*/pairs.json") if any(s.benchmark in b for s in read_pairs(f))}
        )
        for b in (("KITTI", "LiDAR"), ("3DMatch",))
    }
    configs = {
        "KITTI": {
            "dipr": {
                "preset": "kitti",
                "weights": report["config_weights"]["kitti"],
                "samples": real_files[("KITTI", "LiDAR")] + [f"sim:lidar:{args.config_sim}:0"],
            },
            "geotransformer": {
                "preset": "kitti",
                "weights": report["geo_weights"]["kitti"],
                "samples": real_files[("KITTI", "LiDAR")] + [f"sim:lidar:{args.config_sim}:0"],
            },
        },
        "3DMatch": {
            "dipr": {
                "preset": "3dmatch",
                "weights": report["config_weights"]["3dmatch"],
                "samples": real_files[("3DMatch",)] + [f"sim:rgbd:{max(args.config_sim // 2, 1)}:0"],
            },
            "geotransformer": {
                "preset": "3dmatch",
                "weights": report["geo_weights"]["3dmatch"],
                "samples": real_files[("3DMatch",)] + [f"sim:rgbd:{max(args.config_sim // 2, 1)}:0"],
            },
        },
    }
    report["configurations"] = compare_configs(configs, args.threads, args.repeat)
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
