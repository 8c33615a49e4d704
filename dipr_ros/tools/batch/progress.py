"""Progress of a batch on stderr: inputs done / running / failed / pending and the ETA, a line
whenever a task finishes (and at least every `interval` seconds while tasks run).

The ETA weighs the work by the bytes of input each task reads (a bag's files, a chunk's clouds):
the remaining weight at the rate the finished tasks of this run went."""

from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


class BatchProgress:
    """Counts of the inputs (`tasks_of`: input name -> its number of tasks) as tasks start and
    finish; `line()` says where the batch stands."""

    def __init__(self, tasks_of: dict, stream=None, enabled: bool = True, interval: float = 30.0):
        self.stream = stream or sys.stderr
        self.enabled, self.interval = enabled, interval
        self.left = dict(tasks_of)  # input -> tasks not finished
        self.running: dict = {}  # input -> tasks in flight
        self.failed: set = set()
        self.done_weight = self.total_weight = 0
        self.t0 = time.perf_counter()
        self._last = self.t0
        self.tasks_done = 0

    def add_weight(self, weight: int) -> None:
        """A task of this run (its weight counts toward the ETA)."""
        self.total_weight += weight

    def skip(self, name: str, failed: bool = False) -> None:
        """An input that runs no task (complete from an earlier run, or unusable)."""
        self.left[name] = 0
        if failed:
            self.failed.add(name)

    def started(self, name: str) -> None:
        self.running[name] = self.running.get(name, 0) + 1

    def finished(self, name: str, weight: int, failed: bool, note: str = "") -> None:
        self.running[name] -= 1
        self.left[name] -= 1
        self.done_weight += weight
        self.tasks_done += 1
        if failed:
            self.failed.add(name)
        self.say(note)

    def counts(self) -> dict:
        names = self.left
        running = {n for n, k in self.running.items() if k > 0}
        finished = {n for n, k in names.items() if k == 0}
        return {
            "done": len(finished - self.failed),
            "running": len(running),
            "failed": len(self.failed),
            "pending": len(set(names) - finished - running - self.failed),
            "inputs": len(names),
        }

    def eta_s(self) -> float | None:
        elapsed = time.perf_counter() - self.t0
        if self.done_weight <= 0 or elapsed <= 0:
            return None
        return (self.total_weight - self.done_weight) * elapsed / self.done_weight

    def line(self) -> str:
        c = self.counts()
        eta = self.eta_s()
        return (
            f"dipr_batch: {c['done']}/{c['inputs']} inputs done, {c['running']} running, "
            f"{c['failed']} failed, {c['pending']} pending; {self.tasks_done} task(s) finished, "
            f"elapsed {_clock(time.perf_counter() - self.t0)}, ETA {'--:--' if eta is None else _clock(eta)}"
        )

    def say(self, note: str = "") -> None:
        self._last = time.perf_counter()
        if self.enabled:
            print(self.line() + (f"  [{note}]" if note else ""), file=self.stream, flush=True)

    def tick(self) -> None:
        """A line when none was printed for `interval` seconds."""
        if time.perf_counter() - self._last >= self.interval:
            self.say()
