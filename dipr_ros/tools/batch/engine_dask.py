"""The Dask distributed adapter of the batch runner: a local cluster of single-threaded worker
processes (one per CPU by default), or the existing cluster at --address.

Why Dask and not Ray: on this project's 2-core machine a 2-worker local Dask cluster starts in
3-4 s and holds about 150 MiB, Ray's in 11-12 s and about 700 MiB; both recover a killed worker's
task in well under a second, and their per-task costs (3-40 ms) are small against a task that
replays a bag (benchmarks/bench_engines.py, RESULTS.md "Batch").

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
from .cpus import machine_cpus, thread_env


def _worker_version() -> str:
    """The dipr_ros version a worker imports (run on each worker)."""
    import dipr_ros

    return dipr_ros.__version__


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
        self.cluster = None
        self.max_retries = max_retries
        if address:
            try:
                self.client = distributed.Client(address, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise DiprError(f"--address {address}: cannot connect to a Dask scheduler ({exc})") from None
        else:
            n = workers or max(1, len(machine_cpus()) // max(1, threads))
            with dask.config.set({"distributed.scheduler.allowed-failures": max_retries}):
                self.cluster = distributed.LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                    env=thread_env(threads),
                )
            self.client = distributed.Client(self.cluster)
        try:
            self._check_workers()
        except BaseException:
            self.close()
            raise

    def _check_workers(self) -> None:
        """Wait for a worker; DiprError when a worker imports another dipr_ros version."""
        self.client.wait_for_workers(1, timeout=120)
        versions = self.client.run(_worker_version)
        other = {w: v for w, v in versions.items() if v != __version__}
        if other:
            raise DiprError(f"workers run another dipr_ros than this one ({__version__}): {other}")
        self.warnings = [
            f"worker {w} runs {n} threads: its tasks share one process (start workers with --nthreads 1)"
            for w, n in self.client.nthreads().items()
            if n > 1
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
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()
