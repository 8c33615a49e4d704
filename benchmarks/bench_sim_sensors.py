"""Points per frame and ray-cast time per frame of every simulated sensor in every scene
(dipr_ros.sim.sequences), at one rate: the cost of the sensor-calibration sequences.

Usage: .venv/bin/python benchmarks/bench_sim_sensors.py [--rate 10] [--frames 2] [--seed 0]
       [--sensors vlp16 hdl32 ...] [--scenes street campus indoor] [--json out.json]

Each (sensor, scene) simulates ``--frames`` frames of a sequence (skewed by the motion, as the
sequences are by default) and reports the median points per frame and the median wall-clock and
process (CPU) time per frame; the scene is built once per (scene, seed) before the timing and is
not counted. Keyframe sensors include their integration and downsampling.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from dipr_ros.sim import SCENE_NAMES, SENSOR_NAMES, sensor_sequence
from dipr_ros.sim.sequences import scene_for


def measure(sensor: str, scene: str, world, rate: float, frames: int, seed: int) -> dict:
    """One sensor in one (prebuilt) scene: a sequence of ``frames`` frames, timed as a whole."""
    wall, cpu = time.perf_counter(), time.process_time()
    seq = sensor_sequence(sensor, scene, rate, num_scans=frames, seed=seed, world=world)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    points = [len(f["points"]) for f in seq.scans]
    return {
        "sensor": sensor,
        "scene": scene,
        "rate_hz": rate,
        "frames": frames,
        "points_median": float(np.median(points)),
        "wall_s_per_frame": wall / frames,
        "cpu_s_per_frame": cpu / frames,
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| sensor | scene | points / frame | ray cast s / frame (wall) | CPU s / frame |",
        "|---|---|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['sensor']} | {r['scene']} | {r['points_median']:.0f} | {r['wall_s_per_frame']:.2f} | "
            f"{r['cpu_s_per_frame']:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sensors", nargs="+", default=[s for s in SENSOR_NAMES if not s.endswith("_keyframe")])
    ap.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    load = os.getloadavg()
    rows = []
    for scene in args.scenes:
        world = scene_for(scene, args.seed)  # the default size: enough for a few frames
        for sensor in args.sensors:
            rows.append(measure(sensor, scene, world, args.rate, args.frames, args.seed))
            print(rows[-1], flush=True)
    load_after = os.getloadavg()
    print(table(rows))
    print(f"load average before {load[0]:.2f}, after {load_after[0]:.2f} ({os.cpu_count()} CPUs)")
    if args.json:
        out = {"machine": platform.node(), "load_before": load, "load_after": load_after, "rows": rows}
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
