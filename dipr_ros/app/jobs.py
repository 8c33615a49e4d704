"""What the callbacks hand to the worker, and the bounded drop-oldest queue between them (ROS-free).

`put` never blocks: when the queue is full the oldest job is dropped and counted, so a slow
pipeline always works on the newest data and its input latency stays bounded by about
(queue_size + 1) processing periods.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Job:
    """One unit of work: a scan (consecutive mode) or a source/target pair (pair mode).

    `msg` / `target_msg` are the raw PointCloud2 messages (decoded in the worker).
    """

    kind: str  # "scan" | "pair"
    msg: Any
    stamp: float  # header stamp (s) of `msg` (the source in pair mode)
    stamp_str: str  # the same stamp as "sec.nanosec" (exact, for matching diagnostics)
    frame_id: str
    received: float = field(default_factory=time.monotonic)  # time.monotonic() at the callback
    arrival_ns: int = 0  # the node clock at the callback (0: not known)
    target_msg: Any = None
    target_stamp: float | None = None
    target_stamp_str: str = ""
    target_frame_id: str = ""
    issues: list = field(default_factory=list)  # io.stamps.StampIssue of the input message(s)

    @property
    def stamp_ns(self) -> int:
        """The stamp as integer nanoseconds (exact, from `stamp_str`)."""
        sec, _, nanosec = self.stamp_str.partition(".")
        return int(sec) * 1_000_000_000 + int(nanosec or 0)


class DropOldestQueue:
    """A bounded FIFO whose `put` drops the oldest entry when full (thread-safe, never blocks)."""

    def __init__(self, maxsize: int):
        if maxsize < 1:
            raise ValueError(f"queue size must be >= 1, got {maxsize}")
        self.maxsize = int(maxsize)
        self._items: deque = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.put_count = 0  # jobs offered
        self.dropped = 0  # jobs dropped because the queue was full
        self.taken = 0  # jobs handed to the consumer
        self.high_water = 0  # largest length seen

    def put(self, item) -> Any:
        """Append `item`; returns the dropped oldest item, or None."""
        with self._cond:
            self.put_count += 1
            dropped = None
            if len(self._items) >= self.maxsize:
                dropped = self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self.high_water = max(self.high_water, len(self._items))
            self._cond.notify()
            return dropped

    def get(self, timeout: float | None = None):
        """The oldest item, or None after `timeout` seconds or once closed and empty."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            if not self._items:
                return None
            self.taken += 1
            return self._items.popleft()

    def close(self) -> None:
        """Wake every waiting `get` (they return None once the queue is empty)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def clear(self) -> int:
        """Drop every queued item without counting it as a drop; returns how many."""
        with self._cond:
            n = len(self._items)
            self._items.clear()
            return n

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)
