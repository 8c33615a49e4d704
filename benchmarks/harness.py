"""Running benchmark jobs in fresh worker processes, and the machine they run on.

A benchmark script runs each job as `script --worker JOB OUT` (JobRunner on the parent side,
worker_main in the worker); the interpreters that import a job's modules, a CPU hog beside a
run, and the machine's description and load for the report.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from dipr_ros.io.reporting import rss_mib

ROOT = Path(__file__).resolve().parents[1]


def repo_pythonpath() -> str:
    """PYTHONPATH with the repository first: a worker imports the dipr_ros of this work tree."""
    rest = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    return os.pathsep.join([str(ROOT)] + rest)


def add_run_args(p: argparse.ArgumentParser, outputs: str) -> None:
    """--out (a folder for `outputs`), --job-timeout and the hidden --worker of a benchmark that
    runs its jobs in subprocesses (JobRunner)."""
    p.add_argument(
        "--out",
        type=Path,
        help=f"folder for {outputs} (default: benchmarks/results/, RESULTS.md in benchmarks/)",
    )
    p.add_argument("--job-timeout", type=float, default=3600.0, help="seconds per subprocess")
    p.add_argument("--worker", nargs=2, metavar=("JOB", "OUT"), help=argparse.SUPPRESS)


# =============================================================================================
# parent side


class JobRunner:
    """Runs jobs in fresh subprocesses, one at a time: `script --worker JOB OUT` under this
    interpreter and with the runner's thread count, unless a call names another interpreter,
    thread count or extra environment."""

    def __init__(self, workdir: Path, threads: int, timeout: float, script: Path):
        self.workdir, self.threads, self.timeout = workdir, threads, timeout
        self.script = Path(script).resolve()
        self.count = 0

    def __call__(
        self,
        job: dict,
        label: str,
        python: str | None = None,
        threads: int | None = None,
        env: dict | None = None,
    ) -> dict:
        """The worker's result dict, or {'error': ...} when it failed or timed out."""
        self.count += 1
        threads = self.threads if threads is None else threads
        job = dict(job, threads=threads)
        job_path = self.workdir / f"job_{self.count:03d}.json"
        out_path = self.workdir / f"out_{self.count:03d}.json"
        job_path.write_text(json.dumps(job))
        env = dict(os.environ, OMP_NUM_THREADS=str(threads), PYTHONPATH=repo_pythonpath(), **(env or {}))
        cmd = [python or sys.executable, str(self.script), "--worker", str(job_path), str(out_path)]
        t0 = time.perf_counter()
        print(f"  {label} ...", end="", flush=True)
        try:
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=self.timeout)
        except subprocess.TimeoutExpired:
            print(f" timed out after {self.timeout:.0f} s")
            return {"error": f"timed out after {self.timeout:.0f} s"}
        dt = time.perf_counter() - t0
        if proc.returncode != 0 or not out_path.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            print(f" failed (exit {proc.returncode})")
            return {"error": f"worker exit {proc.returncode}: " + " | ".join(tail)}
        print(f" {dt:.1f} s")
        return json.loads(out_path.read_text())


def conditions(hog: bool) -> list[str]:
    """quiet, then (unless disabled) beside the CPU hog."""
    return ["quiet", "hog"] if hog else ["quiet"]


def run_job(
    runner: JobRunner, job: dict, label: str, python: str, threads: int, hog: bool, env: dict | None = None
) -> dict:
    """The worker's result, quiet or beside the CPU hog, with the load average before and after."""
    load0 = os.getloadavg()
    with cpu_hog(hog):
        res = runner(job, label + (" + CPU hog" if hog else ""), python=python, threads=threads, env=env)
    res.update(hog=hog, loadavg_before=list(load0), loadavg_after=list(os.getloadavg()))
    return res


@contextlib.contextmanager
def cpu_hog(enabled: bool):
    """One busy-looping process beside the measured one while the block runs (when enabled)."""
    if not enabled:
        yield None
        return
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


# =============================================================================================
# worker side


def worker_main(job_path: str, out_path: str, workers: dict) -> int:
    """Entry of a worker process: read the job, run it (`workers` by the job's task), write the
    result with the peak RSS."""
    job = json.loads(Path(job_path).read_text())
    t0 = time.perf_counter()
    out = workers[job["task"]](job)
    out["peak_rss_mib"] = rss_mib(peak=True)
    out["wall_s"] = time.perf_counter() - t0
    Path(out_path).write_text(json.dumps(out))
    return 0


# =============================================================================================
# interpreters


def imports(python: str, modules) -> bool:
    """Whether `python` (with the repo on PYTHONPATH) imports every module; this interpreter is
    asked in-process (it has loaded what the calling script imports already)."""
    if python == sys.executable:
        try:
            for m in modules:
                importlib.import_module(m)
            return True
        except Exception:  # ImportError, OSError (a missing .so), ...
            return False
    code = "; ".join(f"import {m}" for m in modules) or "pass"
    env = dict(os.environ, PYTHONPATH=repo_pythonpath())
    try:
        return subprocess.run([python, "-c", code], env=env, capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def find_interpreters(needs: dict, notes: list[str]) -> dict:
    """role -> the first interpreter of this one, .venv, .venv-anchors that imports the role's
    modules (`needs`: role -> module names); None, with a note, where none does."""
    candidates = list(
        dict.fromkeys(
            [sys.executable] + [str(ROOT / v / "bin" / "python") for v in (".venv", ".venv-anchors")]
        )
    )
    candidates = [c for c in candidates if Path(c).is_file()]
    out = {}
    for role, modules in needs.items():
        out[role] = next((c for c in candidates if imports(c, modules)), None)
        if out[role] is None:
            notes.append(
                f"{role} skipped: no interpreter of {candidates} imports "
                f"{', '.join(modules)} (`make bench-realtime` sets them up)"
            )
    return out


# =============================================================================================
# the machine


def machine_info(**extra) -> dict:
    """CPU count, platform and Python version, then `extra` (threads, interpreters, load, ...)."""
    return {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        **extra,
    }


def uptime() -> str:
    """The `uptime` line (load averages), or the load averages alone where there is no uptime."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return "load average: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
