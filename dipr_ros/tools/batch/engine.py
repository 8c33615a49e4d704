"""What the batch runner needs of a distributed engine (`Engine`), and `InlineEngine`, which runs
every task in this process, one after another (no engine installed; for debugging and as the
reference the engine's results are compared with). The Dask adapter is engine_dask.DaskEngine."""

from __future__ import annotations

from typing import Callable, Protocol


class Engine(Protocol):
    """Runs task functions somewhere and says when they finished."""

    name: str

    def slots(self) -> int:
        """How many tasks can run at once now (the runner keeps that many in flight)."""

    def submit(self, fn: Callable, task) -> object:
        """Start fn(task); a handle."""

    def wait(self, handles: list, timeout: float) -> list[tuple]:
        """(handle, record, exception) of the handles that finished within `timeout` seconds
        (record is fn's return value; exception what ended the task instead: its worker died
        more often than the engine retries, the task could not be sent, ...)."""

    def info(self) -> dict:
        """What the report says of the engine."""

    def close(self) -> None:
        """Cancel what still runs and release the workers (a local cluster is shut down)."""


class _Call:
    """A task waiting to run in this process."""

    def __init__(self, fn: Callable, task):
        self.fn, self.task = fn, task


class InlineEngine:
    """Every task in this process, one at a time, when the runner waits for it."""

    name = "inline"

    def __init__(self):
        self._queue: list = []

    def slots(self) -> int:
        return 1

    def submit(self, fn: Callable, task) -> object:
        handle = _Call(fn, task)
        self._queue.append(handle)
        return handle

    def wait(self, handles: list, timeout: float) -> list[tuple]:
        handle = next(h for h in self._queue if h in handles)
        self._queue.remove(handle)
        try:
            return [(handle, handle.fn(handle.task), None)]
        except Exception as exc:
            return [(handle, None, exc)]

    def info(self) -> dict:
        return {"engine": self.name, "workers": 1, "slots": 1}

    def close(self) -> None:
        self._queue.clear()
