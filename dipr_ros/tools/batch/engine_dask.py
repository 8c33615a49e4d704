"""The Dask distributed adapter of the batch runner: a local cluster of single-threaded worker
processes (one per CPU by default), or the existing cluster at --address.

Why Dask and not Ray: on this project's 2-core machine a 2-worker local Dask cluster starts in
3-4 s and holds about 150 MiB, Ray's in 11-12 s and about 700 MiB; both recover a killed worker's
task in well under a second, and their per-task costs (3-40 ms) are small against a task that
replays a bag (benchmarks/bench_engines.py, RESULTS.md "Batch").

Start: the workers fork from a server process that has imported and warmed up the task code once
(forkserver.py, preload.py): a worker, a restarted one too, is ready in a fraction of a second
instead of importing torch and the core anew (2 workers here: ready 4.7-6.7 s after the start
instead of 11 s).

Memory: Dask starts its workers with MALLOC_TRIM_THRESHOLD_=65536, which turns off glibc's
dynamic mmap threshold, so that every large array is mapped and unmapped anew: DIPR runs about 1.5x
slower so (measured on the real 22-scan bag: replay loop 2.2-2.7 s without, 3.7-4.2 s with). The
local cluster's workers start without it; a worker of an existing cluster that has it is named in a
warning.

Retries: a task whose worker process dies is run again on another worker, `max_retries` times
(the scheduler's `allowed-failures`; on an existing cluster its own setting, 3 by default), then
it fails with KilledWorker and its input fails alone. Workers of an existing cluster should run
one thread each (`dask worker ADDRESS --nthreads 1 --nworkers N`): tasks in threads of one process
share its GIL and torch's thread setting.
"""

from __future__ import annotations

import logging
import secrets

from ... import __version__
from ...core.errors import DiprError
from . import forkserver
from .cpus import machine_cpus, worker_env

TRIM = "MALLOC_TRIM_THRESHOLD_"


def _worker_facts() -> tuple:
    """(the dipr_ros version a worker imports, its MALLOC_TRIM_THRESHOLD_), run on each worker."""
    import os

    import dipr_ros

    return dipr_ros.__version__, os.environ.get(TRIM)


class DaskEngine:
    """Tasks on a Dask cluster: a new local one, or the scheduler at `address`."""

    name = "dask"

    def __init__(
        self, address: str | None = None, workers: int | None = None, threads: int = 1, max_retries: int = 2
    ):
        try:
            import dask
            import distributed
        except ImportError as exc:
            raise DiprError(
                f"the batch engine is not installed ({exc}): pip install 'dipr_ros[batch]' "
                f"(dask / distributed), or run with --engine inline"
            ) from None
        self.distributed = distributed
        self.cluster = self.client = self._config = None
        self.max_retries = max_retries
        if address:
            try:
                self.client = distributed.Client(address, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise DiprError(f"--address {address}: cannot connect to a Dask scheduler ({exc})") from None
        else:
            n = workers or max(1, len(machine_cpus()) // max(1, threads))
            config = {
                "distributed.scheduler.allowed-failures": max_retries,
                f"distributed.nanny.pre-spawn-environ.{TRIM}": None,
                # a worker's own bookkeeping takes the GIL from the task: its statistical profiler
                # (stacks sampled every 10 ms), the 20 ms event-loop tick, the 100 ms memory check.
                # Off / every second: a replay ran about 8 % faster (20.1-20.7 s against 21.7-22.7 s
                # for 4 bags on 2 workers)
                "distributed.worker.profile.enabled": False,
                "distributed.admin.tick.interval": "1s",
                "distributed.worker.memory.monitor-interval": "1s",
            }
            fork = forkserver.available()
            if fork:
                config["distributed.worker.multiprocessing-method"] = "forkserver"
            # set while this engine lives: a nanny restarting a dead worker reads it then
            self._config = dask.config.set(config)
            try:
                if fork:
                    distributed.utils.get_mp_context()  # distributed's own preload list, then ours
                    forkserver.prepare()
                self.cluster = distributed.LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                    env=worker_env(threads),
                )
                self.client = distributed.Client(self.cluster)
            except BaseException:
                self.close()
                raise
        try:
            self._check_workers()
        except BaseException:
            self.close()
            raise

    def _check_workers(self) -> None:
        """Wait for a worker; DiprError when a worker imports another dipr_ros version."""
        self.client.wait_for_workers(1, timeout=120)
        facts = self.client.run(_worker_facts)
        other = {w: v for w, (v, _) in facts.items() if v != __version__}
        if other:
            raise DiprError(f"workers run another dipr_ros than this one ({__version__}): {other}")
        self.warnings = [
            f"worker {w} runs {n} threads: its tasks share one process (start workers with --nthreads 1)"
            for w, n in self.client.nthreads().items()
            if n > 1
        ] + [
            f"worker {w} has {TRIM}={trim} (Dask's default): DIPR runs about 1.5x slower there; start "
            f"workers with the Dask setting distributed.nanny.pre-spawn-environ.{TRIM}: null"
            for w, (_, trim) in facts.items()
            if trim is not None
        ]

    def slots(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def submit(self, fn, task) -> object:
        return self.client.submit(fn, task, pure=False, key=f"dipr_batch-{task.id}-{secrets.token_hex(4)}")

    def wait(self, handles: list, timeout: float) -> list[tuple]:
        try:
            done, _ = self.distributed.wait(handles, timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return []
        out = []
        for fut in done:
            if fut.status == "finished":
                out.append((fut, fut.result(), None))
            else:
                out.append((fut, None, fut.exception()))
            fut.release()
        return out

    def info(self) -> dict:
        nthreads = self.client.nthreads()
        return {
            "engine": self.name,
            "distributed": self.distributed.__version__,
            "scheduler": self.client.scheduler.address,
            "local_cluster": self.cluster is not None,
            "workers": len(nthreads),
            "slots": sum(nthreads.values()),
            "max_retries": self.max_retries
            if self.cluster is not None
            else "the scheduler's allowed-failures",
        }

    def close(self) -> None:
        try:
            if self.client is not None:
                self.client.close()
        finally:
            try:
                if self.cluster is not None:
                    self.cluster.close()
            finally:
                if self._config is not None:
                    self._config.__exit__(None, None, None)
                    self._config = None
