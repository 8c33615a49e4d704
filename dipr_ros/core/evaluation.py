"""The paper's metrics and success rules applied to one registration result."""

from __future__ import annotations

import numpy as np

from .geometry import (
    apply_transform,
    overlap_mask,
    registration_rmse,
    relative_rotation_error,
    relative_translation_error,
)

LIDAR_BENCHMARKS = ("KITTI", "LiDAR")
RGBD_BENCHMARKS = ("3DMatch", "3DLoMatch")
# inlier-ratio radius of output correspondences (GeoTransformer: 0.1 m indoor, 0.6 m outdoor)
IR_RADIUS = {"KITTI": 0.6, "LiDAR": 0.6, "3DMatch": 0.1, "3DLoMatch": 0.1}
RMSE_OVERLAP_RADIUS = 0.0375


def preset_for_benchmark(benchmark: str) -> str:
    """Default preset of a benchmark name."""
    return {"KITTI": "kitti", "LiDAR": "kitti", "3DMatch": "3dmatch", "3DLoMatch": "3dlomatch"}[benchmark]


def inlier_ratio(corr_source: np.ndarray, corr_target: np.ndarray, T_gt: np.ndarray, radius: float) -> float:
    """Fraction of correspondences within `radius` after ground-truth alignment."""
    if len(corr_source) == 0:
        return 0.0
    err = np.linalg.norm(apply_transform(corr_source, T_gt) - corr_target, axis=1)
    return float((err < radius).mean())


def evaluate(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    benchmark: str,
    source: np.ndarray | None = None,
    target: np.ndarray | None = None,
    corr_source: np.ndarray | None = None,
    corr_target: np.ndarray | None = None,
    registered: bool = True,
) -> dict:
    """RRE (deg), RTE (m), RMSE (m, rgbd), IR and success by the benchmark's rule.

    LiDAR / KITTI: success = RRE < 5 deg and RTE < 2 m. 3DMatch / 3DLoMatch: RMSE < 0.2 m over
    the source points whose nearest target point after GT alignment is within 3.75 cm.
    """
    if benchmark not in LIDAR_BENCHMARKS + RGBD_BENCHMARKS:
        raise ValueError(f"unknown benchmark '{benchmark}'")
    out = {
        "rre_deg": relative_rotation_error(T_est, T_gt),
        "rte_m": relative_translation_error(T_est, T_gt),
        "rmse_m": None,
        "ir": None,
    }
    if source is not None and target is not None:
        mask = overlap_mask(source, target, T_gt, RMSE_OVERLAP_RADIUS)
        out["rmse_m"] = registration_rmse(source, T_est, T_gt, mask if mask.any() else None)
    if corr_source is not None and corr_target is not None:
        out["ir"] = inlier_ratio(corr_source, corr_target, T_gt, IR_RADIUS[benchmark])
    if benchmark in LIDAR_BENCHMARKS:
        ok = out["rre_deg"] < 5.0 and out["rte_m"] < 2.0
    else:
        ok = out["rmse_m"] is not None and out["rmse_m"] < 0.2
    out["success"] = bool(ok and registered)
    return out
