"""Simulated registration pairs as `PairSample`s (the form the pair datasets are read in)."""

from __future__ import annotations

import numpy as np

from ..io.pairs import PairSample
from .pairs import lidar_pairs, rgbd_pairs


def simulated_pairs(kind: str, n: int, seed: int = 0, start: int = 0, **kwargs) -> list[PairSample]:
    """n deterministic simulated pairs: kind 'lidar' (KITTI rule) or 'rgbd' (3DMatch rule); with
    `start`, pairs start .. n - 1 of them only (each the same as in the whole set)."""
    if kind == "lidar":
        gen, benchmark, name = lidar_pairs(n, seed, start=start, **kwargs), "KITTI", f"sim_lidar_s{seed}"
    elif kind == "rgbd":
        gen, benchmark, name = rgbd_pairs(n, seed, start=start, **kwargs), "3DMatch", f"sim_rgbd_s{seed}"
    else:
        raise ValueError(f"unknown simulated kind '{kind}'; expected 'lidar' or 'rgbd'")
    out = []
    for i, p in enumerate(gen, start):
        out.append(
            PairSample(
                dataset=name,
                id=f"{kind}_{seed}_{i:03d}",
                benchmark=benchmark,
                kind=kind,
                source=p["source"],
                target=p["target"],
                T_target_source=np.asarray(p["T_target_source"], dtype=np.float64),
                overlap=p.get("meta", {}).get("overlap"),
            )
        )
    return out
