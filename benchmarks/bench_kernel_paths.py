"""What the CPU kernel path changes: the poses of the real dev data and the time per frame / pair,
on every path of kernel_paths.KERNEL_PATHS (what other CPUs run by themselves, forced on this one).

Every path runs the same work (the dev pairs, the real 10 Hz bag through ScanOdometry) in its own
process; the paths take turns in `--rounds` rounds (a slow spell of the shared machine falls on
every path), quiet and, unless --no-hog, beside one busy-looping process. Pose differences are
against the `native` path of the same round; times are the medians pooled over the rounds, wall
clock and the process's CPU time (what a path costs, less hit by other processes on a shared
machine than the wall clock).

    .venv/bin/python benchmarks/bench_kernel_paths.py [--rounds 3] [--no-hog] [--out DIR]

writes results/kernel_paths_<date>.json and the "CPU kernel paths" section of RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from dipr_ros.core.geometry import relative_rotation_error, relative_translation_error

from harness import conditions, cpu_hog, machine_info, uptime
from kernel_paths import KERNEL_PATHS, run_on_path
from results_md import fmt, md_table, replace_section

HERE = Path(__file__).resolve().parent
HEADING = "## CPU kernel paths (bench_kernel_paths.py)"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--paths", nargs="+", default=list(KERNEL_PATHS), choices=list(KERNEL_PATHS))
    p.add_argument("--no-hog", action="store_true", help="quiet runs only")
    p.add_argument("--out", type=Path, help="folder for the JSON and RESULTS.md (default: benchmarks/)")
    args = p.parse_args(argv)
    paths = ["native"] + [n for n in args.paths if n != "native"]
    start = uptime()
    runs = measure(paths, args.rounds, conditions(not args.no_hog))
    report = {
        "date": datetime.date.today().isoformat(),
        "machine": machine_info(uptime_start=start, uptime_end=uptime(), cpu=cpu_model()),
        "paths": {n: KERNEL_PATHS[n] for n in paths},
        "summary": summarise(runs, paths),
        "runs": runs,
    }
    out = args.out or HERE
    (out / "results").mkdir(parents=True, exist_ok=True)
    json_path = out / "results" / f"kernel_paths_{report['date']}.json"
    json_path.write_text(json.dumps(report, indent=1))
    md = out / "RESULTS.md"
    section = markdown(report, json_path.name)
    md.write_text(replace_section(md.read_text() if md.is_file() else "", HEADING, section))
    print(section)
    return 0


def measure(paths: list[str], rounds: int, conds: list[str]) -> list[dict]:
    """One run of every path per round and condition; each run's environment, poses and times."""
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for cond in conds:
                with cpu_hog(cond == "hog"):
                    for name in paths:
                        res = run_on_path(name, Path(tmp) / f"{name}.json")
                        runs.append({"round": r, "condition": cond, "path": name, **res})
                        print(f"round {r} {cond:5s} {name:15s} {frame_median(res):.3f} s/frame", flush=True)
    return runs


def frame_median(res: dict) -> float:
    return float(np.median(res["bag"]["frame_time_s"])) if res["bag"] else float("nan")


def summarise(runs: list[dict], paths: list[str]) -> dict:
    """Per path: the largest pose difference against native in the same round and condition,
    whether every success flag agreed, and the pooled time medians per condition."""
    native = {(r["round"], r["condition"]): r for r in runs if r["path"] == "native"}
    out = {}
    for name in paths:
        mine = [r for r in runs if r["path"] == name]
        diffs = [pose_differences(r, native[(r["round"], r["condition"])]) for r in mine]
        times = {}
        for cond in sorted({r["condition"] for r in mine}):
            sel = [r for r in mine if r["condition"] == cond]
            times[cond] = {
                "frame_median_s": pooled_median(sel, "frame_time_s"),
                "frame_cpu_median_s": pooled_median(sel, "frame_cpu_s"),
                "pair_median_s": pooled_median(sel, "time_s"),
                "pair_cpu_median_s": pooled_median(sel, "cpu_s"),
            }
        out[name] = {
            "aten_capability": mine[0]["environment"]["aten_capability"],
            "max_rotation_deg": max(d["rotation_deg"] for d in diffs),
            "max_translation_m": max(d["translation_m"] for d in diffs),
            "success_agrees": all(d["success_agrees"] for d in diffs),
            "bit_identical": all(d["bit_identical"] for d in diffs),
            "times": times,
        }
    base = out["native"]["times"]
    for name in paths:
        for cond, t in out[name]["times"].items():
            for key in ("frame_median_s", "frame_cpu_median_s", "pair_cpu_median_s"):
                ref, mine = base[cond][key], t[key]
                t[key.replace("median_s", "ratio")] = None if not ref or mine is None else mine / ref
    return out


def pooled_median(runs: list[dict], key: str) -> float | None:
    """Median of `key` over the runs' bag frames (frame_*: all but the first, which registers
    nothing) or their pairs (time_s, cpu_s)."""
    if key.startswith("frame_"):
        values = [t for r in runs if r["bag"] for t in r["bag"][key][1:]]
    else:
        values = [p[key] for r in runs for p in r["pairs"].values()]
    return float(np.median(values)) if values else None


def pose_differences(run: dict, native: dict) -> dict:
    """Largest rotation / translation difference of every pair and bag pose against native."""
    pairs = [(run["pairs"][k]["transform"], v["transform"]) for k, v in native["pairs"].items()]
    bag = list(zip(run["bag"]["poses"], native["bag"]["poses"])) if native["bag"] else []
    rot, trans, same = [0.0], [0.0], True
    for a, b in pairs + bag:
        a, b = np.asarray(a), np.asarray(b)
        rot.append(relative_rotation_error(a, b))
        trans.append(relative_translation_error(a, b))
        same &= bool(np.array_equal(a, b))
    return {
        "rotation_deg": max(rot),
        "translation_m": max(trans),
        "success_agrees": all(run["pairs"][k]["success"] == v["success"] for k, v in native["pairs"].items()),
        "bit_identical": same,
    }


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def markdown(report: dict, json_name: str) -> str:
    m = report["machine"]
    lines = [
        HEADING,
        "",
        f"{report['date']}, {m['cpu']}, {m['cpu_count']} CPUs; `uptime` at the start: {m['uptime_start']}; "
        f"at the end: {m['uptime_end']}. Raw data: `results/{json_name}`. Every path runs the dev pairs "
        "(KITTI 00, koide, 3DMatch dev) and the real 10 Hz bag (raw22, ScanOdometry defaults) in its own "
        "process, paths interleaved in rounds; differences against `native` of the same round.",
        "",
    ]
    conds = sorted({c for s in report["summary"].values() for c in s["times"]})
    cols = [
        "path",
        "environment",
        "ATen",
        "max rotation diff deg",
        "max translation diff m",
        "success agrees",
    ]
    cols += [f"{c}: s/frame (x native)" for c in conds]
    cols += [f"{c}: CPU s/frame (x native)" for c in conds] + [f"{c}: CPU s/pair (x native)" for c in conds]
    rows = []
    for name, s in report["summary"].items():
        env = " ".join(f"{k}={v}" for k, v in report["paths"][name].items()) or "(none)"
        row = [
            name,
            env,
            s["aten_capability"],
            f"{s['max_rotation_deg']:.2e}",
            f"{s['max_translation_m']:.2e}",
        ]
        row.append("yes" if s["success_agrees"] else "**no**")
        for key in ("frame", "frame_cpu", "pair_cpu"):
            for c in conds:
                t = s["times"][c]
                row.append(f"{fmt(t[key + '_median_s'], '.3f')} ({fmt(t[key + '_ratio'], '.2f')})")
        rows.append(row)
    return "\n".join(lines + md_table(cols, rows))


if __name__ == "__main__":
    sys.exit(main())
