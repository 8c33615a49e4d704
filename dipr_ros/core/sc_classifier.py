"""SC Classifier: scores a stage's correspondences and decides early exit / local stop."""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from .config import ClassifierConfig
from .lgr import LGRResult


def spatial_consistency_score(ref_points: torch.Tensor, src_points: torch.Tensor, tolerance: float) -> int:
    """Size of the largest consistent star: max_i sum_j [| |x_i - x_j| - |y_i - y_j| | < tol].

    ref_points, src_points: (L, 3) corresponding points; the pair (i, i) is not counted.
    """
    if len(ref_points) < 2:
        return 0
    d = torch.cdist(src_points, src_points)
    d.sub_(torch.cdist(ref_points, ref_points)).abs_()  # (L, L)
    if d.device.type == "cpu":  # NumPy counts a CPU matrix about twice as fast
        return int(np.count_nonzero(d.numpy() < tolerance, axis=1).max()) - 1
    return int((d < tolerance).sum(dim=1).max()) - 1


def _top_inliers(result: LGRResult, cap: int):
    ref, src, score = (
        result.ref_corr_points[result.inlier_masks],
        result.src_corr_points[result.inlier_masks],
        result.corr_scores[result.inlier_masks],
    )
    if len(score) > cap:
        keep = score.topk(cap).indices
        ref, src = ref[keep], src[keep]
    return ref, src


def sc_metric(result: LGRResult, cfg: ClassifierConfig) -> float:
    """SC over the stage's inlier correspondences (at most cfg.max_correspondences, best first)."""
    ref, src = _top_inliers(result, cfg.max_correspondences)
    return float(spatial_consistency_score(ref, src, cfg.sc_distance))


def inlier_ratio_metric(result: LGRResult, cfg: ClassifierConfig) -> float:
    """Percentage of the stage's correspondences that are LGR inliers (0-100)."""
    n = len(result.corr_scores)
    return 0.0 if n == 0 else 100.0 * result.num_inliers / n


METRICS: dict[str, Callable[[LGRResult, ClassifierConfig], float]] = {
    "sc": sc_metric,
    "inlier_ratio": inlier_ratio_metric,
}


class SCClassifier:
    """Global exit threshold N_g and local stop thresholds N_l^i on a pluggable metric."""

    def __init__(self, cfg: ClassifierConfig):
        self.cfg = cfg
        self.metric = METRICS[cfg.metric]

    def score(self, result: LGRResult) -> float:
        """The stage's exit metric."""
        return self.metric(result, self.cfg) if result.valid else 0.0

    def exit_after_global(self, score: float) -> bool:
        """True when the global stage is good enough to stop (score >= N_g)."""
        return self.cfg.enabled and score >= self.cfg.global_threshold

    def stop_local(self, iteration: int, previous: float, current: float) -> bool:
        """True when local iteration `iteration` (1-based) dropped by more than N_l^i."""
        if not self.cfg.enabled:
            return False
        return previous - current > self.cfg.local_thresholds[iteration - 1]
