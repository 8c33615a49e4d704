"""CPU thread policy: how many threads torch's intra-op pool and the KD-tree queries use.

One process-wide setting (`pipeline.threads`). The default, one thread, is what survives other
processes on the same cores: an OpenMP team whose threads busy-wait collapses as soon as another
process competes for a core (measured in benchmarks/RESULTS.md). Importing `dipr_ros` sets
`OMP_WAIT_POLICY=PASSIVE` (unless set) before torch loads its OpenMP runtime, so that a larger team
sleeps instead of spinning between parallel regions.
"""

from __future__ import annotations

import os

_state = {"threads": 1}


def resolve(threads: int) -> int:
    """The thread count meant by `threads` (0 = every core of this machine)."""
    return int(threads) if threads > 0 else max(1, os.cpu_count() or 1)


def apply(threads: int) -> int:
    """Use `threads` threads (0 = all cores) for torch intra-op work and KD-tree queries."""
    import torch

    n = resolve(threads)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    _state["threads"] = n
    return n


def workers() -> int:
    """`workers=` of scipy KD-tree queries under the current policy."""
    return _state["threads"]
