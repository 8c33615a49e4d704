"""DIPR against the registration tools users would pick instead, scan odometry, and DIPR ablations.

Usage (the anchors live in their own venv; `make bench` sets it up and runs this with the repo on
PYTHONPATH):
    PYTHONPATH=. .venv-anchors/bin/python benchmarks/bench_compare.py [--quick] [--out DIR] [--methods ...]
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

The parts: pair_sets (the data), methods (the methods), pair_registration, odometry and
ablations (the runs, worker and parent side), scoring, compare_report (RESULTS.md and the plot);
harness runs the jobs.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import tempfile
from pathlib import Path

from dipr_ros.io.reporting import write_json

from ablations import (
    ABLATION_GROUPS,
    ablation_groups,
    ablation_variants,
    parse_ablation_weights,
    run_ablations,
    worker_ablation,
)
from checkpoints import find_checkpoints
from compare_report import plot_time_vs_rr, write_markdown
from harness import ROOT, JobRunner, add_run_args, machine_info, worker_main
from odometry import ODOMETRY_METHODS, make_drive, run_odometry, worker_odometry
from pair_registration import (
    ANCHOR_MODULES,
    PAIR_METHODS,
    pooled_by_kind,
    probe_anchors,
    run_pairs,
    worker_pairs,
    worker_probe,
)
from pair_sets import describe_datasets, real_samples, sim_samples
from scoring import identity_reference

WORKERS = {
    "pairs": worker_pairs,
    "odometry": worker_odometry,
    "ablation": worker_ablation,
    "probe": worker_probe,
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (4 LiDAR, 2 RGB-D pairs, 30 scans)")
    p.add_argument("--sim-lidar", type=int, help="simulated LiDAR pairs (default 40, quick 4)")
    p.add_argument("--sim-rgbd", type=int, help="simulated RGB-D pairs (default 24, quick 2)")
    p.add_argument(
        "--odometry-scans", type=int, help="drive length in scans (default 320, quick 30; 0: no odometry)"
    )
    p.add_argument("--gaps", help="lengths of the runs of dropped scans, e.g. 3,4,5 (default; quick 3)")
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data", help="real pair sets")
    p.add_argument("--real-datasets", nargs="*", help="only these real sets (folder names)")
    p.add_argument("--methods", nargs="*", help=f"only these methods, of {list(PAIR_METHODS)}")
    p.add_argument("--no-anchors", action="store_true", help="DIPR only (skip the other tools)")
    p.add_argument(
        "--ablations",
        default="all",
        help="ablation groups: all, none, or a comma list of " + ", ".join(ABLATION_GROUPS),
    )
    p.add_argument(
        "--weights",
        action="extend",
        nargs="+",
        help="learned checkpoint (repeatable; default "
        "dipr_ros/weights/*.pt); applied to the sets whose voxel it was trained for",
    )
    p.add_argument(
        "--ablation-weights",
        action="extend",
        nargs="+",
        default=[],
        metavar="NAME=PATH",
        help="learned checkpoint of an ablation (shared / separate encoders, Deeper "
        "Sampling on / off), repeatable",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sets and the drive")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="threads per method")
    add_run_args(p, "the JSON, RESULTS.md and the plot")
    return p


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
        return worker_main(*args.worker, workers=WORKERS)
    resolve_sizes(args)
    notes: list[str] = []
    date = str(datetime.date.today())
    json_path, md_path, png_path = output_paths(args, date)
    load0 = os.getloadavg()
    methods = select_methods(args, notes)
    with tempfile.TemporaryDirectory(prefix="bench_compare_") as tmp:
        results = measure(args, methods, Path(tmp), notes)
    for n in notes:
        print(f"note: {n}")
    pairs = results["pairs"]
    png = plot_time_vs_rr(png_path, pairs, notes) if any(pairs.values()) else None
    report = make_report(args, argv, date, json_path, md_path, load0, results, notes, png)
    write_json(json_path, report)
    write_markdown(md_path, report, png)
    return 0


def measure(args, methods: list[str], work: Path, notes: list[str]) -> dict:
    """Every measurement of the run, one after the other: the methods that are available, the
    pair sets through every method, the odometry drive, the ablations."""
    runner = JobRunner(work, args.threads, args.job_timeout, script=Path(__file__))
    methods, checkpoints = available_methods(runner, methods, args.weights, notes)
    print("data: real sets and simulated pairs")
    sets = real_samples(args.data, args.real_datasets, notes)
    sets.update(sim_samples(args.sim_lidar, args.sim_rgbd, args.seed))
    datasets = describe_datasets(sets, work)
    print(f"pairs: {len(methods)} methods x {len(datasets)} sets")
    pairs = run_pairs(runner, methods, datasets, sets, checkpoints, args.seed, notes)
    identity = {d["name"]: identity_reference(sets[d["name"]]) for d in datasets}
    odometry, drive = measure_odometry(runner, args, methods, work, notes)
    variants, ablations = measure_ablations(runner, args, datasets, sets, notes)
    return {
        "methods": methods,
        "datasets": datasets,
        "pairs": pairs,
        "identity": identity,
        "odometry": odometry,
        "drive": drive,
        "ablation_variants": variants,
        "ablations": ablations,
    }


def available_methods(
    runner: JobRunner, methods: list[str], weights: list[str] | None, notes: list[str]
) -> tuple[list[str], list[dict]]:
    """The methods that can run here (anchors that import, dipr_learned with a checkpoint) and
    the learned checkpoints."""
    anchors = [m for m in methods if m in ANCHOR_MODULES]
    ok = probe_anchors(runner, anchors, notes)
    methods = [m for m in methods if m not in ANCHOR_MODULES or m in ok]
    checkpoints = find_checkpoints(weights, notes) if "dipr_learned" in methods else []
    if not checkpoints and "dipr_learned" in methods:
        methods.remove("dipr_learned")
    return methods, checkpoints


def measure_odometry(
    runner: JobRunner, args, methods: list[str], work: Path, notes: list[str]
) -> tuple[dict, dict | None]:
    """(metrics per odometry method, the drive) of the methods that run; ({}, None) without."""
    odo_methods = [
        m for m in ODOMETRY_METHODS if m in methods or (m == "kiss_icp_no_ground" and "kiss_icp" in methods)
    ]
    if args.odometry_scans <= 0 or not odo_methods:
        return {}, None
    print(f"odometry: simulating {args.odometry_scans} scans")
    drive = make_drive(args.odometry_scans, args.gaps, args.seed, work)
    return run_odometry(runner, odo_methods, drive, notes), drive


def measure_ablations(
    runner: JobRunner, args, datasets: list[dict], sets: dict, notes: list[str]
) -> tuple[dict, dict]:
    """(the ablation variants, their results) of the groups of --ablations; ({}, {}) without."""
    groups = ablation_groups(args.ablations)
    if not groups or not datasets:
        return {}, {}
    weights = parse_ablation_weights(args.ablation_weights, notes) if "learned" in groups else {}
    variants = ablation_variants(weights, groups)
    return variants, run_ablations(runner, variants, datasets, sets, notes)


def make_report(
    args,
    argv,
    date: str,
    json_path: Path,
    md_path: Path,
    load0: tuple,
    results: dict,
    notes: list[str],
    png: Path | None,
) -> dict:
    """The JSON report: the run, the machine, the measurements."""
    drive = results["drive"]
    return {
        "date": date,
        "mode": "quick" if args.quick else "full",
        "seed": args.seed,
        "json": os.path.relpath(json_path, md_path.parent),
        "argv": sys.argv[1:] if argv is None else list(argv),
        "machine": machine_info(
            executable=sys.executable, threads=args.threads, loadavg_start=load0, loadavg_end=os.getloadavg()
        ),
        "methods": results["methods"],
        "notes": notes,
        "measurement": {
            "time": "wall time of one call per pair (preprocessing included, loading "
            "excluded), first pair warmed up untimed",
            "peak_rss": "VmHWM of a fresh subprocess per method and dataset; "
            "baseline_rss = RSS after imports and loading",
        },
        "datasets": [{k: v for k, v in d.items() if k != "npz"} for d in results["datasets"]],
        "pairs": results["pairs"],
        "identity": results["identity"],
        "pooled": pooled_by_kind(results["pairs"], results["datasets"]),
        "odometry": results["odometry"],
        "drive": None
        if drive is None
        else {k: drive[k] for k in ("num_scans", "seed", "gaps", "kept", "meta")},
        "ablation_variants": results["ablation_variants"],
        "ablations": results["ablations"],
        "plot": None if png is None else str(png),
    }


if __name__ == "__main__":
    sys.exit(main())
