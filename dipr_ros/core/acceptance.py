"""Acceptance of a registration: measures that separate right from wrong results (inlier count and
ratio, SC score, overlap and residual of the aligned fine levels, how well the overlap constrains
every direction), and the calibrated checks on them (thresholds per preset, `acceptance.*`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import threads
from .config import AcceptanceConfig
from .geometry import apply_transform


@dataclass
class Acceptance:
    """The measures of one result (all computed whether or not a check fails)."""

    inliers: int  # LGR inliers of the kept stage
    inlier_ratio: float  # inliers / correspondences of the kept stage
    sc_score: float  # SC score of the kept stage's inliers
    sc_fraction: float  # sc_score / fine points of the smaller cloud
    # sc_score / the most it could be: min(correspondences, classifier.max_correspondences); it
    # does not grow with the clouds' point counts (benchmarks/bench_acceptance_sensors.py)
    sc_ratio: float
    overlap: float  # fraction of source fine points within overlap_radius of a target one
    residual: float  # RMS distance (m) of those pairs
    constraint: float  # weakest / strongest eigenvalue of the overlap's translational information
    weak_direction: tuple  # unit vector (target frame) of the weakest translational constraint

    def values(self) -> dict:
        """Diagnostic key / values (acceptance.*)."""
        return {
            f"acceptance.{k}": (
                f"{v:.4g}"
                if isinstance(v, float)
                else " ".join(f"{x:.3f}" for x in v)
                if isinstance(v, tuple)
                else str(v)
            )
            for k, v in asdict(self).items()
        }


def measure(
    lgr,
    sc: float,
    T: np.ndarray,
    ref_fine: np.ndarray,
    ref_tree,
    ref_normals: np.ndarray,
    src_fine: np.ndarray,
    cfg: AcceptanceConfig,
    sc_cap: int,
) -> Acceptance:
    """The measures of transform T (4, 4) between the (centred) fine levels of source and target;
    `sc` is the SC score of the stage's inliers, scored on at most `sc_cap` of them."""
    n_corr = int(len(lgr.corr_scores))
    inliers = lgr.num_inliers
    moved = apply_transform(src_fine, T)  # (N_s, 3)
    dist, idx = ref_tree.query(moved, k=1, distance_upper_bound=cfg.overlap_radius, workers=threads.workers())
    near = np.isfinite(dist)
    overlap = float(near.mean()) if len(near) else 0.0
    residual = float(np.sqrt(np.mean(dist[near] ** 2))) if near.any() else float("inf")
    constraint, weak = translational_constraint(ref_normals[idx[near]])
    smaller = max(1, min(len(ref_fine), len(src_fine)))
    return Acceptance(
        inliers,
        inliers / n_corr if n_corr else 0.0,
        float(sc),
        float(sc) / smaller,
        float(sc) / min(n_corr, sc_cap) if n_corr else 0.0,
        overlap,
        residual,
        constraint,
        weak,
    )


def translational_constraint(normals: np.ndarray) -> tuple[float, tuple]:
    """(lambda_min / lambda_max of sum n n^T, eigenvector of lambda_min) of point-to-plane normals.

    Near 0: the surfaces do not fix a translation along that direction (a corridor, a tunnel).
    """
    if len(normals) < 3:
        return 0.0, (0.0, 0.0, 0.0)
    vals, vecs = np.linalg.eigh(normals.T @ normals)  # ascending
    return float(vals[0] / max(vals[2], 1e-12)), tuple(float(x) for x in vecs[:, 0])


def check(acc: Acceptance, cfg: AcceptanceConfig) -> str:
    """The first failed check, named with its value and threshold, or ''."""
    if acc.inlier_ratio < cfg.min_inlier_ratio:
        return (
            f"inlier ratio {acc.inlier_ratio:.3f} of the final correspondences < "
            f"acceptance.min_inlier_ratio {cfg.min_inlier_ratio:g}"
        )
    if acc.sc_fraction < cfg.min_sc_fraction:
        return (
            f"SC score {acc.sc_score:.0f} ({acc.sc_fraction:.3f} of the fine points) < "
            f"acceptance.min_sc_fraction {cfg.min_sc_fraction:g}"
        )
    if acc.sc_ratio < cfg.min_sc_ratio:
        return (
            f"SC score {acc.sc_score:.0f} ({acc.sc_ratio:.3f} of the correspondences scored) < "
            f"acceptance.min_sc_ratio {cfg.min_sc_ratio:g}"
        )
    if acc.overlap < cfg.min_overlap:
        return f"overlap {acc.overlap:.3f} of the aligned clouds < acceptance.min_overlap {cfg.min_overlap:g}"
    if acc.constraint < cfg.min_constraint:
        w = ", ".join(f"{x:.2f}" for x in acc.weak_direction)
        return (
            f"degenerate geometry: the overlap barely constrains translation along ({w}) "
            f"(constraint {acc.constraint:.4f} < acceptance.min_constraint {cfg.min_constraint:g})"
        )
    return ""
