"""Approximate-time pairing of source and target clouds (a small message_filters stand-in)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

PAIR_POLICIES = ("stamp", "latest_target")


@dataclass
class Pair:
    """A source and a target item matched by stamp (seconds)."""
    source_stamp: float
    source: Any
    target_stamp: float
    target: Any


class PairMatcher:
    """Pairs sources with targets.

    'stamp': each source with the unmatched target nearest in stamp within `slop` seconds (and
    vice versa); unmatched items wait in bounded buffers (oldest dropped, counted).
    'latest_target': every source with the newest target seen so far; a source that arrives before
    any target waits (bounded).
    """

    def __init__(self, slop: float = 0.05, policy: str = "stamp", max_buffer: int = 10):
        if policy not in PAIR_POLICIES:
            raise ValueError(f"pair_policy: {policy!r} is not one of {list(PAIR_POLICIES)}")
        if slop < 0 or max_buffer < 1:
            raise ValueError("sync_slop must be >= 0 and the buffer size >= 1")
        self.slop, self.policy = slop, policy
        self.sources: deque = deque()
        self.targets: deque = deque()
        self.latest_target: tuple | None = None
        self.max_buffer = max_buffer
        self.dropped = 0

    def _push(self, buf: deque, item: tuple) -> None:
        buf.append(item)
        while len(buf) > self.max_buffer:
            buf.popleft()
            self.dropped += 1

    @staticmethod
    def _take_nearest(buf: deque, stamp: float, slop: float):
        best = None
        for i, (s, _) in enumerate(buf):
            d = abs(s - stamp)
            if d <= slop and (best is None or d < best[0]):
                best = (d, i)
        if best is None:
            return None
        item = buf[best[1]]
        del buf[best[1]]
        return item

    def add_source(self, stamp: float, item) -> list[Pair]:
        """Offer a source; returns the pairs this completes (0 or 1)."""
        if self.policy == "latest_target":
            if self.latest_target is None:
                self._push(self.sources, (stamp, item))
                return []
            return [Pair(stamp, item, *self.latest_target)]
        match = self._take_nearest(self.targets, stamp, self.slop)
        if match is None:
            self._push(self.sources, (stamp, item))
            return []
        return [Pair(stamp, item, match[0], match[1])]

    def add_target(self, stamp: float, item) -> list[Pair]:
        """Offer a target; returns the pairs this completes."""
        if self.policy == "latest_target":
            self.latest_target = (stamp, item)
            waiting, self.sources = list(self.sources), deque()
            return [Pair(s, it, stamp, item) for s, it in waiting]
        match = self._take_nearest(self.sources, stamp, self.slop)
        if match is None:
            self._push(self.targets, (stamp, item))
            return []
        return [Pair(match[0], match[1], stamp, item)]
