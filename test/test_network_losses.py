"""dipr_ros.network.losses / targets: circle loss value and gradient direction, point matching NLL,
and ground-truth patch overlaps / point matches."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dipr_ros.core.matching import point_to_node_partition
from dipr_ros.core.ops import voxel_grid
from dipr_ros.network.config import LossConfig
from dipr_ros.network.losses import OverlapAwareCircleLoss, PointMatchingLoss
from dipr_ros.network.targets import (
    NodeTargets,
    node_correspondences,
    patch_point_matches,
    patch_points,
    sample_node_pairs,
)

from conftest import random_transform, structured_scene, transform_points
from numerics import elementwise_rtol, gamma, reduction_atol, unit_roundoff

pytestmark = pytest.mark.learned

F32 = torch.float32


def _circle_loss_atol(d, cfg, dim):
    """Bound on the float32 circle loss of F.normalize'd float32 vectors of `dim` entries against
    the float64 formula on the same vectors, their exact distances d (M, N) float64 (first order).
    sq = 2 - 2 a.b: |a|^2 = 1 +- gamma(dim + 4) each, the dot product gamma(dim), 2 - x: 4 gamma(dim
    + 6) in all, over the root's d (+ its rounding). An anchor's (1/s) softplus(lse_p + lse_n)
    moves by <= the largest |d/dd w (d - m)| per group (two groups) times that; it rounds the
    logits s w (d - m) by gamma(6) of themselves, logsumexp, softplus and the means by
    gamma(M + N + 18) of values <= 2 max |w (d - m)| + 1."""
    dd = 4 * gamma(dim + 6, F32) / float(d.min()) + 2 * unit_roundoff(F32)
    slope = torch.maximum(
        (2 * d - cfg.pos_optimal - cfg.pos_margin).abs(), (cfg.neg_optimal + cfg.neg_margin - 2 * d).abs()
    )
    lmax = float(torch.maximum((d - cfg.pos_margin) ** 2, (cfg.neg_margin - d) ** 2).max())
    return 2 * float(slope.max()) * dd + gamma(6, F32) * lmax + gamma(sum(d.shape) + 18, F32) * (2 * lmax + 1)


def _targets(pairs):
    ri, si, ov = zip(*pairs)
    return NodeTargets(torch.tensor(ri), torch.tensor(si), torch.tensor(ov, dtype=torch.float32))


@pytest.mark.numerics
def test_circle_loss_matches_formula():
    torch.manual_seed(0)
    cfg = LossConfig(log_scale=24.0)
    ref, src = F.normalize(torch.randn(3, 8), dim=1), F.normalize(torch.randn(4, 8), dim=1)
    # ref 0: positive src 1 (0.5), ignored src 2 (0.05, neither), negatives src 0, 3
    # ref 1: positives src 0 (0.8), src 2 (0.3); negatives src 1, 3; ref 2: no positive (no anchor)
    tg = _targets([(0, 1, 0.5), (0, 2, 0.05), (1, 0, 0.8), (1, 2, 0.3)])
    loss = OverlapAwareCircleLoss(cfg)(ref, src, tg)
    d = torch.cdist(ref.double(), src.double())
    ov = torch.zeros(3, 4, dtype=torch.float64)
    ov[tg.ref_indices, tg.src_indices] = tg.overlaps.double()
    s = 24.0

    def anchor(dr, orow):
        pos = [math.exp(s * math.sqrt(o) * max(x - 0.1, 0) * (x - 0.1)) for x, o in zip(dr, orow) if o > 0.1]
        neg = [math.exp(s * max(1.4 - x, 0) * (1.4 - x)) for x, o in zip(dr, orow) if o == 0]
        return math.log(1 + sum(pos) * sum(neg)) / s

    rows = [anchor(d[i].tolist(), ov[i].tolist()) for i in (0, 1)]
    cols = [
        anchor(d[:, j].tolist(), ov[:, j].tolist())
        for j in range(4)
        if (ov[:, j] > 0.1).any() and (ov[:, j] == 0).any()
    ]
    expected = (np.mean(rows) + np.mean(cols)) / 2
    assert loss.item() == pytest.approx(expected, rel=0, abs=_circle_loss_atol(d, cfg, 8))


@pytest.mark.numerics
def test_circle_loss_gradient_direction():
    torch.manual_seed(1)
    m = 6
    ref = torch.randn(m, 16, requires_grad=True)
    src = torch.randn(m, 16, requires_grad=True)
    pairs = [(i, i, 0.6) for i in range(m)]  # node i <-> node i, everything else negative
    tg = _targets(pairs)
    crit = OverlapAwareCircleLoss(LossConfig())

    def dists():
        with torch.no_grad():
            d = torch.cdist(F.normalize(ref, dim=1), F.normalize(src, dim=1))
        eye = torch.eye(m, dtype=torch.bool)
        return d[eye], d[~eye]

    pos0, neg0 = dists()
    loss0 = crit(F.normalize(ref, dim=1), F.normalize(src, dim=1), tg)
    loss0.backward()
    with torch.no_grad():
        ref -= 0.05 * ref.grad
        src -= 0.05 * src.grad
    pos1, neg1 = dists()
    loss1 = crit(F.normalize(ref, dim=1), F.normalize(src, dim=1), tg)
    assert loss1 < loss0
    assert pos1.mean() < pos0.mean() and neg1.mean() > neg0.mean()
    # a distance (<= 2) of normalised 16-vectors, two evaluations: "closer" up to rounding
    slack = reduction_atol(F32, 16 + 4, 2.0)
    assert (pos1 <= pos0 + slack).float().mean() > 0.8  # nearly every positive pair got closer


def test_circle_loss_without_anchors_is_zero():
    ref = F.normalize(torch.randn(3, 4), dim=1).requires_grad_()
    tg = _targets([(0, 0, 0.05)])  # no positive anywhere
    loss = OverlapAwareCircleLoss(LossConfig())(ref, ref.detach(), tg)
    assert loss.item() == 0.0
    loss.backward()


@pytest.mark.numerics
def test_point_matching_loss_labels():
    k = 3
    gt = torch.zeros(1, k, k, dtype=torch.bool)
    gt[0, 0, 1] = True  # ref 0 <-> src 1; ref 1, ref 2 (padding) and src 0, src 2 unmatched
    rm = torch.tensor([[True, True, False]])
    sm = torch.tensor([[True, True, True]])
    la = torch.log(torch.full((1, k + 1, k + 1), 0.5))
    la[0, 0, 1] = math.log(0.9)
    la[0, 1, k] = math.log(0.8)  # ref 1 -> dustbin
    la[0, k, 0] = math.log(0.7)  # src 0 -> dustbin
    la[0, k, 2] = math.log(0.6)
    loss = PointMatchingLoss()(la, gt, rm, sm)
    expected = -np.mean(np.log([0.9, 0.8, 0.7, 0.6]))
    # four float32 roundings of log x (all of one sign), their float32 mean: gamma(1 + 4)
    assert loss.item() == pytest.approx(expected, rel=gamma(5, F32), abs=0)


@pytest.fixture(scope="module")
def patch_setup():
    pts = structured_scene(seed=2, n_points=8000, noise=0.0)
    fine = voxel_grid(pts, 0.5)
    nodes = voxel_grid(fine, 4.0)
    T = random_transform(np.random.default_rng(3), max_angle_deg=40.0)
    return fine, nodes, T


def _partition(fine, nodes, k=16):
    f, n = torch.tensor(fine, dtype=torch.float32), torch.tensor(nodes, dtype=torch.float32)
    masks, idx, kmask = point_to_node_partition(f, n, k)
    return f, n, idx, kmask


@pytest.mark.numerics
def test_node_correspondences_of_a_moved_copy(patch_setup):
    fine, nodes, T = patch_setup
    # src = the same cloud moved by inv(T): every node overlaps its own copy completely
    Tinv = np.linalg.inv(T)
    rf, rn, ri, rm = _partition(fine, nodes)
    sf, sn, si, sm = _partition(transform_points(fine, Tinv), transform_points(nodes, Tinv))
    Tt = torch.tensor(T, dtype=torch.float32)
    tg = node_correspondences(rf, sf, rn, sn, ri, rm, si, sm, Tt, radius=0.05)
    same = tg.ref_indices == tg.src_indices
    valid = torch.nonzero(rm.any(1)).flatten()
    assert set(tg.ref_indices[same].tolist()) == set(valid.tolist())
    assert (tg.overlaps[same] == 1.0).all()  # 0.5 (k / k + l / l): exact
    assert (tg.overlaps[~same] < 1).all() and (tg.overlaps > 0).all()
    # point matches of a patch with its copy: the identity on valid points
    gt = patch_point_matches(
        patch_points(rf, ri[:3]), patch_points(sf, si[:3]), rm[:3], sm[:3], Tt, radius=0.05
    )
    for c in range(3):
        assert torch.equal(gt[c], torch.diag(rm[c]) & sm[c][None, :])
    sub = sample_node_pairs(tg, 5, torch.Generator().manual_seed(0))
    assert len(sub.overlaps) == 5


@pytest.mark.numerics
def test_node_overlap_brute_force(patch_setup):
    fine, nodes, T = patch_setup
    rng = np.random.default_rng(5)
    src_fine = transform_points(fine, np.linalg.inv(T)) + rng.normal(scale=0.15, size=fine.shape)
    src_nodes = voxel_grid(src_fine, 4.0)
    rf, rn, ri, rm = _partition(fine, nodes)
    sf, sn, si, sm = _partition(src_fine, src_nodes)
    Tt = torch.tensor(T, dtype=torch.float32)
    tg = node_correspondences(rf, sf, rn, sn, ri, rm, si, sm, Tt, radius=0.3)
    got = {
        (a, b): o for a, b, o in zip(tg.ref_indices.tolist(), tg.src_indices.tolist(), tg.overlaps.tolist())
    }
    sfT = torch.tensor(transform_points(src_fine, T), dtype=torch.float32)
    expected = {}
    for a in range(len(rn)):
        pa = rf[ri[a][rm[a]]]
        for b in range(len(sn)):
            pb = sfT[si[b][sm[b]]]
            if len(pa) == 0 or len(pb) == 0:
                continue
            hit = torch.cdist(pa, pb) < 0.3
            o = 0.5 * (hit.any(1).float().mean() + hit.any(0).float().mean()).item()
            if o > 0:
                expected[(a, b)] = o
    assert set(got) == set(expected)
    # the same hit counts: count / n (or a sum times 1 / n), one addition, * 0.5 exact; <= 3 roundings each
    for key, o in expected.items():
        assert got[key] == pytest.approx(o, rel=elementwise_rtol(F32, 3), abs=0)
