"""The pairs a command line names: a pairs.json path, or simulated ones ('sim:lidar:N[:SEED]').

`PairSample`, `read_pairs` (dipr_ros.io.pairs) and `simulated_pairs` (dipr_ros.sim.samples) are
also importable from here, where they lived before.
"""

from __future__ import annotations

from ..io.pairs import PairSample, PairsFileError, read_pairs

__all__ = ["PairSample", "PairsFileError", "read_pairs", "read_samples"]  # and simulated_pairs, on use


def __getattr__(name: str):
    if name == "simulated_pairs":  # the simulator is imported when it is needed (PEP 562)
        from ..sim.samples import simulated_pairs

        return simulated_pairs
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def read_samples(spec: str) -> list[PairSample]:
    """Pairs of a pairs.json path, or simulated ones from 'sim:lidar:N[:SEED]' / 'sim:rgbd:N[:SEED]'."""
    if spec.startswith("sim:"):
        from ..sim.samples import simulated_pairs

        parts = spec.split(":")
        if len(parts) not in (3, 4) or not all(p.isdigit() for p in parts[2:]):
            raise ValueError(f"{spec!r}: expected sim:lidar:N[:SEED] or sim:rgbd:N[:SEED]")
        return simulated_pairs(parts[1], int(parts[2]), int(parts[3]) if len(parts) == 4 else 0)
    return read_pairs(spec)
