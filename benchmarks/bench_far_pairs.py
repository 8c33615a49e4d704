"""Pair mode at growing separation (relocalisation, loop closure): registration rate, false accepts,
pose precision and time per pair by separation bucket, DIPR (defaults of the kitti preset) against
Open3D FPFH + RANSAC and small_gicp from identity (the no-global baseline), in one run.

Usage: .venv/bin/python benchmarks/bench_far_pairs.py [--quick] [--seeds 0 1] [--sensors hdl64 os1_64]
       [--per-bucket 4] [--o3d-iterations 4000000] [--methods dipr dipr_unrefined o3d_ransac small_gicp]
       [--data ../shared/data] [--out DIR] [--no-results-md]

Pair sets (dipr_ros.sim.far_pairs), buckets 5 / 10 / 15 / 20 / 30 m (+- 1 m):
- ``sim_<sensor>``: frames of simulated street drives (2 Hz, 5 m apart, cast from still poses);
- ``sim_<sensor>_opposite``: the target frame against the place of a later frame seen the other way;
- ``raw22``: the real 10 Hz KITTI-raw drive of ../shared/data/rosbag_kitti_raw22 (up to 16.8 m;
  reference poses from a careful ICP chain, not GT);
- negatives: frames of two different simulated streets, and the real raw22 scans against the
  real KITTI 00 scans (other streets): every accepted result is a false accept.

A pair is right when RRE < 5 deg and RTE < 2 m (KITTI). DIPR's RR counts accepted right results
(success=True); Open3D and small_gicp return a transform for every pair, so theirs counts every
right one. Precision: DIPR's accepted right poses against a verification ICP (point-to-plane,
0.2 m voxels, from the ground truth, the pairs where it converges within 0.5 m / 1 deg of it),
with the default final refinement and without it. Each method runs in a fresh worker process
(Open3D and small_gicp from the interpreter that imports them: .venv-anchors). Writes
far_pairs_<date>.json and the RESULTS.md section "Far pairs (bench_far_pairs.py)".
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from harness import JobRunner, add_run_args, find_interpreters, machine_info, uptime, worker_main
from methods import anchor_params, pairs_worker
from pair_sets import write_pairs_npz
from results_md import fmt, md_table, pct, replace_section

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Far pairs (bench_far_pairs.py)"
METHODS = ("dipr", "dipr_unrefined", "o3d_ransac", "small_gicp")
ANCHOR_MODULES = {"o3d_ransac": ["open3d"], "small_gicp": ["small_gicp"]}
VERIFY = {"voxel": 0.2, "normal_radius": 0.8, "distance": 1.0, "iterations": 60}
VERIFIED = (0.5, 1.0)  # m, deg: a verification ICP this close to the ground truth verifies the pair


# =============================================================================================
# pair sets


def sim_sets(sensors: list[str], seeds: list[int], per_bucket: int, seconds: float) -> dict:
    """{set name: {bucket: [PairSample]}} and the negatives of the simulated drives."""
    from dipr_ros.sim import negative_pairs, opposite_pairs, sensor_sequence, separation_pairs

    sets, negatives = {}, []
    for sensor in sensors:
        seqs = [  # named by seed too: the pair ids stay unique
            dataclasses.replace(seq, name=f"{seq.name}/seed{s}")
            for s, seq in (
                (s, sensor_sequence(sensor, "street", 2.0, seconds=seconds, seed=s, deskewed=True))
                for s in seeds
            )
        ]
        for name, make in (("", separation_pairs), ("_opposite", opposite_pairs)):
            merged: dict = {}
            for seq in seqs:
                for b, pairs in make(seq, per_bucket=per_bucket).items():
                    merged.setdefault(b, []).extend(pairs)
            sets[f"sim_{sensor}{name}"] = merged
        for a, b in zip(seqs, seqs[1:] + seqs[:1]):
            if a is not b:
                negatives += negative_pairs(a, b, per_bucket)
    return sets, negatives


def real_sets(data: Path, per_bucket: int, notes: list[str]) -> tuple[dict, list]:
    """The raw22 drive's pairs by bucket, and raw22 against KITTI 00 as negatives."""
    from dipr_ros.io.pairs import PairSample
    from dipr_ros.sim import separation_pairs
    from dipr_ros.sim.real_variants import real_sequence
    from dipr_ros.tools.datasets import read_pairs

    bag, kitti = data / "rosbag_kitti_raw22", data / "lidar_kitti00_f0_f1" / "pairs.json"
    if not bag.is_dir():
        notes.append(f"real pairs skipped: {bag} not found")
        return {}, []
    seq = real_sequence(bag, "full")
    sets = {"raw22": separation_pairs(seq, per_bucket=per_bucket)}
    negatives = []
    if kitti.is_file():
        other = read_pairs(kitti)[0]
        picks = np.linspace(0, len(seq) - 1, per_bucket).round().astype(int)
        for k, i in enumerate(picks):
            cloud = other.source if k % 2 else other.target
            negatives.append(
                PairSample(
                    "raw22|kitti00",
                    f"raw22:{i}|kitti00:{k % 2}",
                    "KITTI",
                    "lidar",
                    cloud,
                    seq.points[i],
                    None,
                )
            )
    return sets, negatives


# =============================================================================================
# parent side


def run_method(runner, method: str, python: str, npz: str, o3d_iterations: int, seed: int) -> dict:
    params = dict(anchor_params("lidar", 1.0), ransac_iterations=o3d_iterations)
    job = {"task": "pairs", "method": method, "npz": npz, "params": params, "seed": seed, "preset": "kitti"}
    if method == "dipr_unrefined":
        job["overrides"] = {"pipeline.refine": "none"}
    return runner(job, method, python=python)


def verification(sample) -> np.ndarray | None:
    """A careful point-to-plane ICP of the pair from its ground truth, or None when it moves
    farther than VERIFIED from it (the pair cannot be verified)."""
    from dipr_ros.core.config import ICPConfig
    from dipr_ros.core.geometry import relative_rotation_error, relative_translation_error
    from dipr_ros.core.refine import point_to_plane_icp

    cfg = ICPConfig(
        voxel_size=VERIFY["voxel"],
        normal_radius=VERIFY["normal_radius"],
        max_correspondence_distance=VERIFY["distance"],
        max_iterations=VERIFY["iterations"],
    )
    G = sample.T_target_source
    T = point_to_plane_icp(sample.source.astype(np.float64), sample.target.astype(np.float64), G, cfg)
    ok = relative_translation_error(T, G) < VERIFIED[0] and relative_rotation_error(T, G) < VERIFIED[1]
    return T if ok else None


def score(samples, rows: list[dict], verified: dict) -> list[dict]:
    from dipr_ros.core.geometry import relative_rotation_error, relative_translation_error

    out = []
    for s, r in zip(samples, rows):
        T = np.asarray(r["T"])
        row = {"id": s.id, "registered": r["registered"], "time_s": r["time_s"], "info": r.get("info", {})}
        if s.T_target_source is None:
            row.update(negative=True, right=False)
        else:
            rre, rte = (
                relative_rotation_error(T, s.T_target_source),
                relative_translation_error(T, s.T_target_source),
            )
            row.update(negative=False, rre_deg=rre, rte_m=rte, right=bool(rre < 5.0 and rte < 2.0))
            V = verified.get(s.id)
            if V is not None and row["right"] and r["registered"]:
                row["vs_verified_cm"] = 100.0 * relative_translation_error(T, V)
                row["vs_verified_deg"] = relative_rotation_error(T, V)
        if r.get("error"):
            row["error"] = r["error"]
        out.append(row)
    return out


def summary(rows: list[dict], accepts: bool) -> dict:
    """RR (right and, for DIPR, accepted), false accepts, precision and time of a bucket."""
    pos = [r for r in rows if not r["negative"]]
    neg = [r for r in rows if r["negative"]]
    got = [r for r in pos if r["right"] and (r["registered"] or not accepts)]
    wrong = [r for r in pos if r["registered"] and not r["right"]] if accepts else []
    prec = [r for r in pos if "vs_verified_cm" in r]
    t = [r["time_s"] for r in rows]
    return {
        "n": len(pos),
        "negatives": len(neg),
        "right": len(got),
        "rr": len(got) / len(pos) if pos else None,
        "right_any": sum(r["right"] for r in pos),
        "wrong_accepted": len(wrong),
        "negatives_accepted": sum(r["registered"] for r in neg) if accepts else None,
        "verified": len(prec),
        "precision_cm_median": float(np.median([r["vs_verified_cm"] for r in prec])) if prec else None,
        "precision_cm_max": float(np.max([r["vs_verified_cm"] for r in prec])) if prec else None,
        "precision_deg_max": float(np.max([r["vs_verified_deg"] for r in prec])) if prec else None,
        "time_s_median": float(np.median(t)) if t else None,
    }


def report(res: dict) -> str:
    lines = [
        SECTION,
        "",
        f"`benchmarks/bench_far_pairs.py`, {res['date']}: {res['uptime']}; kitti preset defaults; "
        f"Open3D FPFH + RANSAC {res['o3d_iterations']:,} iterations (0.999); small_gicp from identity. "
        "RR: right (RRE < 5 deg, RTE < 2 m) and, for DIPR, accepted. Precision: accepted right poses "
        "against a verification ICP from the ground truth (max over the bucket).",
        "",
    ]
    cols = ["set", "separation", "pairs"]
    for m in res["methods"]:
        cols += [f"{m} RR"]
    cols += ["DIPR wrong accepted", "DIPR precision (cm / deg, max)", "unrefined precision"]
    cols += [f"{m} s / pair" for m in res["methods"]]
    rows = []
    for name, buckets in res["summary"].items():
        for b, by_method in buckets.items():
            first = next(iter(by_method.values()))
            row = [name, b, str(first["n"] or first["negatives"])]
            for m in res["methods"]:
                s = by_method.get(m, {})
                if b == "negatives":
                    row.append(
                        f"{s.get('negatives_accepted')} accepted"
                        if s.get("negatives_accepted") is not None
                        else "-"
                    )
                else:
                    row.append(f"{pct(s.get('rr'))} ({s.get('right', '-')})" if s else "-")
            d, u = by_method.get("dipr", {}), by_method.get("dipr_unrefined", {})
            row.append(str(d.get("wrong_accepted", "-")) if b != "negatives" else "-")
            for s in (d, u):
                row.append(
                    f"{fmt(s.get('precision_cm_max'), '.1f')} / {fmt(s.get('precision_deg_max'), '.2f')}"
                    if s.get("verified")
                    else "-"
                )
            row += [fmt(by_method.get(m, {}).get("time_s_median"), ".3f") for m in res["methods"]]
            rows.append(row)
    return "\n".join(lines + md_table(cols, rows))


def parent_main(args) -> int:
    notes: list[str] = []
    seeds = [0] if args.quick else args.seeds
    sensors = ["hdl64"] if args.quick else args.sensors
    per = 2 if args.quick else args.per_bucket
    print(f"building pair sets ({sensors}, seeds {seeds}, {per} per bucket and seed) ...", flush=True)
    sets, negatives = sim_sets(sensors, seeds, per, args.seconds)
    real, real_neg = real_sets(args.data, 2 * per, notes)
    sets.update(real)
    groups = {
        name: {f"{b:g} m": pairs for b, pairs in buckets.items() if pairs} for name, buckets in sets.items()
    }
    groups["negatives"] = {"negatives": negatives + real_neg}
    flat = [(name, b, s) for name, buckets in groups.items() for b, pairs in buckets.items() for s in pairs]
    if len({s.id for _, _, s in flat}) != len(flat):
        raise RuntimeError("pair ids repeat: the verification of one pair would score another")
    print(f"{len(flat)} pairs; verification ICP ...", flush=True)
    verified = {s.id: verification(s) for _, _, s in flat if s.T_target_source is not None}
    need = {m: ANCHOR_MODULES.get(m, ["dipr_ros"]) for m in args.methods}
    pythons = find_interpreters(need, notes)
    out_dir = args.out or ROOT / "benchmarks" / "results"
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        npz = str(write_pairs_npz(Path(tmp) / "far_pairs.npz", [s for _, _, s in flat]))
        runner = JobRunner(Path(tmp), 1, args.job_timeout, Path(__file__))
        results = {}
        for m in args.methods:
            if pythons.get(m) is None:
                continue
            res = run_method(runner, m, pythons[m], npz, args.o3d_iterations, args.seed)
            if "error" in res:
                notes.append(f"{m}: {res['error']}")
                continue
            results[m] = res
    methods = [m for m in args.methods if m in results]
    summ: dict = {}
    scored = {m: score([s for _, _, s in flat], results[m]["rows"], verified) for m in methods}
    for name, buckets in groups.items():
        summ[name] = {}
        for b in buckets:
            idx = [k for k, (n, bb, _) in enumerate(flat) if n == name and bb == b]
            summ[name][b] = {m: summary([scored[m][k] for k in idx], m.startswith("dipr")) for m in methods}
    res = {
        "date": dt.date.today().isoformat(),
        "uptime": uptime(),
        "machine": machine_info(threads=1),
        "o3d_iterations": args.o3d_iterations,
        "methods": methods,
        "versions": {m: results[m].get("versions", {}) for m in methods},
        "summary": summ,
        "pairs": {m: scored[m] for m in methods},
        "pair_sets": [[n, b, s.id] for n, b, s in flat],
        "verified": sum(v is not None for v in verified.values()),
        "notes": notes,
    }
    text = report(res)
    print(text)
    for n in notes:
        print("note:", n)
    path = out_dir / f"far_pairs_{res['date']}{'_quick' if args.quick else ''}.json"
    path.write_text(json.dumps(res, indent=1))
    print(f"wrote {path}")
    if not args.no_results_md and not args.quick:
        md = ROOT / "benchmarks" / "RESULTS.md"
        md.write_text(replace_section(md.read_text(), SECTION, text))
        print(f"updated {md} ({SECTION})")
    return 0


# =============================================================================================
# worker side


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="hdl64, one seed, 2 pairs per bucket")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--sensors", nargs="+", default=["hdl64", "os1_64"])
    p.add_argument("--per-bucket", type=int, default=4, help="pairs per bucket and seed (real: twice)")
    p.add_argument("--seconds", type=float, default=8.0, help="length of each simulated drive (s at 10 m/s)")
    p.add_argument("--o3d-iterations", type=int, default=4_000_000)
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--seed", type=int, default=0, help="Open3D's RANSAC seed")
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    p.add_argument("--no-results-md", action="store_true")
    add_run_args(p, "far_pairs_<date>.json")
    args = p.parse_args(argv)
    if args.worker:
        return worker_main(*args.worker, {"pairs": pairs_worker})
    return parent_main(args)


if __name__ == "__main__":
    sys.exit(main())
