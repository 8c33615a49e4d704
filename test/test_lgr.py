"""dipr_ros.core.lgr: mutual top-k, patch hypotheses, global re-weighted refinement."""

import inspect

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from dipr_ros.core.config import LGRConfig
from dipr_ros.core.geometry import inverse_transform, relative_rotation_error, relative_translation_error
from dipr_ros.core.lgr import local_to_global_registration, mutual_topk_correspondences
from dipr_ros.core.ops import voxel_grid

from conftest import random_transform, structured_scene, transform_points
from numerics import PHYSICAL_TOLERANCE, quaternion_rotation_atol, reduction_atol, weighted_fit_atol

F64 = np.float64
ROTATION_ATOL = quaternion_rotation_atol(F64)  # random_transform's rotation, entrywise


def _t(x, dtype=torch.float64):
    return torch.as_tensor(np.asarray(x), dtype=dtype)


# ---------------------------------------------------------------------------------------------
# mutual top-k


def _brute_mutual(S, rm, sm, k, thr):
    C, KR, KS = S.shape
    out = np.zeros_like(S, dtype=bool)
    for c in range(C):
        for i in range(KR):
            row_top = set(np.argsort(-S[c, i])[: min(k, KS)])
            for j in range(KS):
                col_top = set(np.argsort(-S[c, :, j])[: min(k, KR)])
                out[c, i, j] = j in row_top and i in col_top and rm[c, i] and sm[c, j] and S[c, i, j] > thr
    return out


@pytest.mark.parametrize("k", [1, 2, 3])
def test_mutual_topk_against_brute_force(k):
    rng = np.random.default_rng(0)
    C, KR, KS = 4, 9, 7  # non-square on purpose
    S = rng.uniform(size=(C, KR, KS))
    rm = rng.uniform(size=(C, KR)) > 0.2
    sm = rng.uniform(size=(C, KS)) > 0.2
    S = S * rm[:, :, None] * sm[:, None, :]  # padding scores are zero, as the matchers produce
    got = mutual_topk_correspondences(_t(S), _t(rm, torch.bool), _t(sm, torch.bool), k, 0.3).numpy()
    exp = _brute_mutual(S, rm, sm, k, 0.3)
    assert got.any()
    np.testing.assert_array_equal(got, exp)


def test_mutual_topk_threshold_and_k_larger_than_patch():
    S = torch.tensor([[[0.9, 0.2], [0.8, 0.04]]], dtype=torch.float64)
    ones = torch.ones(1, 2, dtype=torch.bool)
    got = mutual_topk_correspondences(S, ones, ones, 5, 0.05)
    assert got.tolist() == [[[True, True], [True, False]]]  # 0.04 below threshold
    got = mutual_topk_correspondences(S, ones, ones, 1, 0.05)
    # (1, 0) is row 1's best but column 0 prefers row 0: not mutual
    assert got.tolist() == [[[True, False], [False, False]]]


# ---------------------------------------------------------------------------------------------
# synthetic patch pairs


def _patch_problem(seed=0, C=8, K=24, noise=0.005, inlier_fracs=(1.0, 0.9, 0.6, 0.5, 0.35, 0.25, 0.1, 0.0)):
    """C patch pairs of K points from the structured scene; src = T_gt^-1 ref (+ noise).

    In patch c a fraction inlier_fracs[c] of the ref points get their best score on their true
    source partner, the others on a wrong point of the patch at least 1 m away. Scores of
    true matches are in [0.3, 0.9], of wrong ones in [0.3, 0.9], background < 0.02.
    """
    rng = np.random.default_rng(seed)
    fine = voxel_grid(structured_scene(seed=seed, n_points=20000), 0.3)
    tree = cKDTree(fine)
    centres = fine[rng.choice(len(fine), size=C, replace=False)]
    _, nn = tree.query(centres, k=K)  # (C, K) local patches
    T_gt = random_transform(rng, max_translation=10.0)
    ref = fine[nn]  # (C, K, 3)
    src_true = transform_points(ref.reshape(-1, 3), inverse_transform(T_gt)).reshape(C, K, 3)
    src_true += rng.normal(scale=noise, size=src_true.shape)
    perm = np.stack([rng.permutation(K) for _ in range(C)])  # src slot -> ref index
    src = np.take_along_axis(src_true, perm[..., None], axis=1)
    inv = np.argsort(perm, axis=1)  # ref index -> src slot
    S = rng.uniform(0.0, 0.02, size=(C, K, K))
    truth = np.zeros((C, K, K), dtype=bool)
    used = np.zeros((C, K), dtype=bool)
    for c in range(C):
        n_in = int(round(inlier_fracs[c] * K))
        order = rng.permutation(K)
        for r, i in enumerate(order):
            if r < n_in:
                j = inv[c, i]
                truth[c, i, j] = True
            else:  # a wrong partner at least 1 m from the true one, not used yet
                far = np.linalg.norm(ref[c] - ref[c, i], axis=1) > 1.0
                cand = [inv[c, m] for m in np.nonzero(far)[0] if not used[c, inv[c, m]]]
                if not cand:
                    continue
                j = cand[rng.integers(len(cand))]
            used[c, j] = True
            S[c, i, j] = rng.uniform(0.3, 0.9)
    masks = np.ones((C, K), dtype=bool)
    return dict(ref=ref, src=src, S=S, masks=masks, T_gt=T_gt, truth=truth)


def _run(p, cfg, dtype=torch.float64):
    m = _t(p["masks"], torch.bool)
    return local_to_global_registration(
        _t(p["ref"], dtype), _t(p["src"], dtype), m, m, _t(p["S"], dtype), cfg
    )


def test_lgr_recovers_transform_with_half_outliers():
    p = _patch_problem()
    cfg = LGRConfig(topk=2, score_threshold=0.05, acceptance_radius=0.1)
    res = _run(p, cfg)
    assert res.valid and res.num_hypotheses >= 6
    L = len(res.corr_scores)
    # correspondences = the planted high-score entries (background is below the threshold)
    n_planted = int((p["S"] > 0.05).sum())
    assert L == n_planted
    frac_out = 1.0 - p["truth"].sum() / L
    assert 0.4 < frac_out < 0.6, frac_out
    T = res.transform.numpy()
    assert relative_rotation_error(T, p["T_gt"]) < 0.2
    assert relative_translation_error(T, p["T_gt"]) < 0.01
    # inlier mask = correspondences within the acceptance radius under the ground truth
    resid = np.linalg.norm(
        transform_points(res.src_corr_points.numpy(), p["T_gt"]) - res.ref_corr_points.numpy(), axis=1
    )
    assert (resid[res.inlier_masks.numpy()] < 0.05).all()
    np.testing.assert_array_equal(res.inlier_masks.numpy(), resid < 0.1)
    assert res.num_inliers == int(p["truth"].sum())
    # scores and points are the entries of the correspondence matrix (gathered: exact)
    b, i, j = np.nonzero(p["S"] > 0.05)
    np.testing.assert_array_equal(np.sort(res.corr_scores.numpy()), np.sort(p["S"][b, i, j]))


def test_lgr_float32():
    """float32 points: the correspondences stay float32, the transform is estimated in float64."""
    p = _patch_problem(seed=1)
    res = _run(p, LGRConfig(topk=2, score_threshold=0.05, acceptance_radius=0.1), torch.float32)
    T = res.transform.numpy()
    assert res.transform.dtype == torch.float64 and res.ref_corr_points.dtype == torch.float32
    assert relative_rotation_error(T, p["T_gt"]) < 0.3
    assert relative_translation_error(T, p["T_gt"]) < 0.02


@pytest.mark.numerics
def test_lgr_best_hypothesis_without_refinement():
    """num_refinement_steps=0: the output is the patch hypothesis with the most global inliers."""
    from dipr_ros.core.lgr import patch_correspondences

    p = _patch_problem(seed=2, noise=0.0)
    cfg = LGRConfig(topk=1, score_threshold=0.05, acceptance_radius=0.1, num_refinement_steps=0)
    res = _run(p, cfg)
    # the all-inlier patch 0 is exact: it has every inlier of every patch. Its fit (lgr's
    # uncentred H) against T_gt: src = T_gt^-1 ref up to R's distance from a rotation (times
    # |ref - t|) and transform_points / inverse_transform's 3- and 4-term sums
    m = _t(p["masks"], torch.bool)
    corr = patch_correspondences(_t(p["ref"]), _t(p["src"]), m, m, _t(p["S"]), cfg)
    sel = (corr.patch == 0).numpy()
    src0, ref0, w0 = corr.src.numpy()[sel], corr.ref.numpy()[sel], corr.scores.numpy()[sel]
    t = p["T_gt"][:3, 3]
    mag = np.abs(ref0).max() + 2 * np.abs(t).max()
    data = 3 * ROTATION_ATOL * mag + reduction_atol(F64, 4, mag)
    rot_atol, trans_atol = weighted_fit_atol(src0, ref0, w0, F64, data, ROTATION_ATOL, t, centred=False)
    T = res.transform.numpy()
    np.testing.assert_allclose(T[:3, :3], p["T_gt"][:3, :3], rtol=0, atol=rot_atol)
    np.testing.assert_allclose(T[:3, 3], t, rtol=0, atol=trans_atol)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    assert res.num_inliers == int(p["truth"].sum())


def test_lgr_refinement_fixes_a_noisy_best_patch():
    """With the clean patch removed, the best hypothesis is contaminated; refinement cleans it."""
    fracs = (0.85, 0.75, 0.5, 0.4, 0.25, 0.1, 0.0, 0.0)
    p = _patch_problem(seed=3, inlier_fracs=fracs, K=32)
    base = LGRConfig(topk=1, score_threshold=0.05, acceptance_radius=0.15, num_refinement_steps=0)
    r0 = _run(p, base)
    r5 = _run(p, LGRConfig(topk=1, score_threshold=0.05, acceptance_radius=0.15, num_refinement_steps=5))
    e0 = relative_translation_error(r0.transform.numpy(), p["T_gt"])
    e5 = relative_translation_error(r5.transform.numpy(), p["T_gt"])
    assert e5 < 0.01
    assert r5.num_inliers >= r0.num_inliers
    assert r5.num_inliers == int(p["truth"].sum())
    assert e0 > 0.005 and e5 < e0 / 5  # the contaminated hypothesis is cm-off; refinement is not


def test_lgr_invalid_when_no_patch_has_enough_correspondences():
    p = _patch_problem(seed=4, C=3, K=10, inlier_fracs=(1.0, 1.0, 1.0))
    # keep only 2 planted entries per patch: below min_local_correspondences = 3
    S = p["S"].copy()
    for c in range(3):
        hi = np.argwhere(S[c] > 0.05)
        for i, j in hi[2:]:
            S[c, i, j] = 0.01
    p["S"] = S
    res = _run(p, LGRConfig(topk=1, score_threshold=0.05, min_local_correspondences=3))
    assert not res.valid
    assert res.num_hypotheses == 0
    np.testing.assert_array_equal(res.transform.numpy(), np.eye(4))
    assert len(res.corr_scores) == 6 and not res.inlier_masks.any() and res.num_inliers == 0
    # nothing above the threshold at all
    p["S"] = np.full_like(S, 0.01)
    res = _run(p, LGRConfig(topk=1, score_threshold=0.05))
    assert not res.valid and len(res.corr_scores) == 0


def test_lgr_respects_masks():
    p = _patch_problem(seed=5)
    rm = p["masks"].copy()
    rm[:, ::2] = False  # pad half of the ref points
    S = p["S"] * rm[:, :, None]
    res = local_to_global_registration(
        _t(p["ref"]),
        _t(p["src"]),
        _t(rm, torch.bool),
        _t(p["masks"], torch.bool),
        _t(S),
        LGRConfig(topk=2, score_threshold=0.05, acceptance_radius=0.1),
    )
    ref_pts = res.ref_corr_points.numpy()
    allowed = p["ref"][rm]
    d = cKDTree(allowed).query(ref_pts)[0]
    assert (d == 0).all()  # gathered copies of allowed points
    assert len(ref_pts) == int((S > 0.05).sum())


# ---------------------------------------------------------------------------------------------
# sparse building blocks


def test_inlier_counts_equal_brute_force():
    from dipr_ros.core.lgr import inlier_counts

    rng = np.random.default_rng(7)
    src = rng.uniform(-30, 30, size=(500, 3))
    hyps = np.stack([random_transform(rng, max_translation=2.0) for _ in range(20)])
    hyps[0] = np.eye(4)
    ref = src + rng.normal(scale=0.5, size=src.shape)  # identity is roughly right
    got = inlier_counts(_t(hyps), _t(src), _t(ref), 0.6**2).numpy()
    moved = np.einsum("hij,nj->hni", hyps[:, :3, :3], src) + hyps[:, None, :3, 3]
    exp = (((moved - ref[None]) ** 2).sum(-1) < 0.36).sum(1)
    np.testing.assert_array_equal(got, exp)
    assert got[0] > 100


@pytest.mark.numerics
def test_patch_hypotheses_equal_dense_weighted_fits():
    from dipr_ros.core.geometry import weighted_procrustes
    from dipr_ros.core.lgr import patch_correspondences, patch_hypotheses

    p = _patch_problem(seed=6)
    m = _t(p["masks"], torch.bool)
    cfg = LGRConfig(topk=2, score_threshold=0.05)
    corr = patch_correspondences(_t(p["ref"]), _t(p["src"]), m, m, _t(p["S"]), cfg)
    hyps = patch_hypotheses(corr, 3).numpy()
    counts = np.bincount(corr.patch.numpy(), minlength=len(p["S"]))
    good = np.nonzero(counts >= 3)[0]
    assert len(hyps) == len(good) > 0
    eps = inspect.signature(weighted_procrustes).parameters["eps"].default
    for h, c in zip(hyps, good):
        sel = corr.patch == int(c)
        exp = weighted_procrustes(corr.src[sel], corr.ref[sel], corr.scores[sel]).numpy()
        # two fits of the same weighted optimum: lgr's uncentred H, the dense centred one (whose
        # eps scales the centroids by W / (W + eps))
        args = (corr.src[sel].numpy(), corr.ref[sel].numpy(), corr.scores[sel].numpy(), F64)
        sparse = weighted_fit_atol(*args, t=h[:3, 3], centred=False)
        dense = weighted_fit_atol(*args, t=h[:3, 3], eps=eps)
        np.testing.assert_allclose(h[:3, :3], exp[:3, :3], rtol=0, atol=sparse[0] + dense[0])
        np.testing.assert_allclose(h[:3, 3], exp[:3, 3], rtol=0, atol=sparse[1] + dense[1])
        np.testing.assert_array_equal(h[3], exp[3])


# ---------------------------------------------------------------------------------------------
# refining several hypotheses (far pairs)


def _rotation_about(axis_point: np.ndarray, angle_deg: float) -> np.ndarray:
    """A rotation by angle_deg about the vertical axis through axis_point (4, 4)."""
    a = np.radians(angle_deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = axis_point - T[:3, :3] @ axis_point
    return T


def _far_pair_correspondences(seed: int = 0):
    """A right patch whose own fit is 3 deg off (about its centre), a compact wrong patch with
    more correspondences, and 200 right correspondences 25-40 m from the right patch, each in a
    patch of its own (too few for a hypothesis): the far-pair case of bench_far_pairs.py."""
    from dipr_ros.core.lgr import Correspondences

    rng = np.random.default_rng(seed)
    T_gt = random_transform(rng, max_translation=5.0)
    centre = np.array([0.0, 0.0, 1.0])
    T_a = T_gt @ _rotation_about(centre, 3.0)  # the right patch's exact fit
    T_w = T_gt.copy()
    T_w[:3, 3] += [10.0, -6.0, 0.0]  # a wrong transform
    src_a = centre + rng.uniform(-1.0, 1.0, (20, 3))
    src_b = np.array([-15.0, 20.0, 1.0]) + rng.uniform(-1.0, 1.0, (40, 3))
    r, phi = rng.uniform(25.0, 40.0, 200), rng.uniform(0, 2 * np.pi, 200)
    src_far = np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(0.0, 5.0, 200)], axis=1)
    src = np.concatenate([src_a, src_b, src_far])
    ref = np.concatenate(
        [transform_points(src_a, T_a), transform_points(src_b, T_w), transform_points(src_far, T_gt)]
    )
    patch = np.concatenate([np.zeros(20), np.ones(40), 2 + np.arange(200)]).astype(np.int64)
    corr = Correspondences(
        torch.from_numpy(ref),
        torch.from_numpy(src),
        torch.ones(len(src), dtype=torch.float64),
        torch.from_numpy(patch),
        202,
    )
    return corr, T_gt, T_w


def test_refining_several_hypotheses_from_a_wider_radius_finds_the_far_pair():
    from dipr_ros.core.lgr import register_correspondences

    corr, T_gt, T_w = _far_pair_correspondences()
    paper = LGRConfig(acceptance_radius=1.2, refined_hypotheses=1, first_refinement_radius=1.0)
    res = register_correspondences(corr, paper)
    # the wrong patch has the most inliers unrefined (40 against 20) and is the one refined
    assert res.num_inliers == 40
    assert relative_translation_error(res.transform.numpy(), T_w) < 1e-6
    # refining both from the acceptance radius: the right one reaches none of the far inliers
    narrow = LGRConfig(acceptance_radius=1.2, refined_hypotheses=64, first_refinement_radius=1.0)
    assert register_correspondences(corr, narrow).num_inliers == 40
    # from twice the radius the right one takes them all in and wins
    res = register_correspondences(corr, LGRConfig(acceptance_radius=1.2))
    assert res.num_inliers >= 200
    assert relative_translation_error(res.transform.numpy(), T_gt) < 0.5
    assert relative_rotation_error(res.transform.numpy(), T_gt) < 1.0


def test_refine_hypotheses_equals_one_weighted_fit_per_hypothesis():
    """The batched refit of each hypothesis is weighted_procrustes on its inliers, step by step."""
    from dipr_ros.core.geometry import weighted_procrustes
    from dipr_ros.core.lgr import refine_hypotheses, squared_residuals

    corr, T_gt, T_w = _far_pair_correspondences(seed=1)
    corr.scores = torch.from_numpy(np.random.default_rng(1).uniform(0.2, 1.0, len(corr)))
    hyps = torch.from_numpy(np.stack([T_gt, T_w, T_gt @ _rotation_about(np.zeros(3), 2.0)]))
    r2, first_r2 = 1.2**2, 2.4**2
    got, got_inliers = refine_hypotheses(hyps, corr, r2, first_r2, 3)
    for h in range(len(hyps)):
        T = hyps[h]
        inl = squared_residuals(T[None], corr.src, corr.ref)[0] < first_r2
        for _ in range(3):
            T = weighted_procrustes(corr.src, corr.ref, corr.scores * inl)
            inl = squared_residuals(T[None], corr.src, corr.ref)[0] < r2
        # uncentred sums against centred ones: equal to far below a millimetre
        np.testing.assert_allclose(got[h].numpy(), T.numpy(), rtol=0, atol=PHYSICAL_TOLERANCE)
        assert torch.equal(got_inliers[h], inl)
