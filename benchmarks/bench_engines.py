"""Which distributed engine dipr_batch runs on: Ray against Dask distributed, measured.

Usage: PYTHON benchmarks/bench_engines.py ray|dask [--tasks 200] [--json OUT]
(run it once per engine, in an interpreter that has it: neither is a core dependency). It starts a
local cluster of 2 single-threaded worker processes as dipr_batch does, and measures what the
engine itself costs, with no registration in it:

  startup_s        cluster start until both workers have run a task (first use of each)
  roundtrip_ms     one no-op task submitted and waited for, one at a time (median of --tasks)
  throughput_ms    --tasks no-op tasks submitted at once, wall time per task
  cluster_rss_mib  resident memory of every process the cluster started (GCS, raylet, agents,
                   workers), plus what the driver grew by (Dask's scheduler and nannies live in
                   the driver process)
  processes        how many processes that is
  recovery_s       a task that kills its own worker (SIGKILL) once: until its retry returned
  shutdown_s       cluster shutdown

Prints one JSON object; --json FILE adds it to FILE's "runs" (results/engines_<date>.json, read by
bench_batch.py for RESULTS.md's engine table, with the `uptime` load of each run).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _noop(x):
    return x


def _pid(_=None):
    return os.getpid()


def _kill_once(marker: str):
    """Kill this worker the first time (the marker file records it), return its pid the next."""
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return os.getpid()
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)
    return None


def _rss_mib() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _children_rss_mib() -> tuple[float, int]:
    """(RSS in MiB, count) of every descendant of this process (the cluster it started)."""
    import psutil

    procs = psutil.Process().children(recursive=True)
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total / 2**20, len(procs)


class RayEngine:
    name = "ray"

    def start(self):
        import ray

        self.ray = ray
        ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
        self.noop = ray.remote(num_cpus=1)(_noop)
        self.pid = ray.remote(num_cpus=1)(_pid)
        self.kill = ray.remote(num_cpus=1, max_retries=3)(_kill_once)

    def both_workers(self) -> set:
        return set(self.ray.get([self.pid.remote(i) for i in range(8)]))

    def roundtrip(self):
        return self.ray.get(self.noop.remote(1))

    def many(self, n: int):
        return self.ray.get([self.noop.remote(i) for i in range(n)])

    def kill_once(self, marker: str):
        return self.ray.get(self.kill.remote(marker))

    def stop(self):
        self.ray.shutdown()


class DaskEngine:
    name = "dask"

    def start(self):
        import dask
        from distributed import Client, LocalCluster

        dask.config.set({"distributed.scheduler.allowed-failures": 3})
        self.cluster = LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50
        )
        self.client = Client(self.cluster)

    def both_workers(self) -> set:
        futs = [self.client.submit(_pid, i, pure=False) for i in range(8)]
        return set(self.client.gather(futs))

    def roundtrip(self):
        return self.client.submit(_noop, 1, pure=False).result()

    def many(self, n: int):
        return self.client.gather([self.client.submit(_noop, i, pure=False) for i in range(n)])

    def kill_once(self, marker: str):
        return self.client.submit(_kill_once, marker, pure=False).result()

    def stop(self):
        self.client.close()
        self.cluster.close()


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return "load average: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def measure(engine, tasks: int) -> dict:
    out = {"engine": engine.name, "uptime": _uptime()}
    driver0 = _rss_mib()
    t0 = time.perf_counter()
    engine.start()
    pids = set()
    while len(pids) < 2 and time.perf_counter() - t0 < 120:
        pids |= engine.both_workers()
    out["startup_s"] = time.perf_counter() - t0
    out["workers_seen"] = len(pids)
    rt = []
    for _ in range(tasks):
        t = time.perf_counter()
        engine.roundtrip()
        rt.append(time.perf_counter() - t)
    out["roundtrip_ms"] = 1e3 * statistics.median(rt)
    t = time.perf_counter()
    engine.many(tasks)
    out["throughput_ms"] = 1e3 * (time.perf_counter() - t) / tasks
    children, out["processes"] = _children_rss_mib()
    out["driver_growth_mib"] = _rss_mib() - driver0
    out["cluster_rss_mib"] = children + out["driver_growth_mib"]
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        pid = engine.kill_once(str(Path(tmp) / "killed"))
        out["recovery_s"] = time.perf_counter() - t
        out["recovered"] = pid is not None
    t = time.perf_counter()
    engine.stop()
    out["shutdown_s"] = time.perf_counter() - t
    out["uptime_after"] = _uptime()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("engine", choices=["ray", "dask"])
    p.add_argument("--tasks", type=int, default=200)
    p.add_argument("--json", type=Path, help="add the run to this file's runs")
    args = p.parse_args(argv)
    engine = RayEngine() if args.engine == "ray" else DaskEngine()
    result = measure(engine, args.tasks)
    print(json.dumps(result, indent=1))
    if args.json:
        data = json.loads(args.json.read_text()) if args.json.is_file() else {"note": "", "runs": []}
        data["runs"].append(result)
        data["note"] = (
            f"{len(data['runs'])} runs, {args.tasks} no-op tasks each, 2 single-threaded workers, "
            f"{os.cpu_count()} cores shared with other work"
        )
        args.json.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
