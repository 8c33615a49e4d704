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

pytestmark = pytest.mark.learned


def _points(n=12, seed=0, batch=1):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, n, 3, generator=g, dtype=torch.float64).float() * 10.0


def test_sinusoidal_embedding():
    x = torch.tensor([0.0, 1.0, 2.5])
    e = sinusoidal_embedding(x, 8)
    assert e.shape == (3, 8)
    assert torch.allclose(e[0], torch.tensor([0.0, 1.0] * 4))  # sin 0, cos 0
    assert torch.allclose(e[:, 0], torch.sin(x)) and torch.allclose(e[:, 1], torch.cos(x))
    assert torch.allclose(e[:, 2], torch.sin(x * 10000 ** (-2 / 8)))


def test_structure_embedding_is_rigid_invariant():
    torch.manual_seed(0)
    emb = GeometricStructureEmbedding(16, sigma_d=2.0, sigma_a_deg=15.0, angle_k=3)
    p = _points()
    R = torch.tensor(random_rotation(np.random.default_rng(0)), dtype=torch.float32)
    q = p @ R.T + torch.tensor([5.0, -3.0, 2.0])
    with torch.no_grad():
        a, b = emb(p), emb(q)
    assert a.shape == (1, 12, 12, 16)
    assert torch.allclose(a, b, atol=2e-4)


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
    with torch.no_grad():
        assert torch.allclose(out[i, j], ref + a.max(0).values, atol=1e-4)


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
    assert torch.allclose(out[0], ref, atol=1e-5)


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
    assert torch.allclose(a[0][:, :4], b[0][:, :4], atol=1e-5)
    assert torch.allclose(a[1][:, :5], b[1][:, :5], atol=1e-5)


def test_cross_attention_is_sequential():
    torch.manual_seed(4)
    tr = GeometricTransformer(16, 4, ["cross"]).eval()
    ref, src = torch.randn(1, 6, 16), torch.randn(1, 7, 16)
    with torch.no_grad():
        r, s = tr(ref, src, None, None)
        layer = tr.layers[0]
        r_ref = layer(ref, src)
        s_ref = layer(src, r_ref)  # src attends to the already updated ref
    assert torch.allclose(r, r_ref) and torch.allclose(s, s_ref)


def test_encoder_shapes_and_permutation_equivariance():
    torch.manual_seed(5)
    enc = GeometricTransformerEncoder(
        32, 16, 24, 4, ["self", "cross"] * 2, sigma_d=3.0, sigma_a_deg=15.0, angle_k=3
    ).eval()
    rp, sp = _points(10, 1), _points(9, 2)
    rf, sf = torch.randn(1, 10, 32), torch.randn(1, 9, 32)
    with torch.no_grad():
        r, s = enc(rp, sp, rf, sf)
        perm = torch.randperm(10)
        r2, s2 = enc(rp[:, perm], sp, rf[:, perm], sf)
    assert r.shape == (1, 10, 24) and s.shape == (1, 9, 24)
    assert torch.allclose(r[:, perm], r2, atol=1e-4) and torch.allclose(s, s2, atol=1e-4)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_tiny_node_sets(n):
    enc = GeometricTransformerEncoder(8, 8, 8, 2, ["self", "cross"], sigma_d=1.0, sigma_a_deg=15.0, angle_k=3)
    with torch.no_grad():
        r, s = enc(_points(n), _points(n + 1), torch.randn(1, n, 8), torch.randn(1, n + 1, 8))
    assert torch.isfinite(r).all() and torch.isfinite(s).all()
