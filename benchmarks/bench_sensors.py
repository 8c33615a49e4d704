"""Every LiDAR: DIPR's consecutive mode beside KISS-ICP per sensor model x scene x rate, and on the
real recordings and their variants.

Usage (from the repository root; KISS-ICP lives in .venv-anchors, `make bench-realtime` sets it up):
    PYTHONPATH=. .venv-anchors/bin/python benchmarks/bench_sensors.py [--sensors NAME ...]
        [--scenes street campus indoor] [--rates 10] [--scans 40] [--no-real] [--hog]
        [--quick] [--out DIR]

Sequences (every method gets the same serialised PointCloud2 messages):
  simulated  dipr_ros.sim.sensor_sequence(sensor, scene, rate): ray-cast frames along the scene's
             route (a car at 10 m/s on the street, 5 m/s on the campus, 1.5 m/s indoors), as
             motion-compensated sweeps (deskewed: no method deskews here), ground truth exact;
  real       ../shared/data/rosbag_kitti_raw22 (22 real HDL-64 scans, 10 Hz) and variants of it
             (dipr_ros.sim.real_variants: a VLP-16-like ring subset, the 70 deg front wedge,
             keyframe clouds of 3-5k points, half the rate); rosbag_livox_hku2 (keyframe clouds of
             a solid-state LiDAR); reference poses, not ground truth.
Methods: DIPR with its defaults (ScanOdometry, preset kitti, 1 thread); KISS-ICP 1.3.0 with its
defaults (max_range 100 m, voxel = max_range / 100) and with max_range set to the scene as a user
would (the 99th percentile of the first frame's ranges, rounded up to 5 m). Each run is a fresh
subprocess; with --hog the DIPR and KISS-ICP runs of the 10 Hz sequences are repeated beside one
busy-looping process.

Per row: RR (consecutive steps registered and within the KITTI rule: RRE < 5 deg, RTE < 2 m),
refused (steps DIPR did not register), false accepts (registered steps outside the rule), RPE
(median frame-to-frame error), ATE (SE(3)-aligned), median frame time, and DIPR's re-anchors
("tracking lost") where the front-end reports them. Writes benchmarks/results/sensors_<date>.json
and the "Sensors" section of RESULTS.md, with the `uptime` load of every run.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from dipr_ros.io.reporting import write_json

from harness import (
    ROOT,
    JobRunner,
    add_run_args,
    conditions,
    find_interpreters,
    machine_info,
    run_job,
    uptime,
    worker_main,
)
from realtime_odometry import pooled, score_run, worker_sequence
from results_md import fmt, md_table, replace_section
from scoring import percentile
from sequences import encode_cdr, sequence, write_sequence

HEADING = "## Sensors (bench_sensors.py)"
DATA = ROOT.parent / "shared" / "data"
SCAN_TOPIC, POSE_TOPIC = "/velodyne_points", "/ground_truth/velodyne_pose"
REAL = {  # bag -> (lasers in its scan order or None: no rings, the variants of it measured)
    "rosbag_kitti_raw22": (64, ("full", "vlp16_like", "front_wedge_70", "keyframe", "rate_half")),
    "rosbag_livox_hku2": (None, ("full",)),
}
LIVOX_SCANS = 80  # of the 266 keyframe clouds
WARMUP_FRAMES = 3
QUICK = {"sensors": ["hdl64", "livox_avia"], "scenes": ["street"], "rates": [10.0], "scans": 12}
ROLE_MODULES = {"dipr": ("torch", "dipr_ros"), "kiss_icp": ("kiss_icp",)}


# =============================================================================================
# the sequences


def scene_range(points: np.ndarray, step: float = 5.0) -> float:
    """What a user sets KISS-ICP's max_range to for a scene: the 99th percentile of a frame's
    ranges, rounded up to `step` m."""
    r = np.linalg.norm(np.asarray(points, np.float64), axis=1)
    return float(step * math.ceil(np.percentile(r, 99) / step))


def describe_frames(name: str, label: str, seq, cache: Path, kind: str) -> dict:
    """The descriptor of a SensorSequence's frames as the messages every method reads."""
    stamps = [int(round(float(s) * 1e9)) for s in seq.stamps]
    messages = [encode_cdr(t, f["points"], f.get("intensity")) for t, f in zip(stamps, seq.scans)]
    points = [len(f["points"]) for f in seq.scans]
    safe = name.replace("/", "_")
    out = sequence(name, label, write_sequence(cache, safe, messages), seq.poses, range(len(seq)), seq.poses)
    out.update(
        kind=kind,
        points_median=percentile(points, 50),
        rate_hz=float(seq.rate_hz),
        max_range_m=scene_range(seq.scans[0]["points"]),
    )
    return out


def sim_sequences(sensors, scenes, rates, scans: int, seed: int, cache: Path) -> list[dict]:
    """Every (sensor, scene, rate) of the simulation, each scene built once per seed."""
    from dipr_ros.sim.sequences import SPEED_MPS, scene_for, sensor_sequence

    out = []
    for scene in scenes:
        world = scene_for(scene, seed, SPEED_MPS[scene] * (scans + 8) / min(rates))
        for sensor in sensors:
            for rate in rates:
                seq = sensor_sequence(
                    sensor, scene, rate, num_scans=scans, seed=seed, deskewed=True, world=world
                )
                label = f"simulated {sensor}, {scene}, {rate:g} Hz, {seq.speed_mps:g} m/s"
                out.append(describe_frames(seq.name, label, seq, cache, "simulated"))
                print(f"  {seq.name}: {len(seq)} frames, {out[-1]['points_median']:.0f} points")
    return out


def real_sequences(data: Path, cache: Path, notes: list[str], max_scans: int | None = None) -> list[dict]:
    """The real recordings and their variants (skipped, with a note, where a bag is absent)."""
    from dipr_ros.sim.real_variants import real_sequence

    out = []
    for bag, (lasers, variants) in REAL.items():
        path = data / bag
        if not path.is_dir():
            notes.append(f"{bag} skipped: {path} not found")
            continue
        limit = LIVOX_SCANS if "livox" in bag else None
        limit = min(limit or max_scans or 10**9, max_scans or 10**9)
        for v in variants:
            seq = real_sequence(path, v, SCAN_TOPIC, POSE_TOPIC, num_rings=lasers, max_scans=limit)
            label = f"real {bag} ({v}), {len(seq)} frames at {seq.rate_hz:.1f} Hz (reference poses)"
            out.append(describe_frames(seq.name, label, seq, cache, "real"))
            print(f"  {seq.name}: {len(seq)} frames, {out[-1]['points_median']:.0f} points")
    return out


# =============================================================================================
# the methods


def method_table(seq: dict) -> dict:
    """name -> (label, role, job) of the methods run on `seq`."""
    return {
        "dipr": {
            "label": "DIPR defaults",
            "role": "dipr",
            "threads": 1,
            "job": {"method": "dipr_fpfh", "preset": "kitti", "overrides": {}, "odometry": {}},
        },
        "kiss_icp": {
            "label": "KISS-ICP defaults",
            "role": "kiss_icp",
            "threads": os.cpu_count() or 1,
            "job": {"method": "kiss_icp"},
        },
        "kiss_icp_range": {
            "label": f"KISS-ICP, max_range {seq['max_range_m']:g} m",
            "role": "kiss_icp",
            "threads": os.cpu_count() or 1,
            "job": {"method": "kiss_icp", "max_range": seq["max_range_m"]},
        },
    }


def run_all(runner, sequences: list[dict], pythons: dict, hog: bool) -> dict:
    """{sequence: {method: {condition: scored run}}}; the hog runs only for the 10 Hz sequences."""
    out = {}
    for seq in sequences:
        runs = {}
        for name, m in method_table(seq).items():
            if pythons.get(m["role"]) is None:
                continue
            ten_hz = round(seq["rate_hz"]) == 10  # a recording's rate is its stamps' (9.99 Hz ...)
            for cond in conditions(hog and ten_hz and name != "kiss_icp_range"):
                job = dict(m["job"], task="sequence", npz=seq["npz"], warmup_frames=WARMUP_FRAMES)
                res = run_job(
                    runner,
                    job,
                    f"{seq['name']}: {m['label']}",
                    pythons[m["role"]],
                    m["threads"],
                    cond == "hog",
                )
                runs.setdefault(name, {})[cond] = score_run(pooled([res]), seq)
        out[seq["name"]] = runs
    return out


# =============================================================================================
# the rows


def row_of(seq: dict, run: dict) -> dict:
    """The table's figures of one method's quiet run over one sequence."""
    if "error" in run:
        return {"error": run["error"]}
    acc, frames = run["accuracy"], run["frames"]
    steps = acc["steps"]
    refused = steps - sum(f["registered"] for f in frames[1:])
    failed = set(acc["failed_steps"])
    false_accepts = sum(1 for a in failed if frames[a]["registered"])
    return {
        "steps": steps,
        "rr": acc["steps_ok"] / steps if steps else None,
        "refused": refused,
        "false_accepts": false_accepts,
        "rpe_t_cm": 100.0 * acc["rpe_t_median_m"],
        "rpe_r_deg": acc["rpe_r_median_deg"],
        "ate_m": acc["ate_m"]["rmse"],
        "frame_ms": 1000.0 * run["timing"]["frame_median_s"],
        "tracking_lost": sum(1 for f in frames if f.get("recovery") == "reanchor"),
        "load_before": run["timing"]["loadavg_before"],
    }


def rows(sequences: list[dict], runs: dict) -> list[dict]:
    """One row per sequence and method (quiet), with DIPR's ratios to KISS-ICP and hog / quiet."""
    out = []
    for seq in sequences:
        by_method = runs.get(seq["name"], {})
        kiss = by_method.get("kiss_icp", {}).get("quiet")
        kiss_row = row_of(seq, kiss) if kiss else None
        for name, by_cond in by_method.items():
            r = row_of(seq, by_cond["quiet"])
            r.update(sequence=seq["name"], method=name, points=seq["points_median"], kind=seq["kind"])
            hog = by_cond.get("hog")
            if hog and "error" not in hog and "error" not in r:
                r["hog_over_quiet"] = 1000.0 * hog["timing"]["frame_median_s"] / r["frame_ms"]
            if kiss_row and "error" not in kiss_row and "error" not in r and name != "kiss_icp":
                r["time_over_kiss"] = r["frame_ms"] / kiss_row["frame_ms"]
                r["rpe_over_kiss"] = r["rpe_t_cm"] / max(kiss_row["rpe_t_cm"], 1e-9)
            out.append(r)
    return out


def table(report: dict) -> list[str]:
    cols = [
        "sequence",
        "points",
        "method",
        "RR",
        "refused",
        "false accepts",
        "RPE cm / deg",
        "ATE m",
        "frame ms",
        "x KISS time",
        "hog / quiet",
        "tracking lost",
    ]
    body = []
    for r in report["rows"]:
        if "error" in r:
            body.append([r["sequence"], "", r["method"], f"error: {r['error'][:80]}"] + [""] * 8)
            continue
        body.append(
            [
                f"`{r['sequence']}`",
                f"{r['points']:.0f}",
                r["method"],
                f"{100 * r['rr']:.0f} %" if r["rr"] is not None else "-",
                f"{r['refused']}/{r['steps']}" if r["method"] == "dipr" else "-",
                str(r["false_accepts"]),
                f"{r['rpe_t_cm']:.1f} / {r['rpe_r_deg']:.2f}",
                fmt(r["ate_m"], ".3f"),
                f"{r['frame_ms']:.0f}",
                fmt(r.get("time_over_kiss"), ".2f"),
                fmt(r.get("hog_over_quiet"), ".2f"),
                str(r["tracking_lost"]) if r["method"] == "dipr" else "-",
            ]
        )
    return md_table(cols, body)


def section(report: dict) -> str:
    m = report["machine"]
    lines = [
        HEADING,
        "",
        f"Generated by `benchmarks/bench_sensors.py` on {report['date']} ({report['command']}); rows in "
        f"`{report['json']}`. Load (`uptime`) at the start: {m['uptime_start']}; at the end: "
        f"{m['uptime_end']}. Every DIPR run with its defaults (preset kitti); KISS-ICP 1.3.0 with its "
        "own, and with max_range set to the scene. RR: consecutive steps registered within the KITTI "
        "rule (5 deg, 2 m); refused: steps DIPR did not register; false accepts: registered steps "
        "outside the rule; RPE: median frame-to-frame error; frame ms: median per frame, quiet; "
        "hog / quiet: the same beside one busy-looping process.",
        "",
        *table(report),
        *[f"- {n}" for n in report["notes"]],
    ]
    return "\n".join(lines) + "\n"


# =============================================================================================
# main


def build_parser() -> argparse.ArgumentParser:
    """The options (sensor, scene and rate names are checked in main: a worker never imports the
    simulation)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sensors", nargs="+", metavar="NAME", help="simulated sensors (default: all of them)")
    p.add_argument("--scenes", nargs="+", default=["street", "campus", "indoor"], metavar="NAME")
    p.add_argument("--rates", nargs="+", type=float, default=[10.0], help="frame rates in Hz (default 10)")
    p.add_argument("--scans", type=int, default=40, help="frames per simulated sequence (default 40)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-real", dest="real", action="store_false", help="leave out the real recordings")
    p.add_argument("--hog", action="store_true", help="repeat the 10 Hz runs beside a CPU hog")
    p.add_argument("--quick", action="store_true", help=f"a smoke run: {QUICK}")
    p.add_argument("--data", type=Path, default=DATA)
    add_run_args(p, "sensors_<date>.json")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.worker:
        return worker_main(*args.worker, workers={"sequence": worker_sequence})
    from dipr_ros.sim.sensors import SENSOR_NAMES
    from dipr_ros.sim.sequences import SCENE_NAMES

    for given, known, what in (
        (args.sensors or [], SENSOR_NAMES, "sensor"),
        (args.scenes, SCENE_NAMES, "scene"),
    ):
        unknown = sorted(set(given) - set(known))
        if unknown:
            print(f"unknown {what} {unknown[0]!r}; choose from {', '.join(known)}", file=sys.stderr)
            return 2
    if args.quick:
        args.sensors, args.scenes, args.rates, args.scans = (
            QUICK[k] for k in ("sensors", "scenes", "rates", "scans")
        )
    sensors = args.sensors or list(SENSOR_NAMES)
    date = str(datetime.date.today())
    out_dir = args.out or ROOT / "benchmarks" / "results"
    json_path = out_dir / f"sensors_{date}{'_quick' if args.quick else ''}.json"
    md_path = (args.out / "RESULTS.md") if args.out else ROOT / "benchmarks" / "RESULTS.md"
    notes: list[str] = []
    start = (uptime(), os.getloadavg())
    print(f"start: {start[0]}")
    pythons = find_interpreters(ROLE_MODULES, notes)
    if pythons["dipr"] is None:
        print("\n".join(notes), file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench_sensors_") as tmp:
        work = Path(tmp)
        print("sequences:")
        seqs = sim_sequences(sensors, args.scenes, args.rates, args.scans, args.seed, work)
        if args.real:
            seqs += real_sequences(args.data, work, notes, args.scans if args.quick else None)
        runs = run_all(JobRunner(work, 1, args.job_timeout, script=Path(__file__)), seqs, pythons, args.hog)
    report = {
        "date": date,
        "command": " ".join(
            ["PYTHONPATH=.", os.path.relpath(sys.executable, ROOT), "benchmarks/bench_sensors.py"]
            + (sys.argv[1:] if argv is None else list(argv))
        ),
        "json": os.path.relpath(json_path, md_path.parent),
        "machine": machine_info(
            interpreters=pythons,
            uptime_start=start[0],
            uptime_end=uptime(),
            loadavg_start=list(start[1]),
            loadavg_end=list(os.getloadavg()),
        ),
        "sequences": [
            {k: v for k, v in s.items() if k not in ("slot_poses", "frame_poses", "npz")} for s in seqs
        ],
        "runs": runs,
        "notes": notes,
    }
    report["rows"] = rows(seqs, runs)
    text = section(report)
    print(text)
    write_json(json_path, report)
    old = md_path.read_text() if md_path.is_file() else ""
    md_path.write_text(replace_section(old, HEADING, text))
    print(f"wrote {json_path} and {md_path} ({HEADING})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
