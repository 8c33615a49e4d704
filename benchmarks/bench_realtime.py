"""Real-time front-end benchmark: DIPR's consecutive mode beside KISS-ICP and small_gicp, quiet and
beside a CPU hog, on a real 10 Hz sequence and a simulated drive; the live node; pair mode.

Usage (`make bench-realtime` sets up .venv and .venv-anchors and runs this with the repo on
PYTHONPATH; extra flags: make bench-realtime REALTIME_ARGS="--no-node"):
    PYTHONPATH=. .venv-anchors/bin/python benchmarks/bench_realtime.py [--quick] [--no-anchors]
        [--no-node] [--no-hog] [--sim-scans N] [--variants NAME ...] [--out DIR]
    .venv/bin/python benchmarks/bench_realtime.py --quick --no-anchors --no-node   # smoke run

Sequences; every method gets the same serialised PointCloud2 messages, and a frame's time
includes deserialising and decoding its message (dipr_ros.io.pointcloud2.decode):
  raw22     ../shared/data/rosbag_kitti_raw22: 22 real KITTI-raw HDL-64 scans at 10 Hz; reference
            poses from /ground_truth/velodyne_pose (an ICP chain, not GT);
  sim       a simulated 10 Hz, 10 m/s HDL-64 drive (dipr_ros.sim.lidar_drive, --sim-scans scans);
  sim_gaps  the same drive with runs of 3-5 dropped scans and a few scans replaced by the scan
            from half the drive away (jumps); accuracy and the gate check only, no CPU hog.
Methods: the DIPR variants of DIPR_VARIANTS (ScanOdometry), KISS-ICP 1.3.0 (its own
register_frame loop and defaults) and small_gicp GICP frame to frame with a constant-velocity
guess. Each run is a fresh subprocess of the interpreter that imports the method (this one,
.venv or .venv-anchors): quiet, then beside one busy-looping process (the CPU hog).
The node: register_node (consecutive, queue_size 1, sim time) fed by dipr_play at rate 1 from
raw22 over loopback DDS: scans dropped, latency stamp -> pose. Pair mode: the KITTI 00 pair
registered repeatedly against the same target (PAIR_VARIANTS).

The parts: realtime_variants (what is measured), sequences (the messages), realtime_odometry,
gate_check, pair_mode and live_node (the runs, worker and parent side), goals and
realtime_report (the checks and the RESULTS.md section); harness runs the jobs.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import tempfile
from pathlib import Path

from dipr_ros.io.reporting import write_json

from gate_check import run_gate_checks, worker_gate
from goals import goal_checks
from harness import ROOT, JobRunner, add_run_args, find_interpreters, machine_info, uptime, worker_main
from live_node import run_node, worker_node
from pair_mode import run_pair_mode, worker_pair
from realtime_odometry import method_table, run_odometry, worker_sequence
from realtime_report import md_section, write_results_section
from realtime_variants import (
    ANCHOR_THREADS,
    ANCHORS,
    DIPR_PRESET,
    DIPR_VARIANTS,
    GAP_LENGTHS,
    GATE_TOLERANCE,
    JUMP_FRACTIONS,
    NODE_PARAMS,
    NODE_VARIANTS,
    PAIR_REPEAT,
    PAIR_VARIANTS,
    QUICK,
    ROLE_MODULES,
    ROUNDS,
    SIM,
    WARMUP_FRAMES,
)
from sequences import describe, real_sequence, sim_sequences

WORKERS = {"sequence": worker_sequence, "gate": worker_gate, "pair": worker_pair, "node": worker_node}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"smoke test: {QUICK['sim_scans']} small "
        f"simulated scans, {QUICK['real_scans']} real ones, no CPU hog, no node",
    )
    p.add_argument("--no-anchors", action="store_true", help="DIPR only (no KISS-ICP / small_gicp)")
    p.add_argument("--no-node", action="store_true", help="skip the live node")
    p.add_argument("--no-hog", action="store_true", help="quiet runs only")
    p.add_argument("--sim-scans", type=int, help="scans of the simulated drive (default 200)")
    p.add_argument(
        "--variants",
        nargs="+",
        choices=list(DIPR_VARIANTS),
        help="DIPR variants to run (default all of DIPR_VARIANTS)",
    )
    p.add_argument(
        "--pair-variants",
        nargs="*",
        choices=list(PAIR_VARIANTS),
        help="pair-mode variants (default all of PAIR_VARIANTS; none: no pair mode)",
    )
    p.add_argument("--pair-repeat", type=int, help=f"pair-mode repeats (default {PAIR_REPEAT})")
    p.add_argument(
        "--rounds",
        type=int,
        help=f"rounds of the real sequence, every method once per round (default {ROUNDS})",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated drive")
    p.add_argument(
        "--data",
        type=Path,
        default=Path(os.environ.get("DIPR_SHARED_DATA", ROOT.parent / "shared" / "data")),
        help="the real data folder",
    )
    add_run_args(p, "the JSON and RESULTS.md")
    return p


def resolve(args) -> dict:
    """The sizes of this run from --quick and the flags."""
    q = args.quick
    return {
        "sim_scans": args.sim_scans or (QUICK["sim_scans"] if q else 200),
        "azimuth_steps": QUICK["azimuth_steps"] if q else None,
        "real_scans": QUICK["real_scans"] if q else None,
        "gaps": QUICK["gaps"] if q else GAP_LENGTHS,
        "jumps": QUICK["jumps"] if q else JUMP_FRACTIONS,
        "pair_repeat": args.pair_repeat or (QUICK["pair_repeat"] if q else PAIR_REPEAT),
        "warmup_frames": QUICK["warmup_frames"] if q else WARMUP_FRAMES,
        "rounds": args.rounds or (QUICK["rounds"] if q else ROUNDS),
        "hog": not (q or args.no_hog),
        "node": not (q or args.no_node),
        "variants": args.variants or list(DIPR_VARIANTS),
        "pair_variants": list(PAIR_VARIANTS) if args.pair_variants is None else args.pair_variants,
        "anchors": [] if args.no_anchors else list(ANCHORS),
    }


def output_paths(args, date: str) -> tuple[Path, Path]:
    """(json, markdown) paths."""
    if args.out:
        return args.out / f"realtime_{date}.json", args.out / "RESULTS.md"
    return ROOT / "benchmarks" / "results" / f"realtime_{date}.json", ROOT / "benchmarks" / "RESULTS.md"


def reproduce_command(argv: list[str]) -> str:
    """The command line that repeats this run from the repository root."""
    python = os.path.relpath(sys.executable, ROOT) if sys.executable.startswith(str(ROOT)) else sys.executable
    return " ".join(["PYTHONPATH=.", python, "benchmarks/bench_realtime.py"] + argv)


def worker_needs(size: dict) -> dict:
    """The worker roles this run needs (DIPR, the anchors' modules, the node) and the modules
    each role imports."""
    roles = (
        ["dipr"]
        + sorted({ANCHORS[a]["module"] for a in size["anchors"]})
        + (["node"] if size["node"] else [])
    )
    return {role: ROLE_MODULES.get(role, (role,)) for role in roles}


def measure(args, size: dict, methods: dict, pythons: dict, notes: list[str]) -> dict:
    """Every measurement of the run, one after the other: the sequences through every method,
    the gate checks, pair mode, the node."""
    with tempfile.TemporaryDirectory(prefix="bench_realtime_") as tmp:
        work = Path(tmp)
        runner = JobRunner(work, 1, args.job_timeout, script=Path(__file__))
        print("sequences: reading the bag, simulating the drive")
        real = real_sequence(args.data, size["real_scans"], work, notes)
        sequences = ([real] if real else []) + sim_sequences(
            size["sim_scans"], args.seed, size["azimuth_steps"], size["gaps"], size["jumps"], work
        )
        return {
            "sequences": [describe(s) for s in sequences],
            "odometry": run_odometry(runner, sequences, methods, pythons, size["hog"], size["rounds"]),
            "gate_check": run_gate_checks(runner, sequences, methods, pythons["dipr"]),
            "pair_mode": run_pair_mode(
                runner,
                args.data,
                size["pair_variants"],
                size["pair_repeat"],
                pythons["dipr"],
                size["hog"],
                notes,
            ),
            "node": run_node(runner, args.data, pythons["node"], size["hog"], notes)
            if pythons.get("node")
            else {},
        }


def settings(args, size: dict) -> dict:
    """What the run measured with: sizes, the variant tables, the anchors, the node, the sim."""
    return {
        **size,
        "dipr_variant_table": {v: DIPR_VARIANTS[v] for v in size["variants"]},
        "dipr_preset": DIPR_PRESET,
        "anchor_table": {a: ANCHORS[a] for a in size["anchors"]},
        "anchor_threads": ANCHOR_THREADS,
        "pair_variant_table": {v: PAIR_VARIANTS[v] for v in size["pair_variants"]},
        "node_params": NODE_PARAMS,
        "node_variant_table": NODE_VARIANTS,
        "sim": SIM,
        "seed": args.seed,
        "gate_tolerance_m_deg": list(GATE_TOLERANCE),
    }


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.worker:
        return worker_main(*args.worker, workers=WORKERS)
    size, notes = resolve(args), []
    date = str(datetime.date.today())
    json_path, md_path = output_paths(args, date)
    start = (uptime(), os.getloadavg())
    print(f"start: {start[0]}")
    pythons = find_interpreters(worker_needs(size), notes)
    if pythons["dipr"] is None:
        print("\n".join(notes), file=sys.stderr)
        return 2
    methods = method_table(
        size["variants"], [a for a in size["anchors"] if pythons[ANCHORS[a]["module"]]], size["warmup_frames"]
    )
    results = measure(args, size, methods, pythons, notes)
    for n in notes:
        print(f"note: {n}")
    report = {
        "date": date,
        "mode": "quick" if args.quick else "full",
        "command": reproduce_command(sys.argv[1:] if argv is None else list(argv)),
        "json": os.path.relpath(json_path, md_path.parent),
        "machine": machine_info(
            interpreters=pythons,
            uptime_start=start[0],
            uptime_end=uptime(),
            loadavg_start=list(start[1]),
            loadavg_end=list(os.getloadavg()),
        ),
        "settings": settings(args, size),
        "methods": {k: {kk: vv for kk, vv in m.items() if kk != "job"} for k, m in methods.items()},
        **results,
        "notes": notes,
    }
    report["goals"] = goal_checks(report)
    print(md_section(report))
    write_json(json_path, report)
    write_results_section(md_path, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
