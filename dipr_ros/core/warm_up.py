"""Warm-up: one throwaway run of every stage before the first real scan.

A fresh process pays once for what the first registration touches (torch's kernels and allocator,
lazily imported SciPy parts, the KD-tree and linear-algebra code paths): on a KITTI scan the first
scan and the first global step take about twice their steady time, long enough for a 10 Hz stream
to drop scans. Running a small synthetic drive through a throwaway ScanOdometry of the same
pipeline beforehand moves that cost to start-up. Nothing of the caller's state is touched.
"""

from __future__ import annotations

import time

import numpy as np

from .config import OdometryConfig, PyramidConfig
from .odometry import ScanOdometry
from .pipeline import DiprPipeline

SCANS = 3  # first scan (keyframe), global step, prior step
STEP_M = 0.5  # forward motion between the synthetic scans


def synthetic_scan(seed: int = 0) -> np.ndarray:
    """(N, 3) float64 points of a small street-like scene in a sensor frame 1.7 m above a ground
    plane: a 27 x 16 m stretch of ground closed by a wall along it and two across, 40 box-shaped
    clusters (42k points). Closed so that its surfaces fix the motion in every direction well
    enough for every preset's acceptance (translational constraint > 0.16 once scaled to it, the
    strictest preset's threshold)."""
    rng = np.random.default_rng(seed)
    ground = np.c_[rng.uniform([-15.0, -8.0], [12.0, 8.0], (20000, 2)), rng.normal(-1.7, 0.02, 20000)]
    side = np.c_[rng.uniform(-15.0, 12.0, 5000), rng.normal(8.0, 0.02, 5000), rng.uniform(-1.7, 3.0, 5000)]
    front = np.c_[
        rng.choice([-15.0, 12.0], 10000) + rng.normal(0.0, 0.02, 10000),
        rng.uniform(-8.0, 8.0, 10000),
        rng.uniform(-1.7, 3.0, 10000),
    ]
    centres = np.c_[rng.uniform([-12.0, -6.0], [10.0, 6.0], (40, 2)), np.full(40, -1.0)]  # (40, 3)
    boxes = (centres[:, None, :] + rng.uniform(-0.5, 0.5, (40, 300, 3))).reshape(-1, 3)
    return np.concatenate([ground, side, front, boxes])


def warm_up(pipeline: DiprPipeline, config: OdometryConfig | None = None) -> float:
    """Run the synthetic drive through a throwaway ScanOdometry on `pipeline` (odometry settings
    `config`, default the pipeline's); returns the seconds it took. A failed registration is no
    error here: only the code paths matter."""
    t0 = time.perf_counter()
    odo = ScanOdometry(pipeline, config)
    # the scene is street-sized for the default (kitti) voxels, scaled with the preset's
    scale = pipeline.cfg.pyramid.voxel_size / PyramidConfig().voxel_size
    scan = synthetic_scan() * scale
    for k in range(SCANS):
        odo.step(scan - np.array([STEP_M * scale * k, 0.0, 0.0]), stamp=0.1 * k)
    return time.perf_counter() - t0


__all__ = ["synthetic_scan", "warm_up"]
