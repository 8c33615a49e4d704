"""dipr_ros.core.stages: the Basic Matching Module's grouped patch pairs equal the padded K x K ones."""

import numpy as np
import pytest
import torch

from dipr_ros.core.lgr import patch_correspondences
from dipr_ros.core.matching import coarse_matching
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.core.stages import StopReason, _padded
from dipr_ros.sim import lidar_pair

from numerics import dual_softmax_rtol, reduction_atol, unit_roundoff


@pytest.mark.slow
def test_grouped_patch_correspondences_equal_padded_ones():
    pipe = DiprPipeline("kitti")
    pair = lidar_pair(seed=3, baseline=4.0)
    ref, src = pipe.prepare(pair["target"]), pipe.prepare(pair["source"])
    m = pipe.matching
    ref_f, src_f = pipe.matcher.encode_nodes(0, ref.features, src.features, ref.nodes, src.nodes)
    ri, si, _ = coarse_matching(
        ref_f,
        src_f,
        ref.nodes.node_masks,
        src.nodes.node_masks,
        pipe.cfg.matching.num_correspondences,
        pipe.matcher.coarse_temperature(0),
    )
    grouped = m.patch_correspondences(0, ref.features, src.features, ref.nodes, src.nodes, ri, si)
    # the reference: every pair padded to K x K, as one batch
    rk, sk = ref.nodes.knn_indices[ri], src.nodes.knn_indices[si]
    rm, sm = ref.nodes.knn_masks[ri], src.nodes.knn_masks[si]
    scores = pipe.matcher.patch_scores(
        0, _padded(ref.features.fine_feats)[rk], _padded(src.features.fine_feats)[sk], rm, sm
    )
    dense = patch_correspondences(
        _padded(ref.features.fine_points)[rk],
        _padded(src.features.fine_points)[sk],
        rm,
        sm,
        scores,
        pipe.cfg.lgr,
    )
    assert len(grouped) == len(dense) > 1000
    assert torch.equal(grouped.patch, dense.patch)  # both in patch-pair order
    # The same matches, except where top-k chose among (near-)equal scores: compare the scores of
    # the matches both paths chose. The grouped path multiplies (K', D) x (D, L') blocks, the
    # padded one (K, D) x (D, L): other GEMM shapes, so other kernels and summation orders.
    keys_g, keys_d = _match_keys(grouped), _match_keys(dense)
    common, ig, id_ = np.intersect1d(keys_g, keys_d, assume_unique=True, return_indices=True)
    assert len(common) > 0.99 * len(dense), len(common) / len(dense)
    rtol = _patch_score_rtol(pipe.cfg.matcher.fpfh.fine_temperature, ref.features.fine_feats.shape[1])
    np.testing.assert_allclose(grouped.scores.numpy()[ig], dense.scores.numpy()[id_], rtol=rtol, atol=0)


def _match_keys(c) -> np.ndarray:
    """One bytes key per correspondence: (patch, ref point, src point)."""
    rows = np.concatenate([c.patch.numpy()[:, None].astype(np.float64), c.ref.numpy(), c.src.numpy()], axis=1)
    keys = np.ascontiguousarray(rows).view(np.dtype((np.void, rows.itemsize * rows.shape[1])))[:, 0]
    assert len(np.unique(keys)) == len(keys)
    return keys


def _patch_score_rtol(temperature: float, dim: int) -> float:
    """Bound on the relative difference of one dual-softmax score (rows x cols) computed by two
    kernel paths: logits = <a, b> / T of unit float32 descriptors of `dim` entries, so each logit
    is within reduction_atol(dim, |a||b| = 1) / T plus the division's rounding (u |z| <= u / T)
    of both paths; then dual_softmax_rtol."""
    f32 = torch.float32
    logit_atol = (reduction_atol(f32, dim, 1.0) + 2 * unit_roundoff(f32)) / temperature
    return dual_softmax_rtol(f32, logit_atol, dim)


@pytest.mark.slow
def test_stop_reasons_are_plain_strings_in_results():
    pair = lidar_pair(seed=3, baseline=4.0)
    res = DiprPipeline("kitti").register(pair["source"], pair["target"])
    assert type(res.stop_reason) is str
    assert res.stop_reason in {r.value for r in StopReason}
