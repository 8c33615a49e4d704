"""Local-to-Global Registration: patch hypotheses by weighted Procrustes, the best of them refined by
re-weighted global Procrustes steps, and the refined one with the most global inliers. No RANSAC.

A patch's fit extrapolates its small rotation error over the whole scene: at 10-15 m between two
scans the right patch hypotheses miss most of the global inliers 30 m away, and an unrefined
wrong one can count more (real KITTI-raw pairs 14-15 m apart, acceptance off: 1 of 7 right with
the paper's one refined hypothesis, 7 of 7 refining 64 from twice the radius).

Works on the sparse list of point correspondences of all patch pairs (`Correspondences`); the
transform estimation runs in float64 whatever the dtype of the points.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .config import LGRConfig

PRESCORE_CORRESPONDENCES = 2048  # hypotheses are first ranked on this many correspondences
CONVERGENCE_STEPS = 20  # bound on the winner's further refinement steps


@dataclass
class Correspondences:
    """Point correspondences of C patch pairs (tensors on the pipeline device)."""

    ref: torch.Tensor  # (L, 3) target points
    src: torch.Tensor  # (L, 3) source points
    scores: torch.Tensor  # (L,) match scores in [0, 1]
    patch: torch.Tensor  # (L,) long, patch pair each correspondence came from
    num_patches: int  # C

    @classmethod
    def empty(cls, like: torch.Tensor, num_patches: int = 0) -> "Correspondences":
        z = like.new_zeros((0, 3))
        return cls(
            z, z.clone(), like.new_zeros(0), torch.zeros(0, dtype=torch.long, device=like.device), num_patches
        )

    @classmethod
    def cat(cls, parts: list["Correspondences"], like: torch.Tensor, num_patches: int) -> "Correspondences":
        """Concatenation of several groups' correspondences, in (patch, row, column) order."""
        if not parts:
            return cls.empty(like, num_patches)
        return cls(
            torch.cat([p.ref for p in parts]),
            torch.cat([p.src for p in parts]),
            torch.cat([p.scores for p in parts]),
            torch.cat([p.patch for p in parts]),
            num_patches,
        )

    def take(self, index: torch.Tensor) -> "Correspondences":
        return Correspondences(
            self.ref[index], self.src[index], self.scores[index], self.patch[index], self.num_patches
        )

    def __len__(self) -> int:
        return int(self.scores.shape[0])


@dataclass
class LGRResult:
    """Output of one LGR run (tensors on the pipeline device)."""

    transform: torch.Tensor  # (4, 4) float64 T_ref_src
    ref_corr_points: torch.Tensor  # (L, 3)
    src_corr_points: torch.Tensor  # (L, 3)
    corr_scores: torch.Tensor  # (L,)
    inlier_masks: torch.Tensor  # (L,) bool under the acceptance radius
    num_hypotheses: int
    valid: bool  # False when no patch pair gave a hypothesis
    num_node_correspondences: int = 0  # coarse correspondences that fed the patches (set by caller)

    @property
    def num_inliers(self) -> int:
        return int(self.inlier_masks.sum())


def mutual_topk_correspondences(
    score_mat: torch.Tensor, ref_masks: torch.Tensor, src_masks: torch.Tensor, topk: int, threshold: float
) -> torch.Tensor:
    """Mutual top-k entries above `threshold` of each patch-pair score matrix.

    score_mat (C, K, L), ref_masks (C, K), src_masks (C, L) -> corr mask (C, K, L) bool.
    """
    c, kr, ks = score_mat.shape
    k_row, k_col = min(topk, ks), min(topk, kr)
    row_top = torch.zeros_like(score_mat, dtype=torch.bool)
    row_top.scatter_(2, score_mat.topk(k_row, dim=2).indices, True)
    col_top = torch.zeros_like(score_mat, dtype=torch.bool)
    col_top.scatter_(1, score_mat.topk(k_col, dim=1).indices, True)
    valid = ref_masks[:, :, None] & src_masks[:, None, :]
    return row_top & col_top & valid & (score_mat > threshold)


def patch_correspondences(
    ref_pts: torch.Tensor,
    src_pts: torch.Tensor,
    ref_masks: torch.Tensor,
    src_masks: torch.Tensor,
    score_mat: torch.Tensor,
    cfg: LGRConfig,
    patch_ids: torch.Tensor | None = None,
) -> Correspondences:
    """Mutual top-k point correspondences of C patch pairs.

    ref_pts (C, K, 3), src_pts (C, L, 3), masks (C, K) / (C, L), score_mat (C, K, L);
    patch_ids (C,) numbers the pairs (default 0..C-1).
    """
    corr = mutual_topk_correspondences(
        score_mat, ref_masks, src_masks, cfg.topk, cfg.score_threshold
    )  # (C, K, L)
    b, i, j = torch.nonzero(corr, as_tuple=True)
    patch = b if patch_ids is None else patch_ids[b]
    return Correspondences(ref_pts[b, i], src_pts[b, j], score_mat[b, i, j], patch, len(score_mat))


def patch_hypotheses(corr: Correspondences, min_correspondences: int) -> torch.Tensor:
    """Weighted rigid fit (H, 4, 4) float64 of every patch pair with enough correspondences,
    in patch order."""
    dev = corr.scores.device
    c = corr.num_patches
    per_patch = torch.bincount(corr.patch, minlength=c)  # (C,)
    good = per_patch >= min_correspondences
    w = corr.scores.double()  # (L,)
    ref, src = corr.ref.double(), corr.src.double()
    w_sum = torch.zeros(c, dtype=torch.float64, device=dev).index_add_(0, corr.patch, w).clamp(min=1e-8)
    ref_c = torch.zeros(c, 3, dtype=torch.float64, device=dev).index_add_(0, corr.patch, ref * w[:, None])
    src_c = torch.zeros(c, 3, dtype=torch.float64, device=dev).index_add_(0, corr.patch, src * w[:, None])
    outer = (src[:, :, None] * ref[:, None, :] * w[:, None, None]).reshape(-1, 9)  # (L, 9)
    H = torch.zeros(c, 9, dtype=torch.float64, device=dev).index_add_(0, corr.patch, outer).view(c, 3, 3)
    ref_c, src_c, H, w_sum = ref_c[good], src_c[good], H[good], w_sum[good]
    ref_c, src_c = ref_c / w_sum[:, None], src_c / w_sum[:, None]
    H = H / w_sum[:, None, None] - src_c[:, :, None] * ref_c[:, None, :]  # sum_l w (s - s_c)(r - r_c)^T
    return _rigid_from_cross_covariance(H, src_c, ref_c)


def _rigid_from_cross_covariance(H: torch.Tensor, src_c: torch.Tensor, ref_c: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) proper rigid transforms from cross-covariances H (B, 3, 3) and centroids (B, 3)."""
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(1, 2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1))
    R = V @ D @ U.transpose(1, 2)
    T = torch.eye(4, dtype=H.dtype, device=H.device).repeat(len(H), 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = ref_c - (R @ src_c[:, :, None])[:, :, 0]
    return T


def _residual_terms(src: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """(L, 16) per-correspondence terms of |R s + t - r|^2 that do not depend on (R, t)."""
    s, r = src.double(), ref.double()  # (L, 3)
    return torch.cat([(r[:, :, None] * s[:, None, :]).reshape(-1, 9), s, r, torch.ones_like(s[:, :1])], dim=1)


def squared_residuals(
    hyps: torch.Tensor, src: torch.Tensor, ref: torch.Tensor, terms: torch.Tensor | None = None
) -> torch.Tensor:
    """|R s + t - r|^2 (H, L) of every correspondence under each of H transforms (H, 4, 4), one
    matrix product (float64; `terms` = _residual_terms(src, ref) when already computed):

    |R s + t - r|^2 = |s|^2 + |r|^2 + |t|^2 + 2 (R^T t).s - 2 vec(R).vec(r s^T) - 2 t.r
    """
    R, t = hyps[:, :3, :3], hyps[:, :3, 3]  # (H, 3, 3), (H, 3)
    s, r = src.double(), ref.double()  # (L, 3)
    terms = _residual_terms(s, r) if terms is None else terms  # (L, 16)
    coeff = torch.cat(
        [
            -2.0 * R.reshape(-1, 9),
            2.0 * (R.transpose(1, 2) @ t[:, :, None])[:, :, 0],
            -2.0 * t,
            (t * t).sum(1, keepdim=True),
        ],
        dim=1,
    )  # (H, 16)
    return coeff @ terms.T + ((s * s).sum(1) + (r * r).sum(1))[None]  # (H, L)


def inlier_counts(hyps: torch.Tensor, src: torch.Tensor, ref: torch.Tensor, r2: float) -> torch.Tensor:
    """Correspondences within sqrt(r2) under each of H transforms (H, 4, 4): (H,)."""
    return (squared_residuals(hyps, src, ref) < r2).sum(dim=1)


def refine_hypotheses(
    hyps: torch.Tensor,
    corr: "Correspondences",
    r2: float,
    first_r2: float,
    steps: int,
    until_stable: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-weighted global Procrustes on each of H hypotheses (H, 4, 4) at once: every step refits
    each to its inliers (within sqrt(first_r2) for the first step, sqrt(r2) after), weighted by
    the match scores. `until_stable` (one hypothesis): stop early once the inliers no longer
    change, or keep the last transform with >= 3 of them. Returns the transforms (H, 4, 4) and
    their inliers within sqrt(r2) (H, L) bool."""
    src, ref = corr.src.double(), corr.ref.double()  # (L, 3)
    terms = _residual_terms(src, ref)  # (L, 16): r s^T, s, r, 1
    # weighted sums of r s^T, s, r and of the weights, in one product with a (H, L) weight matrix
    weighted = torch.cat([terms[:, :15], torch.ones_like(src[:, :1])], dim=1) * corr.scores.double()[:, None]
    T = hyps
    inliers = squared_residuals(T, src, ref, terms) < (first_r2 if steps else r2)  # (H, L)
    for _ in range(steps):
        w = inliers.double()  # (H, L)
        sums = w @ weighted  # (H, 16)
        enough = w.sum(1) >= 3  # (H,) a refit needs 3 correspondences
        w_sum = sums[:, 15:16].clamp(min=1e-12)  # (H, 1)
        src_c, ref_c = sums[:, 9:12] / w_sum, sums[:, 12:15] / w_sum  # (H, 3)
        # sum w (s - s_c)(r - r_c)^T; terms hold r s^T, so transpose to s r^T
        H = (sums[:, :9] / w_sum).view(-1, 3, 3).transpose(1, 2) - src_c[:, :, None] * ref_c[:, None, :]
        T_next = torch.where(enough[:, None, None], _rigid_from_cross_covariance(H, src_c, ref_c), T)
        nxt = squared_residuals(T_next, src, ref, terms) < r2
        if until_stable and int(nxt.sum()) < 3:
            break
        stable = until_stable and bool(torch.equal(nxt, inliers))
        T, inliers = T_next, nxt
        if stable:
            break
    return T, inliers


def register_correspondences(
    corr: Correspondences, cfg: LGRConfig, prescore: int = PRESCORE_CORRESPONDENCES
) -> LGRResult:
    """LGR over the correspondences of C patch pairs."""
    dev = corr.scores.device
    eye = torch.eye(4, dtype=torch.float64, device=dev)
    # 1. one hypothesis per patch pair with enough correspondences
    hyps = patch_hypotheses(corr, cfg.min_local_correspondences)  # (H, 4, 4)
    if len(hyps) == 0:
        return LGRResult(
            eye,
            corr.ref,
            corr.src,
            corr.scores,
            torch.zeros(len(corr), dtype=torch.bool, device=dev),
            0,
            False,
        )
    # 2. the hypotheses with the most global inliers, counted on an evenly strided subset
    r2 = cfg.acceptance_radius**2
    stride = max(1, len(corr) // prescore)
    counts = inlier_counts(hyps, corr.src[::stride], corr.ref[::stride], r2)  # (H,)
    order = torch.sort(counts, descending=True, stable=True).indices  # ties: patch order
    best = hyps[order[: cfg.refined_hypotheses]]  # (B, 4, 4)
    # 3. each refined by re-weighted global Procrustes on its inliers, from a wider radius first;
    #    the one with the most inliers wins (refining on a subset, or fewer steps, loses far
    #    pairs: real KITTI-raw 14-15 m apart 6 or 4 of 7 against 7)
    first_r2 = (cfg.first_refinement_radius * cfg.acceptance_radius) ** 2
    refined, inliers = refine_hypotheses(best, corr, r2, first_r2, cfg.num_refinement_steps)
    win = int(torch.argmax(inliers.sum(1)))  # the first of equals
    # 4. the winner refined until its inliers no longer change: near-equal candidates (one
    #    CPU's last digits may pick the other) end at the same transform
    steps = CONVERGENCE_STEPS if cfg.num_refinement_steps else 0
    T, inliers = refine_hypotheses(refined[win : win + 1], corr, r2, r2, steps, until_stable=True)
    return LGRResult(T[0], corr.ref, corr.src, corr.scores, inliers[0], len(hyps), True)


def local_to_global_registration(
    ref_knn_points: torch.Tensor,
    src_knn_points: torch.Tensor,
    ref_knn_masks: torch.Tensor,
    src_knn_masks: torch.Tensor,
    score_mat: torch.Tensor,
    cfg: LGRConfig,
) -> LGRResult:
    """LGR over C dense patch pairs: points (C, K, 3) / (C, L, 3), masks, scores (C, K, L)."""
    corr = patch_correspondences(ref_knn_points, src_knn_points, ref_knn_masks, src_knn_masks, score_mat, cfg)
    return register_correspondences(corr, cfg)
