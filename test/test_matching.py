"""dipr_ros.core.matching: point-to-node partition, coarse matching, dual-softmax patch scores."""

import numpy as np
import pytest
import torch

from dipr_ros.core.matching import coarse_matching, dual_softmax_scores, point_to_node_partition
from dipr_ros.core.ops import voxel_grid

from conftest import structured_scene
from numerics import dual_softmax_rtol, elementwise_rtol, gamma, reduction_atol, unit_roundoff

F64 = np.float64
U64 = unit_roundoff(F64)


def _t(x, dtype=torch.float64):
    return torch.as_tensor(np.asarray(x), dtype=dtype)


# ---------------------------------------------------------------------------------------------
# point-to-node partition


@pytest.fixture(scope="module")
def fine_and_nodes():
    pts = structured_scene(seed=4, n_points=12000)
    fine = voxel_grid(pts, 0.6)
    nodes = voxel_grid(fine, 4.8)
    return fine, nodes


@pytest.mark.parametrize("K", [8, 32])
def test_partition_matches_brute_force(fine_and_nodes, K):
    fine, nodes = fine_and_nodes
    n, m = len(fine), len(nodes)
    node_masks, idx, masks = point_to_node_partition(_t(fine), _t(nodes), K)
    node_masks, idx, masks = node_masks.numpy(), idx.numpy(), masks.numpy()
    assert idx.shape == (m, K) and masks.shape == (m, K) and node_masks.shape == (m,)
    d = np.linalg.norm(fine[:, None] - nodes[None], axis=-1)  # (N, M)
    owner = d.argmin(1)
    for j in range(m):
        owned = np.nonzero(owner == j)[0]
        expect = owned[np.argsort(d[owned, j], kind="stable")][:K]
        got = idx[j][masks[j]]
        # the K nearest assigned points, nearest first
        np.testing.assert_array_equal(got, expect)
        assert masks[j].sum() == min(K, len(owned))
        # masks right: a prefix; padded slots hold N
        assert masks[j][: len(got)].all() and not masks[j][len(got) :].any()
        assert (idx[j][~masks[j]] == n).all()
        assert node_masks[j] == (len(owned) > 0)
    # every patch point belongs to its node (nearest node of the point)
    assert (owner[idx[masks]] == np.nonzero(masks)[0]).all()


def test_partition_empty_patch_and_padding_beyond_n():
    points = np.array([[0.0, 0, 0], [0.2, 0, 0], [0.1, 0.1, 0], [5.0, 0, 0], [5.3, 0, 0]])
    nodes = np.array([[0.0, 0, 0], [5.0, 0, 0], [50.0, 0, 0]])
    node_masks, idx, masks = point_to_node_partition(_t(points), _t(nodes), 8)  # K > N
    assert node_masks.tolist() == [True, True, False]
    assert idx.shape == (3, 8)
    assert idx[0].tolist() == [0, 2, 1, 5, 5, 5, 5, 5]
    assert idx[1].tolist() == [3, 4, 5, 5, 5, 5, 5, 5]
    assert idx[2].tolist() == [5] * 8
    assert masks.sum(1).tolist() == [3, 2, 0]


@pytest.mark.numerics
def test_partition_float32_large_coordinates():
    """float32 input far from the origin still assigns each point to its true nearest node."""
    rng = np.random.default_rng(0)
    offset = np.array([300.0, -200.0, 10.0])
    fine = rng.uniform(-20, 20, size=(3000, 3)) + offset
    nodes = rng.uniform(-20, 20, size=(40, 3)) + offset
    node_masks, idx, masks = point_to_node_partition(_t(fine, torch.float32), _t(nodes, torch.float32), 16)
    d = np.linalg.norm(fine[:, None] - nodes[None], axis=-1)
    idx, masks = idx.numpy(), masks.numpy()
    rows = np.nonzero(masks)[0]
    pts = idx[masks]
    # assigned node distance equals the true minimum, up to the float32 copies' rounding: each
    # point-node distance moves by <= sqrt(3) u32 (|p| + |n|), the assigned one and the minimum
    # in opposite directions; plus two evaluations of a float64 distance
    moved = np.sqrt(3) * unit_roundoff(np.float32) * (np.abs(fine).max() + np.abs(nodes).max())
    np.testing.assert_allclose(d[pts, rows], d[pts].min(1), rtol=elementwise_rtol(F64, 6), atol=2 * moved)


# ---------------------------------------------------------------------------------------------
# coarse matching


def _unit_rows(rng, n, d):
    x = rng.normal(size=(n, d))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _logit_atol(D, T):
    """Two evaluations of the logit -|a - b|^2 / T of unit descriptors of D entries: coarse
    matching's 2 - 2 a.b (a D-term dot, |a||b| = 1, then 2 - x) and the brute force's D squared
    differences (<= 4); _unit_rows' rows are unit to gamma(D) + 4 u, which 2 - 2 a.b assumes; each
    divided by T (|z| <= 4 / T)."""
    d2 = 2 * gamma(D, F64) + 4 * U64 + 4 * gamma(D + 2, F64) + 2 * (gamma(D, F64) + 4 * U64)
    return d2 / T + 2 * U64 * 4 / T


def _brute_coarse(rf, sf, rm, sm, T, dual):
    rv, sv = np.nonzero(rm)[0], np.nonzero(sm)[0]
    sq = np.array([[np.sum((rf[i] - sf[j]) ** 2) for j in sv] for i in rv])
    s = np.exp(-sq / T)
    if dual:
        s = s**2 / (s.sum(1, keepdims=True) * s.sum(0, keepdims=True))
    pairs = [(s[a, b], rv[a], sv[b]) for a in range(len(rv)) for b in range(len(sv))]
    return s, rv, sv, sorted(pairs, key=lambda x: -x[0])


@pytest.mark.numerics
@pytest.mark.parametrize("dual", [True, False])
def test_coarse_matching_against_brute_force(dual):
    rng = np.random.default_rng(1)
    rf, sf = _unit_rows(rng, 30, 16), _unit_rows(rng, 25, 16)
    rm = rng.uniform(size=30) > 0.2
    sm = rng.uniform(size=25) > 0.2
    T, k = 0.5, 40
    ri, si, sc = coarse_matching(_t(rf), _t(sf), _t(rm, torch.bool), _t(sm, torch.bool), k, T, dual)
    ri, si, sc = ri.numpy(), si.numpy(), sc.numpy()
    s, rv, sv, pairs = _brute_coarse(rf, sf, rm, sm, T, dual)
    assert len(ri) == k
    # sorted by score, respecting the masks
    assert (np.diff(sc) <= 0).all()
    assert rm[ri].all() and sm[si].all()
    np.testing.assert_array_equal(ri, [p[1] for p in pairs[:k]])
    np.testing.assert_array_equal(si, [p[2] for p in pairs[:k]])
    logit_atol = _logit_atol(16, T)
    if dual:
        # dual normalisation s_ij^2 / (sum_k s_ik sum_k s_kj) (scale-invariant): the implementation
        # works in the log domain, 2 z - lse_row - lse_col, two roundings of terms <= 4 |z| + 2 log n
        n = max(rm.sum(), sm.sum())
        log_domain = 2 * U64 * (4 * 4 / T + 2 * np.log(n))
        rtol = dual_softmax_rtol(F64, logit_atol, n) + log_domain
        np.testing.assert_allclose(sc, [p[0] for p in pairs[:k]], rtol=rtol, atol=0)
    else:
        # exp(-d^2 / T) up to one common factor: two ratios of exps of logits within logit_atol,
        # each with two exps (4 ulp) and a division
        ratio = sc / np.array([p[0] for p in pairs[:k]])
        np.testing.assert_allclose(
            ratio, ratio[0], rtol=float(np.expm1(2 * logit_atol)) + 2 * gamma(9, F64), atol=0
        )
        assert sc.max() <= 1.0  # the clamp keeps log s <= 0


def test_coarse_matching_finds_planted_matches():
    rng = np.random.default_rng(2)
    sf = _unit_rows(rng, 50, 32)
    perm = rng.permutation(50)
    rf = sf[perm] + rng.normal(scale=0.02, size=(50, 32))
    rf /= np.linalg.norm(rf, axis=1, keepdims=True)
    ones = torch.ones(50, dtype=torch.bool)
    ri, si, _ = coarse_matching(_t(rf), _t(sf), ones, ones, 50, 0.1, True)
    assert sorted(ri.tolist()) == list(range(50))
    assert (perm[ri.numpy()] == si.numpy()).all()


def test_coarse_matching_k_larger_than_pairs_and_empty():
    rng = np.random.default_rng(3)
    rf, sf = _unit_rows(rng, 4, 8), _unit_rows(rng, 3, 8)
    rm = torch.tensor([True, False, True, True])
    sm = torch.tensor([True, True, False])
    ri, si, sc = coarse_matching(_t(rf), _t(sf), rm, sm, 100, 1.0)
    assert len(ri) == 3 * 2
    assert set(zip(ri.tolist(), si.tolist())) == {(a, b) for a in (0, 2, 3) for b in (0, 1)}
    ri, si, sc = coarse_matching(_t(rf), _t(sf), torch.zeros(4, dtype=torch.bool), sm, 10, 1.0)
    assert len(ri) == len(si) == len(sc) == 0


def test_coarse_matching_low_temperature_without_dual_normalisation():
    rng = np.random.default_rng(4)
    rf, sf = _unit_rows(rng, 20, 8), -_unit_rows(rng, 20, 8)
    ones = torch.ones(20, dtype=torch.bool)
    ri, si, sc = coarse_matching(_t(rf, torch.float32), _t(sf, torch.float32), ones, ones, 5, 0.01, False)
    assert torch.isfinite(sc).all()
    _, _, _, pairs = _brute_coarse(rf, sf, ones.numpy(), ones.numpy(), 1.0, False)  # by distance
    assert list(zip(ri.tolist(), si.tolist())) == [(p[1], p[2]) for p in pairs[:5]]


def _log_dual_brute(rf, sf, T):
    """Dual-normalised scores computed in the log domain (float64, no underflow)."""
    log_s = -((rf[:, None] - sf[None]) ** 2).sum(-1) / T

    def lse(x, axis):
        m = x.max(axis=axis, keepdims=True)
        return m + np.log(np.exp(x - m).sum(axis=axis, keepdims=True))

    return 2 * log_s - lse(log_s, 1) - lse(log_s, 0)


def test_coarse_matching_dual_normalisation_low_temperature_no_nan():
    rng = np.random.default_rng(4)
    rf, sf = _unit_rows(rng, 20, 8), -_unit_rows(rng, 20, 8)
    ones = torch.ones(20, dtype=torch.bool)
    ri, si, sc = coarse_matching(_t(rf, torch.float32), _t(sf, torch.float32), ones, ones, 5, 0.01, True)
    assert torch.isfinite(sc).all(), sc
    ld = _log_dual_brute(rf, sf, 0.01)
    order = np.argsort(-ld, axis=None)[:5]
    # the top entries differ by ~1e-6 in the log domain (float32 noise): compare them as a set
    assert set(zip(ri.tolist(), si.tolist())) == {divmod(int(o), 20) for o in order}


# ---------------------------------------------------------------------------------------------
# dual softmax patch scores


def _brute_dual_softmax(rf, sf, rm, sm, T):
    C, K, _ = rf.shape
    out = np.zeros((C, K, K))
    for c in range(C):
        sim = rf[c] @ sf[c].T / T
        valid = rm[c][:, None] & sm[c][None, :]
        e = np.where(valid, np.exp(sim - sim.max()), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rows = np.nan_to_num(e / e.sum(1, keepdims=True))
            cols = np.nan_to_num(e / e.sum(0, keepdims=True))
        out[c] = rows * cols
    return out


@pytest.mark.numerics
def test_dual_softmax_against_brute_force_and_padding():
    rng = np.random.default_rng(5)
    C, K, D = 5, 12, 33
    rf = _unit_rows(rng, C * K, D).reshape(C, K, D)
    sf = _unit_rows(rng, C * K, D).reshape(C, K, D)
    rm = rng.uniform(size=(C, K)) > 0.3
    sm = rng.uniform(size=(C, K)) > 0.3
    rm[2] = False  # a fully padded patch
    out = dual_softmax_scores(_t(rf), _t(sf), _t(rm, torch.bool), _t(sm, torch.bool), 0.05).numpy()
    assert out.shape == (C, K, K)
    # two evaluations of the logits <a, b> / T (a D-term dot of unit vectors, then the division)
    logit_atol = (reduction_atol(F64, D, 1.0) + 2 * U64) / 0.05
    rtol = dual_softmax_rtol(F64, logit_atol, K)
    np.testing.assert_allclose(out, _brute_dual_softmax(rf, sf, rm, sm, 0.05), rtol=rtol, atol=0)
    valid = rm[:, :, None] & sm[:, None, :]
    assert (out[~valid] == 0).all()
    assert (out >= 0).all() and (out <= 1).all()
    assert np.isfinite(out).all()
    # row sums of a product of two stochastic matrices are <= 1: the softmax's own sum is 1 to
    # gamma(K + 6), this K-term sum to gamma(K)
    one = 1 + 2 * gamma(K + 6, F64)
    assert (out.sum(2) <= one).all() and (out.sum(1) <= one).all()


def test_dual_softmax_peaks_on_identical_descriptors():
    rng = np.random.default_rng(6)
    K, D = 16, 33
    f = _unit_rows(rng, K, D)
    perm = rng.permutation(K)
    ones = torch.ones(1, K, dtype=torch.bool)
    out = dual_softmax_scores(_t(f[None]), _t(f[perm][None]), ones, ones, 0.02)[0].numpy()
    # ref i matches src j where perm[j] == i
    np.testing.assert_array_equal(out.argmax(1), np.argsort(perm))
    assert out.max(1).min() > 0.9


# ---------------------------------------------------------------------------------------------
# motion prior and patch groups


def test_prior_pair_mask_and_restricted_coarse_matching():
    from dipr_ros.core.matching import prior_pair_mask

    rng = np.random.default_rng(8)
    ref_nodes = rng.uniform(-50, 50, size=(40, 3))
    T = np.eye(4)
    T[:3, 3] = [3.0, -1.0, 0.0]
    src_nodes = ref_nodes - T[:3, 3]  # T moves each source node onto its reference node
    allowed = prior_pair_mask(_t(ref_nodes), _t(src_nodes), _t(T), 1.0).numpy()
    d = np.linalg.norm(ref_nodes[:, None] - (src_nodes + T[:3, 3])[None], axis=-1)
    np.testing.assert_array_equal(allowed, d < 1.0)
    assert allowed.diagonal().all()
    feats = _unit_rows(rng, 40, 16)
    ones = torch.ones(40, dtype=torch.bool)
    # descriptors alone prefer the wrong pairs; the prior leaves only the right ones
    ri, si, _ = coarse_matching(
        _t(feats), _t(feats[::-1].copy()), ones, ones, 10, 0.1, True, _t(allowed, torch.bool)
    )
    assert len(ri) == min(10, int(allowed.sum())) and allowed[ri.numpy(), si.numpy()].all()
    none = torch.zeros(40, 40, dtype=torch.bool)
    assert len(coarse_matching(_t(feats), _t(feats), ones, ones, 10, 0.1, True, none)[0]) == 0


def test_group_patch_pairs_covers_every_pair_once():
    from dipr_ros.core.matching import group_patch_pairs

    rng = np.random.default_rng(9)
    ref_sizes = torch.as_tensor(rng.integers(0, 65, size=300))
    src_sizes = torch.as_tensor(rng.integers(0, 65, size=300))
    groups = group_patch_pairs(ref_sizes, src_sizes, 64)
    seen = torch.cat([g.pairs for g in groups]).sort().values
    assert torch.equal(seen, torch.arange(300))
    for g in groups:
        assert (ref_sizes[g.pairs] <= g.ref_size).all() and (src_sizes[g.pairs] <= g.src_size).all()
        assert g.ref_size in (8, 16, 32, 64) and g.src_size in (8, 16, 32, 64)
        assert (ref_sizes[g.pairs] > g.ref_size // 2).all() or g.ref_size == 8
    small = group_patch_pairs(torch.tensor([3, 12]), torch.tensor([5, 2]), 12)  # K below a bucket
    assert sorted((g.ref_size, g.src_size) for g in small) == [(8, 8), (12, 8)]


@pytest.mark.numerics
def test_coarse_matching_in_blocks_equals_one_matrix(monkeypatch):
    """Large node sets are scored block by block: the same correspondences (and with a prior)."""
    import dipr_ros.core.matching as mod

    rng = np.random.default_rng(10)
    rf, sf = _unit_rows(rng, 300, 16), _unit_rows(rng, 200, 16)
    rm, sm = torch.as_tensor(rng.uniform(size=300) > 0.1), torch.as_tensor(rng.uniform(size=200) > 0.1)
    allowed = torch.as_tensor(rng.uniform(size=(300, 200)) > 0.5)
    whole = [
        coarse_matching(_t(rf), _t(sf), rm, sm, 64, 0.1, dual, allowed if dual else None)
        for dual in (True, False)
    ]
    monkeypatch.setattr(mod, "DENSE_ENTRIES", 1000)  # blocks of 5 rows
    blocks = [
        coarse_matching(
            _t(rf), _t(sf), rm, sm, 64, 0.1, dual, (lambda r, c: allowed[r][:, c]) if dual else None
        )
        for dual in (True, False)
    ]
    # two code paths: the logits from (300, 16) and (5, 16) matrix products (two evaluations of a
    # 16-term dot, 2 - 2 a.b, then / T, |z| <= 4 / T); each log-sum-exp of n terms within
    # gamma(n + 6) + u |lse| (|lse| <= 4 / T + log n), the blocks' column sums chained by one
    # logaddexp per block (u |lse| + 5 u each); then 2 z - lse_row - lse_col (two roundings) and
    # exp (4 ulp, twice)
    T, n_r, n_c = 0.1, int(rm.sum()), int(sm.sum())
    n_blocks = -(-n_r // max(1, mod.DENSE_ENTRIES // n_c))
    lse = 4 / T + np.log(max(n_r, n_c))
    dz = (reduction_atol(F64, 16, 2.0) + 2 * 4 * U64) / T + 2 * U64 * 4 / T  # 2 - 2 a.b, then / T
    d_row = dz + 2 * (gamma(n_c + 6, F64) + U64 * lse)
    d_col = (
        dz
        + gamma(n_r + 6, F64)
        + gamma(n_r // n_blocks + 7, F64)
        + (n_blocks + 2) * U64 * lse
        + n_blocks * 5 * U64
    )
    log_dual = 2 * dz + d_row + d_col + 2 * 2 * U64 * (2 * 4 / T + 2 * lse)
    for dual, a, b in zip((True, False), whole, blocks):
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
        rtol = float(np.expm1(log_dual if dual else dz)) + elementwise_rtol(F64, 4)
        np.testing.assert_allclose(a[2].numpy(), b[2].numpy(), rtol=rtol, atol=0)
