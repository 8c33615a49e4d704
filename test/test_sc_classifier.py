"""dipr_ros.core.sc_classifier: spatial consistency score, exit / stop decisions, metrics."""

import dataclasses

import numpy as np
import pytest
import torch

from dipr_ros.core.config import ClassifierConfig, load_config
from dipr_ros.core.lgr import LGRResult
from dipr_ros.core.sc_classifier import (
    METRICS,
    SCClassifier,
    inlier_ratio_metric,
    sc_metric,
    spatial_consistency_score,
)

from conftest import random_transform, structured_scene, transform_points


def _t(x):
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def _correspondences(n_in, n_out, seed=0, noise=0.0, far_outliers=False):
    """n_in consistent pairs (ref = T src) followed by n_out random pairs in a 40 m volume.

    far_outliers: the outliers' source points lie in a 10 km box instead, so that no outlier
    is consistent with anything (exact expected scores).
    """
    rng = np.random.default_rng(seed)
    scene = structured_scene(seed=seed, n_points=4000)
    T = random_transform(rng, max_translation=10.0)
    src_in = scene[rng.choice(len(scene), size=n_in, replace=False)]
    ref_in = transform_points(src_in, T) + rng.normal(scale=noise, size=src_in.shape)
    ref_out = rng.uniform(-20, 20, size=(n_out, 3))
    src_out = (
        rng.uniform(-20, 20, size=(n_out, 3))
        if not far_outliers
        else rng.uniform(5e3, 1.5e4, size=(n_out, 3))
    )
    return np.concatenate([ref_in, ref_out]), np.concatenate([src_in, src_out])


def _brute_sc(ref, src, tol):
    best = 0
    for i in range(len(ref)):
        c = 0
        for j in range(len(ref)):
            if i != j and abs(np.linalg.norm(ref[i] - ref[j]) - np.linalg.norm(src[i] - src[j])) < tol:
                c += 1
        best = max(best, c)
    return best


def test_sc_counts_consistent_inliers():
    ref, src = _correspondences(40, 60, seed=0)
    sc = spatial_consistency_score(_t(ref), _t(src), 0.05)
    assert sc == _brute_sc(ref, src, 0.05)
    assert 39 <= sc <= 41  # an outlier may be consistent with an inlier by chance
    ref, src = _correspondences(40, 60, seed=0, far_outliers=True)
    assert spatial_consistency_score(_t(ref), _t(src), 0.05) == 39
    # the order of the correspondences does not matter
    perm = np.random.default_rng(0).permutation(len(ref))
    assert spatial_consistency_score(_t(ref[perm]), _t(src[perm]), 0.05) == 39


def test_sc_monotone_in_inliers():
    scores = []
    for n_in in (0, 5, 10, 20, 40, 80):
        ref, src = _correspondences(n_in, 50, seed=1, noise=0.005)
        scores.append(spatial_consistency_score(_t(ref), _t(src), 0.05))
    assert all(a < b for a, b in zip(scores[1:], scores[2:])), scores
    for n_in, s in zip((5, 10, 20, 40, 80), scores[1:]):
        assert n_in - 1 <= s <= n_in + 2, (n_in, s)
    assert scores[0] <= 3  # pure random outliers are barely consistent


def test_sc_tolerance_and_small_inputs():
    ref, src = _correspondences(30, 0, seed=2, noise=0.02)
    sc_tight = spatial_consistency_score(_t(ref), _t(src), 0.001)
    sc_loose = spatial_consistency_score(_t(ref), _t(src), 0.5)
    assert sc_loose == 29 and sc_tight < 10
    assert spatial_consistency_score(_t(ref[:1]), _t(src[:1]), 0.05) == 0
    assert spatial_consistency_score(_t(ref[:0]), _t(src[:0]), 0.05) == 0
    assert spatial_consistency_score(_t(ref[:2]), _t(src[:2]), 0.5) == 1


def _result(ref, src, scores, inliers, valid=True):
    return LGRResult(
        torch.eye(4, dtype=torch.float64),
        _t(ref),
        _t(src),
        _t(scores),
        torch.as_tensor(np.asarray(inliers, dtype=bool)),
        1,
        valid,
    )


def test_sc_metric_uses_inliers_and_the_cap():
    # 15 consistent high-score inliers, 15 inconsistent low-score "inliers", 20 non-inliers
    # that are consistent among themselves (must be ignored)
    ref_a, src_a = _correspondences(15, 15, seed=3, far_outliers=True)
    ref_b, src_b = _correspondences(20, 0, seed=4)
    ref, src = np.concatenate([ref_a, ref_b]), np.concatenate([src_a, src_b])
    scores = np.r_[np.linspace(0.9, 0.8, 15), np.linspace(0.3, 0.2, 15), np.full(20, 0.99)]
    inliers = np.r_[np.ones(30, bool), np.zeros(20, bool)]
    res = _result(ref, src, scores, inliers)
    cfg = ClassifierConfig(sc_distance=0.05, max_correspondences=1000)
    assert sc_metric(res, cfg) == 14.0
    # cap 10: only the 10 highest-scoring inliers (all from the consistent group) are scored
    assert sc_metric(res, dataclasses.replace(cfg, max_correspondences=10)) == 9.0
    clf = SCClassifier(cfg)
    assert clf.score(res) == 14.0
    assert clf.score(_result(ref, src, scores, inliers, valid=False)) == 0.0


def test_inlier_ratio_metric():
    ref, src = _correspondences(10, 10, seed=5)
    inl = np.r_[np.ones(7, bool), np.zeros(13, bool)]
    res = _result(ref, src, np.ones(20), inl)
    cfg = ClassifierConfig(metric="inlier_ratio")
    assert inlier_ratio_metric(res, cfg) == 100.0 * 7 / 20  # the same exact arithmetic: 35
    assert SCClassifier(cfg).score(res) == 100.0 * 7 / 20
    empty = _result(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
    assert inlier_ratio_metric(empty, cfg) == 0.0
    assert set(METRICS) == {"sc", "inlier_ratio"}


def test_exit_after_global_threshold():
    clf = SCClassifier(ClassifierConfig(global_threshold=30.0))
    assert clf.exit_after_global(30.0)
    assert clf.exit_after_global(31.0)
    assert not clf.exit_after_global(29.0)
    off = SCClassifier(ClassifierConfig(global_threshold=30.0, enabled=False))
    assert not off.exit_after_global(1e9)


def test_stop_local_thresholds_per_iteration():
    clf = SCClassifier(ClassifierConfig(local_thresholds=[10.0, 0.0, -10.0]))
    # iteration 1: stop when the score dropped by more than 10
    assert not clf.stop_local(1, 50.0, 40.0)
    assert clf.stop_local(1, 50.0, 39.0)
    # iteration 2: any drop stops
    assert not clf.stop_local(2, 50.0, 50.0)
    assert clf.stop_local(2, 50.0, 49.5)
    # iteration 3: a negative threshold stops unless the score grew by at least 10
    assert clf.stop_local(3, 50.0, 55.0)
    assert not clf.stop_local(3, 50.0, 60.0)
    off = SCClassifier(ClassifierConfig(local_thresholds=[10.0, 0.0, -10.0], enabled=False))
    assert not any(off.stop_local(i, 100.0, 0.0) for i in (1, 2, 3))


@pytest.mark.parametrize("name", ["kitti", "3dmatch", "3dlomatch"])
def test_preset_classifier_constructs(name):
    cfg = load_config(name)
    clf = SCClassifier(cfg.classifier)
    for i in range(1, cfg.pipeline.max_local_iterations + 1):
        t = cfg.classifier.local_thresholds[i - 1]
        assert clf.stop_local(i, 100.0, 100.0 - t - 1.0)
        assert not clf.stop_local(i, 100.0, 100.0 - t)
