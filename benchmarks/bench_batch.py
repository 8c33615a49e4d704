"""dipr_batch against sequential runs: bags on a local 2-worker Dask cluster, quiet and beside a
CPU hog.

Usage: .venv/bin/python benchmarks/bench_batch.py [--bags 4] [--long-scans 60] [--workers 2]
       [--rounds 3] [--long-rounds 3] [--no-hog] [--quick] [--json OUT] [--results-md PATH]
Two workloads of --bags bags each, copies of real bags in ../shared/data (each copy a folder of its
own whose files link to the source):

  short  rosbag_kitti_raw22: 22 HDL-64 scans (about 3 s of registration a bag)
  long   rosbag_livox_hku2, its first --long-scans scans (about 12 s a bag; --quick leaves it out)

Per workload and condition (quiet; beside one busy-looping process: the long workload), each run in
fresh processes as a user runs them:

  sequential  `dipr_replay` of each bag, one after another (what a fleet does today)
  inline      `dipr_batch --engine inline`: every bag in one process, one after another (quiet)
  at once     N such processes started together, each with its share of the bags (quiet): what
              the machine gives N processes of this work without an engine
  batch       `dipr_batch --workers N`: a local Dask cluster, one task per bag, each on a CPU

and checks that they give bit-identical poses. Before each, `ceiling`: two CPU-bound processes at
once against one after another, what the shared machine gives two processes at that moment. Prints
a table, writes benchmarks/results/batch_<date>.json and the "Batch" section of RESULTS.md (with
the engine measurement of the newest results/engines_*.json, bench_engines.py) and the `uptime`
load of every run.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dipr_ros.io.reporting import write_json

from harness import ROOT, cpu_hog, machine_info, uptime
from results_md import fmt, md_table, replace_section

HEADING = "## Batch (dipr_batch, bench_batch.py)"
CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"
ARGS = ["--topic", CLOUD, "--gt-topic", GT, "--no-plot"]
BIN = Path(sys.executable).parent
POSE_FILES = ("poses_tum.txt", "poses_kitti.txt", "poses_times.txt")
DATA = ROOT.parent / "shared" / "data"
SPIN = "x = 0\nfor i in range(12_000_000):\n    x += i\n"


def make_bags(source: Path, n: int, root: Path) -> list[Path]:
    """n bag folders whose files link to those of `source` (distinct inputs, no copies)."""
    bags = []
    for k in range(n):
        folder = root / f"{source.name}_{k}"
        folder.mkdir()
        for f in source.iterdir():
            if f.is_file() and f.suffix in (".yaml", ".db3", ".mcap"):
                (folder / f.name).symlink_to(f.resolve())
        bags.append(folder)
    return bags


def _run(cmd: list, label: str) -> float:
    """Wall seconds of `cmd` (its output kept out of the way; a failure is an error)."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{label}: exit {proc.returncode}\n{proc.stderr[-2000:]}")
    return wall


def ceiling() -> float:
    """Two CPU-bound processes one after another over the same two at once: how far two processes
    can go faster than one on the shared machine right now (2.0 on 2 idle cores)."""
    spin = [sys.executable, "-c", SPIN]
    t0 = time.perf_counter()
    for _ in range(2):
        subprocess.run(spin, check=True)
    one_by_one = time.perf_counter() - t0
    t0 = time.perf_counter()
    procs = [subprocess.Popen(spin) for _ in range(2)]
    for p in procs:
        p.wait()
    return one_by_one / (time.perf_counter() - t0)


def sequential(bags: list[Path], out: Path, args: list) -> dict:
    walls = []
    for b in bags:
        cmd = [str(BIN / "dipr_replay"), str(b), *args, "--out", str(out / b.name), "--no-progress"]
        walls.append(_run(cmd, b.name))
    return {"wall_s": sum(walls), "per_bag_s": walls}


def split(bags: list[Path], out: Path, args: list, workers: int) -> dict:
    """`workers` `dipr_batch --engine inline` processes started at once, each with its share of the
    bags: what the machine gives parallel processes of this work without an engine."""
    shares = [bags[k::workers] for k in range(workers)]
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(
            [str(BIN / "dipr_batch"), *map(str, share), *args, "--out", str(out / str(k)), "--no-progress"]
            + ["--engine", "inline"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for k, share in enumerate(shares)
        if share
    ]
    codes = [p.wait() for p in procs]
    if any(codes):
        raise RuntimeError(f"split: exit codes {codes}")
    for k, share in enumerate(shares):  # one folder per bag, as the other runs have them
        for b in share:
            (out / str(k) / b.name).rename(out / b.name)
    return {"wall_s": time.perf_counter() - t0}


def batch(bags: list[Path], out: Path, args: list, extra: list) -> dict:
    cmd = [str(BIN / "dipr_batch"), *map(str, bags), *args, "--out", str(out), "--no-progress", *extra]
    wall = _run(cmd, "dipr_batch")
    report = json.loads((out / "report.json").read_text())
    t = report["totals"]
    assert t["complete"] == len(bags), t
    records = [json.loads((out / b.name / "done").read_text())["record"] for b in bags]
    return {
        "wall_s": wall,
        "report_wall_s": t["wall_s"],
        "task_s": t["task_s"],
        "parallelism": t["parallelism"],
        "replay_loop_s": [r["replay_wall_s"] for r in records],
        "task_wall_s": [r["wall_s"] for r in records],
        "cpus": [r.get("cpus") for r in records],
        "record_bytes": max(len(json.dumps(r)) for r in records),
        "engine": {k: report.get(k) for k in ("engine", "workers", "slots", "distributed")},
    }


def identical(bags: list[Path], a: Path, b: Path) -> bool:
    """The poses of two runs of each bag are the same bytes."""
    return all(
        (a / x.name / f).read_bytes() == (b / x.name / f).read_bytes() for x in bags for f in POSE_FILES
    )


def task_size(bags: list[Path], out: Path) -> int:
    """Bytes of one pickled task (what the driver sends a worker), as the batch plans it."""
    from dipr_ros.tools.batch.inputs import expand
    from dipr_ros.tools.batch.plan import Settings, plan
    from dipr_ros.tools.replay.options import ReplayOptions

    replay = ReplayOptions(bag=Path("."), topic=CLOUD, out=Path("."), gt_topic=GT, plot=False, progress=False)
    plans = plan(expand([str(b) for b in bags]).inputs, Settings(replay=replay), out, 10)
    return max(len(pickle.dumps(t)) for p in plans for t in p.tasks)


def one_round(workload: dict, workers: int, hog: bool, case: Path) -> dict:
    """The ceiling, then each way of running the bags once (inline only when quiet)."""
    bags, args = workload["paths"], ARGS + workload["args"]
    r = {"ceiling": ceiling()}
    r["sequential"] = sequential(bags, case / "sequential", args)
    if not hog:
        r["inline"] = batch(bags, case / "inline", args, ["--engine", "inline"])
        r["split"] = split(bags, case / "split", args, workers)
    r["batch"] = batch(bags, case / "batch", args, ["--workers", str(workers)])
    runs = ["batch"] + (["inline", "split"] if "inline" in r else [])
    r["identical_poses"] = all(identical(bags, case / "sequential", case / x) for x in runs)
    r["speedup_vs_sequential"] = r["sequential"]["wall_s"] / r["batch"]["wall_s"]
    r["speedup_vs_inline"] = r["inline"]["wall_s"] / r["batch"]["wall_s"] if "inline" in r else None
    print(
        f"    ceiling {r['ceiling']:.2f}x, sequential dipr_replay {r['sequential']['wall_s']:.1f} s, inline "
        f"{fmt(r.get('inline', {}).get('wall_s'), '.1f')} s, {workers} inline at once "
        f"{fmt(r.get('split', {}).get('wall_s'), '.1f')} s, dipr_batch {r['batch']['wall_s']:.1f} s: "
        f"{r['speedup_vs_sequential']:.2f}x",
        flush=True,
    )
    return r


def measure(workload: dict, workers: int, hog: bool, root: Path, rounds: int) -> dict:
    """`rounds` rounds (the machine's load drifts: each round compares runs made minutes apart),
    every round kept (summarize_rounds)."""
    case = root / f"{workload['name']}_{'hog' if hog else 'quiet'}"
    res = {"workload": workload["name"], "condition": "beside a CPU hog" if hog else "quiet"}
    res["uptime_before"] = uptime()
    print(f"  {workload['name']}, {res['condition']}: {res['uptime_before']}", flush=True)
    with cpu_hog(hog):
        res["rounds"] = [one_round(workload, workers, hog, case / str(k)) for k in range(rounds)]
    res["uptime_after"] = uptime()
    return summarize_rounds(res)


def summarize_rounds(res: dict) -> dict:
    """`res` with the figures of the round of the median speed-up (of an even number of rounds the
    lower one) standing for all, the median ceiling and the range of the speed-ups."""
    ranked = sorted(res["rounds"], key=lambda r: r["speedup_vs_sequential"])
    middle = ranked[(len(ranked) - 1) // 2]
    res.update({k: middle[k] for k in ("sequential", "batch", "speedup_vs_sequential", "speedup_vs_inline")})
    for k in ("inline", "split"):
        if k in middle:
            res[k] = middle[k]
    ceilings = sorted(r["ceiling"] for r in res["rounds"])
    res["ceiling"] = ceilings[(len(ceilings) - 1) // 2]
    res["identical_poses"] = all(r["identical_poses"] for r in res["rounds"])
    res["speedup_range"] = [ranked[0]["speedup_vs_sequential"], ranked[-1]["speedup_vs_sequential"]]
    return res


def _load(text: str) -> str:
    return text.split("load average:")[-1].strip() if "load average" in text else text


def format_table(result: dict) -> list[str]:
    rows = []
    for r in result["runs"]:
        b, w = r["batch"], result["workloads"][r["workload"]]
        lo, hi = r["speedup_range"]
        rows.append(
            [
                f"{r['workload']}: {len(w['paths'])} x {w['scans']} scans",
                r["condition"],
                f"{r['ceiling']:.2f}x",
                str(len(r["rounds"])),
                f"{r['sequential']['wall_s']:.1f}",
                fmt(r.get("inline", {}).get("wall_s"), ".1f"),
                fmt(r.get("split", {}).get("wall_s"), ".1f"),
                f"{b['wall_s']:.1f}",
                f"**{r['speedup_vs_sequential']:.2f}x** ({lo:.2f}-{hi:.2f})",
                fmt(r["speedup_vs_inline"], ".2f") + ("x" if r["speedup_vs_inline"] else ""),
                fmt(b["parallelism"], ".2f"),
                "yes" if r["identical_poses"] else "NO",
                f"{_load(r['uptime_before'])} / {_load(r['uptime_after'])}",
            ]
        )
    cols = [
        "bags",
        "condition",
        "ceiling",
        "rounds",
        "sequential dipr_replay s",
        "inline s",
        f"{result['workers']} inline at once s",
        f"dipr_batch ({result['workers']} workers) s",
        "speed-up vs sequential (range)",
        "vs inline",
        "tasks in parallel",
        "same poses",
        "load before / after (1, 5, 15 min)",
    ]
    return md_table(cols, rows)


def engine_runs() -> tuple[Path | None, dict]:
    """The newest engine measurement (bench_engines.py runs of both engines)."""
    files = sorted((ROOT / "benchmarks" / "results").glob("engines_*.json"))
    return (files[-1], json.loads(files[-1].read_text())) if files else (None, {"runs": []})


def engines_table() -> list[str]:
    """The engine measurement as a table, or a note when there is none."""
    path, data = engine_runs()
    if path is None:
        return ["(no results/engines_*.json: run benchmarks/bench_engines.py ray|dask --json ...)", ""]
    rows = [
        [
            r["engine"],
            f"{r['startup_s']:.1f}",
            f"{r['cluster_rss_mib']:.0f} ({r['processes']})",
            f"{r['roundtrip_ms']:.0f} / {r['throughput_ms']:.1f}",
            f"{r['recovery_s']:.2f}",
            f"{r['shutdown_s']:.1f}",
            _load(r.get("uptime", "-")),
        ]
        for r in data["runs"]
    ]
    cols = [
        "engine",
        "2-worker local cluster start s",
        "cluster RSS MiB (processes)",
        "per task ms: one at a time / many",
        "killed worker's task back s",
        "shutdown s",
        "load before (1, 5, 15 min)",
    ]
    return [f"`{path.relative_to(ROOT)}` ({data['note']}):", ""] + md_table(cols, rows)


def engine_ratio(key: str) -> str:
    """Ray's median `key` over Dask's, as 'N.Nx' ('-' without both)."""
    _, data = engine_runs()
    med = {}
    for name in ("ray", "dask"):
        v = sorted(r[key] for r in data["runs"] if r["engine"] == name)
        med[name] = v[len(v) // 2] if v else None
    return "-" if None in med.values() else f"{med['ray'] / med['dask']:.1f}x"


def _per_bag(result: dict, name: str) -> str:
    """The quiet run's times per bag of a workload, in words."""
    r = next((x for x in result["runs"] if x["workload"] == name and x["condition"] == "quiet"), None)
    if r is None:
        return ""
    mean = lambda v: sum(v) / len(v)
    b = r["batch"]
    return (
        f"{name}: the replay loop {mean(b['replay_loop_s']):.1f} s, the whole task "
        f"{mean(b['task_wall_s']):.1f} s, a `dipr_replay` process {mean(r['sequential']['per_bag_s']):.1f} s"
    )


def engine_task_rate() -> str:
    """Dask's no-op tasks per second (many at once) in the engine measurement, as a range."""
    _, data = engine_runs()
    rates = sorted(1e3 / r["throughput_ms"] for r in data["runs"] if r["engine"] == "dask")
    return f"{rates[0]:.0f}-{rates[-1]:.0f} a second" if rates else "- a second"


def section(result: dict) -> str:
    b = result["runs"][0]["batch"]
    cores, per_task = result["machine"]["cpu_count"], result["task_bytes"] + b["record_bytes"]
    startup, memory = engine_ratio("startup_s"), engine_ratio("cluster_rss_mib")
    sources = ", ".join(f"`{w['source']}` ({w['mib']:.0f} MiB)" for w in result["workloads"].values())
    per_bag = "; ".join(x for x in (_per_bag(result, n) for n in result["workloads"]) if x)
    lines = [
        HEADING,
        "",
        f"Generated by `benchmarks/bench_batch.py` on {result['date']}: copies of {sources}; {cores} CPU "
        "cores shared with other work, hence `ceiling`: two CPU-bound processes at once against one after "
        "the other, measured at the start of each round (2.00x on two idle cores; the median of the rounds), "
        "and the `uptime` load before / after. Each row: the round of the median speed-up (the lower of two; "
        "the range over the rounds in brackets). "
        "Every run in fresh processes, as a user runs them; the poses of all runs are compared byte for "
        "byte.",
        "",
        "### Speed-up",
        "",
        *format_table(result),
        f"Per bag, quiet runs: {per_bag}. A `dipr_replay` process loads its interpreter, torch and the "
        "compiled loops for every bag; `dipr_batch` once in the driver and once in a forkserver its workers "
        "fork from (which also makes the first calls of a registration once, so that no worker's first "
        "task pays them), and the cluster's start and shutdown (a few seconds). So the speed-up grows "
        "with the bags' length toward the ceiling. `N inline at once`: N processes each running its share "
        "of the bags inline, started together: what this machine gives N processes of this work without "
        "an engine, the bar for dipr_batch. `tasks in parallel` is the sum of the tasks' times over the "
        "batch's wall time.",
        "",
        "### Engine choice: Dask distributed, not Ray",
        "",
        *engines_table(),
        "Both engines run a killed worker's task again within a second and cost far less per task than a "
        f"bag takes. On this machine a 2-worker Ray cluster takes {startup} as long to start "
        f"and holds {memory} the memory (GCS, raylet, agents, workers) of Dask's, whose "
        "scheduler and nannies live in the driver process; Ray's start alone is longer than the replay of "
        "a 22-scan bag. Dask also installs small (about 70 MB of pure-Python "
        "wheels against about 290 MB) and reads `--address tcp://host:8786` of an existing cluster as "
        "it is. What Ray would do better: per-task retry settings on a shared cluster (Dask's "
        "`allowed-failures` is the scheduler's) and per-task CPU resources on workers of many threads "
        "(dipr_batch asks for single-threaded workers instead).",
        "",
        "### Scaling to N machines",
        "",
        f"- The driver holds, per task, its plan entry (a pickled task: {result['task_bytes']} bytes: paths, "
        f"options, a fingerprint) and, once it finished, its record (at most {b['record_bytes']} bytes here: "
        "status, counts, RR / RPE / ATE, times, the error); it keeps as many tasks in flight as the "
        f"cluster has worker threads: {1000 * per_task / 2**20:.1f} MiB of driver memory for 1000 bags.",
        "- Each task reads only its own bag (the sizes above) or its chunk's clouds and writes "
        "its outputs next to them under --out; no point cloud passes through the driver or the scheduler. "
        "--out (and the inputs) must be on a file system every machine sees (NFS, a cluster file system); "
        "the `done` markers and the rename-into-place work on any POSIX file system.",
        "- Per-task overhead: the scheduler's round trip (10-40 ms here). A worker forks from a warm "
        "server in well under a second; the server loads once per machine (seconds). Against a bag of "
        "minutes that is noise; it only matters for tiny inputs, which is why pair sets go in chunks "
        "(--chunk-size).",
        "- Where the bottleneck moves: with enough machines, first to the shared storage (every task "
        "streams its bag: N workers x the per-worker read rate, plus the output bags written back), "
        "then to the longest bag (a consecutive replay is sequential within its bag: the batch can "
        "not finish before its longest input: dipr_batch starts the largest inputs first; split long "
        "drives at recording time). The scheduler ran no-op tasks at "
        f"{engine_task_rate()} on this loaded machine; 1000 workers on one-minute bags ask for about "
        "17 a second.",
        "",
    ]
    return "\n".join(lines)


def workloads(args, root: Path) -> dict:
    """The bag copies of each workload whose source bag is there."""
    specs = [("short", DATA / "rosbag_kitti_raw22", [], 22)]
    if not args.quick:
        specs.append(
            ("long", DATA / "rosbag_livox_hku2", ["--max-scans", str(args.long_scans)], args.long_scans)
        )
    out = {}
    for name, source, extra, scans in specs:
        if not (source / "metadata.yaml").is_file():
            print(f"bench_batch: {name} left out: no bag at {source}", file=sys.stderr)
            continue
        (root / name).mkdir()
        out[name] = {
            "name": name,
            "source": os.path.relpath(source, ROOT),
            "mib": sum(f.stat().st_size for f in source.iterdir() if f.is_file()) / 2**20,
            "scans": scans,
            "args": extra,
            "paths": make_bags(source, args.bags, root / name),
        }
    if not out:
        raise SystemExit(f"bench_batch: none of the bags is there ({DATA})")
    return out


def run(args) -> dict:
    result = {
        "date": datetime.date.today().isoformat(),
        "machine": machine_info(threads_per_task=1),
        "bags": args.bags,
        "workers": args.workers,
        "runs": [],
    }
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        root = Path(tmp)
        loads = workloads(args, root)
        result["task_bytes"] = task_size(next(iter(loads.values()))["paths"], root / "plan")
        for name, w in loads.items():
            hogs = [False] + ([True] if args.hog and (name == "long" or len(loads) == 1) else [])
            for hog in hogs:
                rounds = 1 if hog else (args.long_rounds if name == "long" else args.rounds)
                result["runs"].append(measure(w, args.workers, hog, root, rounds))
        result["workloads"] = {n: dict(w, paths=[str(p.name) for p in w["paths"]]) for n, w in loads.items()}
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bags", type=int, default=4)
    p.add_argument("--long-scans", type=int, default=60, help="scans of each long bag (default 60)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of the short quiet runs (default 3)")
    p.add_argument("--long-rounds", type=int, default=3, help="rounds of the long quiet runs (default 3)")
    p.add_argument("--quick", action="store_true", help="the short workload only")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-hog", dest="hog", action="store_false", help="leave out the run beside a CPU hog")
    p.add_argument(
        "--json", type=Path, default=ROOT / "benchmarks" / "results" / f"batch_{datetime.date.today()}.json"
    )
    p.add_argument("--results-md", type=Path, default=ROOT / "benchmarks" / "RESULTS.md")
    p.add_argument("--from-json", type=Path, help="no run: the RESULTS.md section of this saved result")
    args = p.parse_args(argv)
    if args.from_json:
        result = json.loads(args.from_json.read_text())
        result["runs"] = [summarize_rounds(r) for r in result["runs"]]
        print("\n".join(format_table(result)))
        text = args.results_md.read_text() if args.results_md.is_file() else ""
        args.results_md.write_text(replace_section(text, HEADING, section(result)))
        print(f"wrote {args.results_md} ({HEADING}) from {args.from_json}")
        return 0
    result = run(args)
    print("\n".join(format_table(result)))
    write_json(args.json, result)
    text = args.results_md.read_text() if args.results_md.is_file() else ""
    args.results_md.write_text(replace_section(text, HEADING, section(result)))
    print(f"wrote {args.results_md} ({HEADING})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
