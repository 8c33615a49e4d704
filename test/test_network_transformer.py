"""dipr_ros.network.transformer: geometric structure embedding, RPE attention, sequential
cross-attention, masks and the node encoder."""

import math

import numpy as np
import pytest
import torch

from dipr_ros.network.transformer import (
    GeometricStructureEmbedding,
    GeometricTransformer,
    GeometricTransformerEncoder,
    RPEMultiHeadAttention,
    sinusoidal_embedding,
)

from conftest import random_rotation
from numerics import elementwise_rtol, gamma, reduction_atol, softmax_rtol, unit_roundoff

pytestmark = pytest.mark.learned

F32 = torch.float32
U32 = unit_roundoff(F32)
# exp(k (-ln 1e4 / dim)) in float32: an exponent (|.| < ln 1e4) from two roundings, then exp (4 ops)
FREQ_RTOL = math.log(10000.0) * gamma(2, F32) + gamma(4, F32)


def _points(n=12, seed=0, batch=1):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, n, 3, generator=g, dtype=torch.float64).float() * 10.0


def _trig_atol(x_max, arg_rtol):
    """|sin (or cos) a - sin b| for a, b <= x_max within arg_rtol of each other (|sin'| <= 1), plus
    the two evaluations (4 ops each, values <= 1)."""
    return x_max * arg_rtol + elementwise_rtol(F32, 4)


def _embedding_deviation(emb, points, pos_err=0.0, geometry=F32, freq_rtol=FREQ_RTOL):
    """Bound on |emb(points) - exact| of a GeometricStructureEmbedding (first order, one term per
    operation): coordinates off by pos_err each; distances, angles and sin / cos rounded in
    `geometry` (then cast to float32); frequencies off by freq_rtol; both projections in float32.
    `points` (N, 3) float64 is the exact geometry; asserts that no near tie can change a kNN set."""
    g = lambda n: gamma(n, geometry)
    d = torch.cdist(points, points)
    rho = float(d.max())
    e_vec = 2 * math.sqrt(3) * pos_err + unit_roundoff(geometry) * rho  # p_j - p_i, 2-norm
    e_rho = e_vec + g(4) * rho  # its norm: 3 squares, 2 additions, the square root
    ranked = d.sort(1).values  # [:, 0]: the node itself
    assert float((ranked[:, emb.angle_k + 1] - ranked[:, emb.angle_k]).min()) > 2 * e_rho
    d_min = float(ranked[:, 1].min())  # |p_k - p_i|, |p_j - p_i| at p_i (j = i: angle 0 exactly)
    trig = g(4) + (U32 if geometry != F32 else 0.0)  # sin / cos, then the cast
    e_d = (e_rho + (g(2) + freq_rtol) * rho) / emb.sigma_d + trig  # (rho / sigma) * freq
    # atan2(|u x v|, u . v): a vector off by e_vec turns by <= e_vec / |u|; the cross product (2
    # products per entry, then its norm), the dot product and atan2 round relative to |u| |v|
    e_theta = 2 * e_vec / d_min + math.sqrt(2) * g(2) + 2 * g(3) + math.pi * g(4)
    e_a = (e_theta + (g(2) + freq_rtol) * math.pi) / emb.sigma_a + trig
    out = 0.0
    for lin, e in ((emb.proj_d, e_d), (emb.proj_a, e_a)):  # W e + b (|e| <= 1); max over k: 1-Lipschitz
        w = float(lin.weight.detach().abs().sum(1).max())
        m = w + float(lin.bias.detach().abs().max())
        out += w * e + gamma(lin.in_features + 1, F32) * m + U32 * m  # + rounding of emb + best
    return out


@pytest.mark.numerics
def test_sinusoidal_embedding():
    x = torch.tensor([0.0, 1.0, 2.5])
    e = sinusoidal_embedding(x, 8)
    assert e.shape == (3, 8)
    assert torch.allclose(e[0], torch.tensor([0.0, 1.0] * 4), rtol=0, atol=gamma(4, F32))  # sin 0, cos 0
    first = _trig_atol(2.5, FREQ_RTOL + gamma(1, F32))  # angle x * exp(0)
    assert torch.allclose(e[:, 0], torch.sin(x), rtol=0, atol=first)
    assert torch.allclose(e[:, 1], torch.cos(x), rtol=0, atol=first)
    third = _trig_atol(2.5, FREQ_RTOL + gamma(3, F32))  # against x * fl32(0.1)
    assert torch.allclose(e[:, 2], torch.sin(x * 10000 ** (-2 / 8)), rtol=0, atol=third)


@pytest.mark.numerics
def test_structure_embedding_is_rigid_invariant():
    torch.manual_seed(0)
    emb = GeometricStructureEmbedding(16, sigma_d=2.0, sigma_a_deg=15.0, angle_k=3)
    p = _points()
    R = torch.tensor(random_rotation(np.random.default_rng(0)), dtype=torch.float32)
    t = torch.tensor([5.0, -3.0, 2.0])
    q = p @ R.T + t
    with torch.no_grad():
        a, b = emb(p), emb(q)
    assert a.shape == (1, 12, 12, 16)
    # q vs the exact R p + t: R's rounding, the 3-term product and the addition, gamma(5) (|p| + |t|)
    q_err = gamma(5, F32) * (float(p.norm(dim=-1).max()) + float(t.abs().max()))
    exact = p[0].double()  # the same float32 frequencies on both sides
    atol = _embedding_deviation(emb, exact, freq_rtol=0.0) + _embedding_deviation(
        emb, exact, q_err, freq_rtol=0.0
    )
    assert torch.allclose(a, b, rtol=0, atol=atol)


@pytest.mark.numerics
def test_structure_embedding_matches_definition():
    torch.manual_seed(1)
    emb = GeometricStructureEmbedding(8, sigma_d=2.0, sigma_a_deg=15.0, angle_k=2)
    p = _points(n=6, seed=3)
    with torch.no_grad():
        out = emb(p)[0]
    pts = p[0].double()
    i, j = 1, 4
    rho = (pts[i] - pts[j]).norm()
    ref = emb.proj_d(sinusoidal_embedding(torch.tensor([rho / 2.0]), 8).float())[0]
    d = (pts - pts[i]).norm(dim=1)
    d[i] = np.inf
    angles = []
    for k in d.argsort()[:2].tolist():
        u, v = pts[k] - pts[i], pts[j] - pts[i]
        angles.append(torch.atan2(torch.linalg.cross(u, v).norm(), u @ v))
    a = torch.stack(
        [
            emb.proj_a(sinusoidal_embedding(torch.tensor([x / math.radians(15.0)]), 8).float())[0]
            for x in angles
        ]
    )
    # float32 geometry and frequencies against float64 ones (then cast), both projected in float32
    atol = _embedding_deviation(emb, pts) + _embedding_deviation(
        emb, pts, geometry=torch.float64, freq_rtol=0.0
    )
    with torch.no_grad():
        assert torch.allclose(out[i, j], ref + a.max(0).values, rtol=0, atol=atol)


@pytest.mark.numerics
def test_rpe_attention_logits():
    torch.manual_seed(2)
    att = RPEMultiHeadAttention(8, 2)
    x = torch.randn(1, 5, 8)
    emb = torch.randn(1, 5, 5, 8)
    with torch.no_grad():
        out = att(x, x, emb)
        q = att.proj_q(x)[0].view(5, 2, 4)
        k = att.proj_k(x)[0].view(5, 2, 4)
        v = att.proj_v(x)[0].view(5, 2, 4)
        r = att.proj_p(emb)[0].view(5, 5, 2, 4)
        logits = (torch.einsum("nhc,mhc->hnm", q, k) + torch.einsum("nhc,nmhc->hnm", q, r)) / 2.0
        ref = torch.einsum("hnm,mhc->nhc", logits.softmax(-1), v).reshape(5, 8)
        mag = torch.einsum("nhc,mhc->hnm", q.abs(), k.abs()) + torch.einsum("nhc,nmhc->hnm", q.abs(), r.abs())
    # the same q, k, v, r (same layers, same input); each path's logit: two 4-term dot products and
    # their sum, gamma(5) |q| (|k| + |r|), over sqrt(4) = 2 exactly; z - max rounds by u |z - max|
    span = float((logits.amax(-1) - logits.amin(-1)).max())
    logit_err = reduction_atol(F32, 4, float(mag.max())) / 2 / 2.0 + U32 * span
    p_rtol = 2 * softmax_rtol(F32, logit_err, 5)  # each path's softmax against the exact one
    atol = (p_rtol + reduction_atol(F32, 5, 1.0)) * float(v.abs().max())  # then sum_m p_m v_m
    assert torch.allclose(out[0], ref, rtol=0, atol=atol)


@pytest.mark.numerics
def test_key_masks_hide_padded_nodes():
    torch.manual_seed(3)
    tr = GeometricTransformer(16, 4, ["self", "cross"]).eval()
    ref, src = torch.randn(1, 6, 16), torch.randn(1, 7, 16)
    re, se = torch.randn(1, 6, 6, 16), torch.randn(1, 7, 7, 16)
    rm = torch.tensor([[True] * 4 + [False] * 2])
    sm = torch.tensor([[True] * 5 + [False] * 2])
    with torch.no_grad():
        a = tr(ref, src, re, se, rm, sm)
        ref2, src2 = ref.clone(), src.clone()
        ref2[:, 4:] = 100.0
        src2[:, 5:] = -50.0
        b = tr(ref2, src2, re, se, rm, sm)
    # masked keys weigh exp(-inf) = 0 exactly and 0 * v = 0: the valid rows are the same sums
    assert torch.equal(a[0][:, :4], b[0][:, :4])
    assert torch.equal(a[1][:, :5], b[1][:, :5])


@pytest.mark.numerics
def test_cross_attention_is_sequential():
    torch.manual_seed(4)
    tr = GeometricTransformer(16, 4, ["cross"]).eval()
    ref, src = torch.randn(1, 6, 16), torch.randn(1, 7, 16)
    with torch.no_grad():
        r, s = tr(ref, src, None, None)
        layer = tr.layers[0]
        r_ref = layer(ref, src)
        s_ref = layer(src, r_ref)  # src attends to the already updated ref
    assert torch.equal(r, r_ref) and torch.equal(s, s_ref)  # the same calls


def _linear_magnitude(module, run):
    """run() and the largest sum of absolute terms |W| |x| + |b| of a Linear layer of `module`
    in it (forward hooks): the magnitude of the network's reductions."""
    seen = [0.0]

    def hook(lin, inputs, _):
        terms = inputs[0].abs() @ lin.weight.abs().T + lin.bias.abs()
        seen[0] = max(seen[0], float(terms.max()))

    handles = [m.register_forward_hook(hook) for m in module.modules() if isinstance(m, torch.nn.Linear)]
    try:
        return run(), seen[0]
    finally:
        for h in handles:
            h.remove()


@pytest.mark.numerics
def test_encoder_shapes_and_permutation_equivariance():
    torch.manual_seed(5)
    blocks = ["self", "cross"] * 2
    enc = GeometricTransformerEncoder(32, 16, 24, 4, blocks, sigma_d=3.0, sigma_a_deg=15.0, angle_k=3).eval()
    rp, sp = _points(10, 1), _points(9, 2)
    rf, sf = torch.randn(1, 10, 32), torch.randn(1, 9, 32)
    with torch.no_grad():
        r, s = enc(rp, sp, rf, sf)
        assert r.shape == (1, 10, 24) and s.shape == (1, 9, 24)
        enc64 = enc.double()
        rp, sp, rf, sf = rp.double(), sp.double(), rf.double(), sf.double()
        (r, s), mag = _linear_magnitude(enc64, lambda: enc64(rp, sp, rf, sf))
        perm = torch.randperm(10)
        r2, s2 = enc64(rp[:, perm], sp, rf[:, perm], sf)
    # float64: a permutation only reorders the sums over nodes (centring mean, softmax, attention).
    # A chain of 3 (embedding) + 1 + 11 per block + 1 reductions of <= 32 terms of magnitude <= mag
    # (Higham 3.5); LayerNorm after every sub-layer keeps the activations at that scale
    atol = reduction_atol(torch.float64, 32, mag, depth=3 + 1 + 11 * len(blocks) + 1)
    assert torch.allclose(r[:, perm], r2, rtol=0, atol=atol) and torch.allclose(s, s2, rtol=0, atol=atol)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_tiny_node_sets(n):
    enc = GeometricTransformerEncoder(8, 8, 8, 2, ["self", "cross"], sigma_d=1.0, sigma_a_deg=15.0, angle_k=3)
    with torch.no_grad():
        r, s = enc(_points(n), _points(n + 1), torch.randn(1, n, 8), torch.randn(1, n + 1, 8))
    assert torch.isfinite(r).all() and torch.isfinite(s).all()
