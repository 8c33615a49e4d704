"""Approximate-time pairing of source and target clouds (a small message_filters stand-in)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

PAIR_POLICIES = ("stamp", "latest_target")
SYNC_SLOP_S = 0.05  # default largest stamp difference of a pair (policy stamp)
SYNC_BUFFER = 10  # default unmatched items kept per side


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
    `on_drop(side, stamp, item, gap)` is called for every item dropped unpaired ("source" or
    "target"; `gap`: seconds to the nearest stamp seen on the other side, None if none).
    """

    def __init__(
        self,
        slop: float = SYNC_SLOP_S,
        policy: str = PAIR_POLICIES[0],
        max_buffer: int = SYNC_BUFFER,
        on_drop: Callable[[str, float, Any, float | None], None] | None = None,
    ):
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
        self.on_drop = on_drop
        self.newest = {"source": None, "target": None}  # newest stamp seen per side

    def _push(self, buf: deque, item: tuple) -> None:
        buf.append(item)
        while len(buf) > self.max_buffer:
            stamp, dropped = buf.popleft()
            self.dropped += 1
            if self.on_drop is not None:
                side = "source" if buf is self.sources else "target"
                self.on_drop(side, stamp, dropped, self.nearest_gap(side, stamp))

    def nearest_gap(self, side: str, stamp: float) -> float | None:
        """Seconds from `stamp` to the nearest stamp waiting or newest on the other side."""
        other = self.targets if side == "source" else self.sources
        stamps = [s for s, _ in other] + [self.newest["target" if side == "source" else "source"]]
        gaps = [abs(s - stamp) for s in stamps if s is not None]
        return min(gaps) if gaps else None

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
        self.newest["source"] = stamp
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
        self.newest["target"] = stamp
        if self.policy == "latest_target":
            self.latest_target = (stamp, item)
            waiting, self.sources = list(self.sources), deque()
            return [Pair(s, it, stamp, item) for s, it in waiting]
        match = self._take_nearest(self.sources, stamp, self.slop)
        if match is None:
            self._push(self.targets, (stamp, item))
            return []
        return [Pair(match[0], match[1], stamp, item)]
