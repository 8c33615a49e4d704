"""The node's worker (ROS-free): a front-end's two phases on two threads. Jobs come from a
DropOldestQueue; one thread decodes and prepares job k + 1 (pyramid, descriptors) while the other
registers and publishes job k, so that a second core shortens the period; `overlap=False` runs
both phases on one thread."""

from __future__ import annotations

import queue
import threading
from typing import Callable


def _put(q: queue.Queue, item, stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return
        except queue.Full:
            continue


class PipelinedWorker:
    """Prepare thread + finish thread between a job queue and a publisher.

    `prepare(job) -> prepared` and `finish(prepared, cancel) -> outcome` are the front-end's
    phases (looked up on every job, so the front-end may be replaced); `publish(outcome, prepared)`
    runs on the finish thread. `cancel` is the worker's stop event: a finish that sees it set may
    raise (e.g. core Cancelled), which ends the worker.
    """

    def __init__(
        self,
        jobs,
        prepare: Callable,
        finish: Callable,
        publish: Callable,
        overlap: bool = True,
        poll_s: float = 0.2,
    ):
        self.jobs, self.prepare, self.finish, self.publish = jobs, prepare, finish, publish
        self.overlap, self.poll_s = overlap, poll_s
        self.stopping = threading.Event()
        self._handoff: queue.Queue = queue.Queue(maxsize=1)
        self._threads: list[threading.Thread] = []
        self.prepared = 0  # jobs through phase 1
        self.finished = 0  # jobs through phase 2
        self.error: BaseException | None = None  # what ended the worker early, if anything

    def start(self) -> None:
        targets = [self._prepare_loop, self._finish_loop] if self.overlap else [self._serial_loop]
        for target in targets:
            t = threading.Thread(
                target=self._guard(target), name=f"dipr_{target.__name__.strip('_')}", daemon=True
            )
            t.start()
            self._threads.append(t)

    def stop(self, timeout: float) -> bool:
        """Stop both threads (a job in progress is cancelled); True when they ended in time."""
        self.stopping.set()
        if hasattr(self.jobs, "close"):
            self.jobs.close()
        for t in self._threads:
            t.join(timeout)
        return not any(t.is_alive() for t in self._threads)

    def _guard(self, loop: Callable) -> Callable:
        def run():
            try:
                loop()
            except BaseException as exc:  # recorded; the other thread stops too
                if not self.stopping.is_set():
                    self.error = exc
                self.stopping.set()

        return run

    def _next_job(self):
        return self.jobs.get(timeout=self.poll_s)

    def _prepare_loop(self) -> None:
        while not self.stopping.is_set():
            job = self._next_job()
            if job is None:
                continue
            item = (job, self.prepare(job))
            self.prepared += 1
            _put(self._handoff, item, self.stopping)

    def _finish_loop(self) -> None:
        while not self.stopping.is_set():
            try:
                job, prepared = self._handoff.get(timeout=self.poll_s)
            except queue.Empty:
                continue
            self._finish_one(prepared)

    def _serial_loop(self) -> None:
        while not self.stopping.is_set():
            job = self._next_job()
            if job is None:
                continue
            prepared = self.prepare(job)
            self.prepared += 1
            self._finish_one(prepared)

    def _finish_one(self, prepared) -> None:
        outcome = self.finish(prepared, self.stopping)
        self.finished += 1
        self.publish(outcome, prepared)
