"""dipr_ros.core.stages: the Basic Matching Module's grouped patch pairs equal the padded K x K ones."""

import numpy as np
import pytest
import torch

from dipr_ros.core.lgr import patch_correspondences
from dipr_ros.core.matching import coarse_matching
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.core.stages import StopReason, _padded
from dipr_ros.sim import lidar_pair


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

    def by_patch_and_score(c):
        order = np.lexsort((c.scores.numpy(), c.patch.numpy()))
        return c.scores.numpy()[order]

    np.testing.assert_allclose(by_patch_and_score(grouped), by_patch_and_score(dense), rtol=1e-5, atol=1e-7)
    # the same matches in the same order, except where top-k chose among equal scores
    same = ((grouped.ref == dense.ref).all(1) & (grouped.src == dense.src).all(1)).numpy()
    assert same.mean() > 0.99, same.mean()


@pytest.mark.slow
def test_stop_reasons_are_plain_strings_in_results():
    pair = lidar_pair(seed=3, baseline=4.0)
    res = DiprPipeline("kitti").register(pair["source"], pair["target"])
    assert type(res.stop_reason) is str
    assert res.stop_reason in {r.value for r in StopReason}
