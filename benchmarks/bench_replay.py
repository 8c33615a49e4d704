"""dipr_replay throughput on a simulated drive: pairs per second offline, with the bag I/O apart.

Usage: .venv/bin/python benchmarks/bench_replay.py [--scans 200] [--seed 0] [--rate-hz 10]
       [--speed 10] [--azimuth-steps N] [--storage sqlite3|mcap] [--json OUT]
Simulates the drive (timed separately), writes it as a bag into a temporary folder, reads it back
once without registering (I/O + CDR + PointCloud2 decode), then replays it with ground truth.
Prints a table and writes JSON (default benchmarks/results/replay_<date>.json).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from dipr_ros.io import bag as bagio
from dipr_ros.io.pointcloud2 import decode
from dipr_ros.io.reporting import write_json
from dipr_ros.sim import lidar_drive
from dipr_ros.tools import replay

ROOT = Path(__file__).resolve().parents[1]

CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"


def _dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def read_only(path: Path) -> dict:
    """Read every message, deserialise and decode the clouds: the I/O part of a replay."""
    t0 = time.perf_counter()
    n = 0
    with bagio.BagReader(path) as r:
        for m in r.messages([CLOUD]):
            decode(r.deserialize(m))
            n += 1
    wall = time.perf_counter() - t0
    return {"clouds": n, "wall_s": wall, "clouds_per_s": n / wall if wall > 0 else None}


def run(args) -> dict:
    t0 = time.perf_counter()
    drive = lidar_drive(
        seed=args.seed,
        num_scans=args.scans,
        speed_mps=args.speed,
        rate_hz=args.rate_hz,
        azimuth_steps=args.azimuth_steps,
    )
    sim_s = time.perf_counter() - t0
    points = [len(s) for s in drive["scans"]]
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        bagio.write_drive_bag(tmp / "bag", drive, args.storage)
        write_s = time.perf_counter() - t0
        size = _dir_size(tmp / "bag")
        del drive
        io = read_only(tmp / "bag")
        opts = replay.ReplayOptions(
            bag=tmp / "bag",
            topic=CLOUD,
            out=tmp / "out",
            gt_topic=GT,
            storage=args.storage,
            progress=not args.no_progress,
            plot=False,
        )
        t0 = time.perf_counter()
        summary = replay.replay(opts)
        replay_s = time.perf_counter() - t0
    m = summary["metrics"] or {}
    rate = summary["rate"]
    per_pair = [r["processing_s"] for r in summary["pairs"]]
    return {
        "date": datetime.date.today().isoformat(),
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "drive": {
            "scans": args.scans,
            "seed": args.seed,
            "rate_hz": args.rate_hz,
            "speed_mps": args.speed,
            "azimuth_steps": args.azimuth_steps,
            "median_points": float(np.median(points)),
        },
        "sim_s": sim_s,
        "bag": {"storage": args.storage, "write_s": write_s, "bytes": size},
        "read_decode_only": io,
        "replay": {
            "wall_s": replay_s,
            "loop_wall_s": rate["wall_s"],
            "pairs": summary["counts"]["pairs"],
            "pairs_per_s": rate["pairs_per_s"],
            "scans_per_s": rate["scans_per_s"],
            "bag_duration_s": rate["bag_duration_s"],
            "realtime_factor": rate["realtime_factor"],
            "median_pair_s": float(np.median(per_pair)) if per_pair else None,
            "p90_pair_s": float(np.percentile(per_pair, 90)) if per_pair else None,
            "exit_stages": summary["exit_stages"],
            "stage_median_s": {k: v["median"] for k, v in summary["stage_time_s"].items() if v.get("n")},
            "status": summary["status"],
            "registered": summary["counts"]["registered"],
            "failed": summary["counts"]["failed"],
        },
        "accuracy": {
            "rr": m.get("rr"),
            "median_rre_deg": (m.get("rre_deg") or {}).get("median"),
            "median_rte_m": (m.get("rte_m") or {}).get("median"),
            "ate_rmse_m": (m.get("ate_m") or {}).get("rmse"),
            "rpe_trans_rmse_m": ((m.get("rpe") or {}).get("translation_m") or {}).get("rmse"),
            "rpe_rot_rmse_deg": ((m.get("rpe") or {}).get("rotation_deg") or {}).get("rmse"),
        },
    }


def format_table(r: dict) -> str:
    d, rp, a, io = r["drive"], r["replay"], r["accuracy"], r["read_decode_only"]
    fmt = lambda v, f: "-" if v is None else format(v, f)
    rows = [
        (
            "drive",
            f"{d['scans']} scans, {d['rate_hz']:g} Hz, {d['speed_mps']:g} m/s, "
            f"{d['median_points']:.0f} points per scan",
        ),
        ("simulation", f"{r['sim_s']:.1f} s (not part of the replay)"),
        (
            "bag",
            f"{r['bag']['storage']}, {r['bag']['bytes'] / 1e6:.0f} MB, written in "
            f"{r['bag']['write_s']:.1f} s",
        ),
        (
            "read + decode only",
            f"{io['clouds']} clouds in {io['wall_s']:.2f} s = {fmt(io['clouds_per_s'], '.0f')} clouds/s",
        ),
        (
            "replay",
            f"{rp['pairs']} pairs in {rp['loop_wall_s']:.1f} s = "
            f"{fmt(rp['pairs_per_s'], '.2f')} pairs/s ({fmt(rp['realtime_factor'], '.2f')}x "
            f"real time; {rp['bag_duration_s']:.1f} s of bag)",
        ),
        ("per pair", f"median {fmt(rp['median_pair_s'], '.3f')} s, p90 {fmt(rp['p90_pair_s'], '.3f')} s"),
        ("stages (median s)", ", ".join(f"{k} {v:.3f}" for k, v in rp["stage_median_s"].items())),
        ("exit stages", str(rp["exit_stages"])),
        (
            "accuracy",
            f"RR {fmt(None if a['rr'] is None else 100 * a['rr'], '.1f')} %, median RRE "
            f"{fmt(a['median_rre_deg'], '.3f')} deg / RTE {fmt(a['median_rte_m'], '.3f')} m, "
            f"ATE {fmt(a['ate_rmse_m'], '.3f')} m, RPE {fmt(a['rpe_trans_rmse_m'], '.3f')} m"
            f" / {fmt(a['rpe_rot_rmse_deg'], '.3f')} deg",
        ),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}s}  {v}" for k, v in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scans", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--speed", type=float, default=10.0)
    p.add_argument(
        "--azimuth-steps", type=int, default=None, help="columns per sweep (default: the HDL-64 model's 2000)"
    )
    p.add_argument("--storage", choices=bagio.STORAGES, default="sqlite3")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--json", type=Path, default=ROOT / "benchmarks" / "results" / f"replay_{datetime.date.today()}.json"
    )
    args = p.parse_args(argv)
    result = run(args)
    print(format_table(result))
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
