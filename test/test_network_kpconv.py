"""dipr_ros.network.kpconv / backbone: kernel disposition, KPConv maths and padding, blocks, and the
Deeper Sampling backbone's shapes and translation equivariance."""

import numpy as np
import pytest
import torch

from dipr_ros.core.config import PyramidConfig
from dipr_ros.core.errors import ConfigError
from dipr_ros.core.pyramid import Pyramid
from dipr_ros.network.backbone import BackboneInputs, KPConvBackbone, backbone_inputs
from dipr_ros.network.config import BackboneConfig, NetworkConfig
from dipr_ros.network.kpconv import (
    KERNEL_POINTS,
    KPConv,
    ResidualBlock,
    UnaryBlock,
    gather_rows,
    kernel_points_checksum,
    max_pool,
    nearest_upsample,
)

from conftest import structured_scene
from numerics import elementwise_rtol, gamma, reduction_atol, unit_roundoff

pytestmark = pytest.mark.learned

F32 = torch.float32
U32 = unit_roundoff(F32)

# SHA-256 of the float64 little-endian bytes of the shipped disposition. Changing the kernel
# points invalidates every trained checkpoint: bump checkpoint.VERSION together with this.
KERNEL_SHA256 = "565dc4853ad6a05e599b1231722ed08952b1e97c8b6fcf8329a8e6ba224bf8c6"


@pytest.mark.numerics
def test_kernel_disposition_is_fixed():
    assert kernel_points_checksum() == KERNEL_SHA256
    assert KERNEL_POINTS.shape == (15, 3)
    assert not KERNEL_POINTS.flags.writeable
    r = np.linalg.norm(KERNEL_POINTS, axis=1)
    # _D = 0.66 / sqrt(3) (two roundings, doubled by the square, halved by the root), 3 squares
    # summed, the square root: gamma(6)
    assert r[0] == 0.0 and np.allclose(r[1:], 0.66, rtol=gamma(6, np.float64), atol=0)
    d = np.linalg.norm(KERNEL_POINTS[:, None] - KERNEL_POINTS[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 0.6  # well spread
    conv = KPConv(4, 8, radius=2.0, sigma=1.0)
    assert torch.equal(conv.kernel_points, torch.tensor(KERNEL_POINTS * 2.0, dtype=torch.float32))
    assert "kernel_points" not in conv.state_dict()  # never loaded from (or rotated by) a checkpoint


def _random_conv_inputs(seed=0, m=20, n=50, h=12, c=5):
    g = torch.Generator().manual_seed(seed)
    s_points = torch.rand(n, 3, generator=g) * 4.0
    q_points = s_points[:m] + 0.1 * torch.randn(m, 3, generator=g)
    s_feats = torch.randn(n, c, generator=g)
    d = torch.cdist(q_points, s_points)
    idx = d.argsort(dim=1)[:, :h]
    idx = torch.where(torch.gather(d, 1, idx) < 1.5, idx, torch.full_like(idx, n))  # padding = N
    return q_points, s_points, s_feats, idx


def _kpconv_deviation(conv, q, s, f, idx, pos_err=0.0):
    """Bound (M, C_out) on |conv(q, s, f, idx) - exact| (float32, first order) when the offsets
    y = s_j - q_i are off by <= pos_err (2-norm): |y|^2 - 2 y.kp + |kp|^2 rounds by gamma(5)
    (|y| + |kp|)^2 = e, the distance d by min(sqrt(e), e / d); the influence 1 - d / sigma by that
    / sigma + gamma(3) (root, division, subtraction); then the chained sums over the H neighbours
    and the K C_in kernel inputs of |W| h |f| (Higham 3.5) and the division by the count."""
    pad = lambda x: torch.cat([x, x.new_zeros(1, x.shape[1])]).double()  # the shadow row
    valid = (idx < len(s))[..., None]  # (M, H, 1)
    y = pad(s)[idx] - q.double()[:, None]  # (M, H, 3) exact offsets
    kp = conv.kernel_points.double()  # (K, 3)
    d = (y[:, :, None] - kp).norm(dim=-1)  # (M, H, K)
    e = gamma(5, F32) * (y.norm(dim=-1, keepdim=True) + kp.norm(dim=1)) ** 2
    dd = pos_err + torch.minimum(e.sqrt(), torch.where(d > 0, e / d, torch.inf))
    dh = torch.where(valid & (d < conv.sigma + dd), dd / conv.sigma + gamma(3, F32), 0.0)  # else 0 in both
    h = torch.where(valid, (1.0 - d / conv.sigma).clamp(min=0.0), 0.0)
    fa, wa = pad(f).abs()[idx], conv.weights.detach().double().abs()  # (M, H, C_in), (K, C_in, C_out)
    mag = torch.einsum("mhk,mhc,kcd->md", h, fa, wa)
    sens = torch.einsum("mhk,mhc,kcd->md", dh, fa, wa)
    count = valid.sum(1).clamp(min=1)  # (M, 1)
    sums = gamma(idx.shape[1] + wa.shape[0] * wa.shape[1], F32) + U32
    return (sens + sums * mag) / count


@pytest.mark.numerics
def test_kpconv_matches_brute_force():
    q, s, f, idx = _random_conv_inputs()
    conv = KPConv(5, 7, radius=1.5, sigma=0.8)
    out = conv(q, s, f, idx)
    assert out.shape == (20, 7)
    kp, w = conv.kernel_points.double(), conv.weights.detach().double()
    ref = torch.zeros(20, 7, dtype=torch.float64)
    for i in range(20):
        valid = [j for j in idx[i].tolist() if j < len(s)]
        for j in valid:
            y = (s[j] - q[i]).double()
            h = torch.clamp(1.0 - (y[None] - kp).norm(dim=1) / 0.8, min=0.0)  # (K,)
            ref[i] += torch.einsum("k,c,kcd->d", h, f[j].double(), w)
        ref[i] /= max(len(valid), 1)
    # the same float32 offsets y in both (the float64 reference's own rounding is 2^-29 of this)
    bound = _kpconv_deviation(conv, q, s, f, idx)
    assert ((out.detach().double() - ref).abs() <= bound).all()


@pytest.mark.numerics
def test_kpconv_padding_is_a_shadow_point():
    q, s, f, idx = _random_conv_inputs(seed=1)
    conv = KPConv(5, 6, radius=1.5, sigma=0.8)
    with torch.no_grad():
        base = conv(q, s, f, idx)
        two = 2 * _kpconv_deviation(conv, q, s, f, idx)  # two evaluations of the same sums
        # more padding columns change nothing; nor does the order of a row's neighbours
        more = torch.cat([idx, torch.full((len(idx), 5), len(s))], dim=1)
        assert ((conv(q, s, f, more) - base).abs() <= two).all()
        assert ((conv(q, s, f, idx.flip(1)) - base).abs() <= two).all()
    # an all-padding row gives zeros; gather_rows maps index N to a zero row
    idx2 = idx.clone()
    idx2[0] = len(s)
    assert torch.all(conv(q, s, f, idx2)[0] == 0)
    assert torch.all(gather_rows(f, torch.tensor([[len(s), 0]]))[0, 0] == 0)


@pytest.mark.numerics
def test_kpconv_translation_equivariance():
    q, s, f, idx = _random_conv_inputs(seed=2)
    conv = KPConv(5, 6, radius=1.5, sigma=0.8)
    t = torch.tensor([12.5, -7.25, 3.0])
    with torch.no_grad():
        moved, base = conv(q + t, s + t, f, idx), conv(q, s, f, idx)
        # y = fl(s - q) is off by u |y|; fl(fl(s + t) - fl(q + t)) by u (|s + t| + |q + t| + |y|)
        norm = lambda x: float(x.norm(dim=1).max())
        y = norm(s) + norm(q)
        bound = _kpconv_deviation(conv, q, s, f, idx, U32 * y) + _kpconv_deviation(
            conv, q, s, f, idx, U32 * (norm(s + t) + norm(q + t) + y)
        )
    assert ((moved - base).abs() <= bound).all()


@pytest.mark.numerics
def test_blocks_shapes_and_pooling():
    q, s, f, idx = _random_conv_inputs(seed=3, c=16)
    strided = ResidualBlock(16, 16, 1.5, 0.8, groups=4, strided=True)
    assert strided(q, s, f, idx).shape == (20, 16)
    block = ResidualBlock(16, 32, 1.5, 0.8, groups=4)
    assert block(s, s, f, torch.arange(50)[:, None].expand(50, 3)).shape == (50, 32)
    assert UnaryBlock(16, 8, groups=4)(f).shape == (50, 8)
    pooled = max_pool(f, idx)
    j = [k for k in idx[0].tolist() if k < 50]
    assert torch.equal(pooled[0], torch.clamp(f[j].max(0).values, min=0.0))  # shadow row = 0
    up = nearest_upsample(f[:10], torch.tensor([[3], [9], [0]]))
    assert torch.equal(up, f[[3, 9, 0]])
    with pytest.raises(ValueError, match="groups"):
        UnaryBlock(16, 10, groups=4)


@pytest.fixture(scope="module")
def small_pyramid():
    pts = structured_scene(seed=7, n_points=6000)
    cfg = PyramidConfig(voxel_size=0.5, num_levels=5, base_radius=2.5, neighbor_limits=[20] * 5, fine_level=2)
    return pts, cfg


def _tiny_backbone(deeper=True, num_levels=5, fine_level=2):
    cfg = BackboneConfig(
        deeper_sampling=deeper,
        num_levels=num_levels,
        voxel_size=0.5,
        base_radius=2.5,
        fine_level=fine_level,
        init_dim=8,
        output_dim=24,
        group_norm=2,
    )
    NetworkConfig(backbone=cfg).validate()
    torch.manual_seed(0)
    return KPConvBackbone(cfg).eval(), cfg


@pytest.mark.parametrize("deeper,fine_level", [(True, 2), (False, 1)])
def test_backbone_shapes(small_pyramid, deeper, fine_level):
    pts, pcfg = small_pyramid
    net, cfg = _tiny_backbone(deeper, fine_level=fine_level)
    pyr = Pyramid(pts, pcfg)
    inputs = backbone_inputs(pyr, cfg)
    assert (inputs.points[0] is None) == deeper  # Deeper Sampling never reads level 0
    with torch.no_grad():
        fine, coarse = net(inputs)
    sizes = pyr.sizes()
    assert fine.shape == (sizes[fine_level], 24)
    n_stages = 5 - (1 if deeper else 0)
    assert coarse.shape == (sizes[-1], 8 * 2**n_stages)
    assert torch.isfinite(fine).all() and torch.isfinite(coarse).all()


@pytest.mark.numerics
def test_backbone_translation_equivariance(small_pyramid):
    pts, pcfg = small_pyramid
    net, cfg = _tiny_backbone()
    shift = 8.0 * np.array([3.0, -2.0, 1.0])  # multiple of the coarsest voxel (8 m): same voxels
    a, b = Pyramid(pts, pcfg), Pyramid(pts + shift, pcfg)
    assert a.sizes() == b.sizes()
    ia, ib = backbone_inputs(a, cfg), backbone_inputs(b, cfg)
    # centred in float64 (voxel means level by level, then their mean), cast to float32 once each
    drift = reduction_atol(np.float64, len(pts), np.abs(pts).max() + np.abs(shift).max(), cfg.num_levels + 1)
    for x, y in zip(ia.points, ib.points):
        if x is not None:
            assert torch.allclose(x, y, rtol=0, atol=elementwise_rtol(F32, 1) * float(x.abs().max()) + drift)
    # the same neighbour sets (equidistant points may come in another order); nearest first
    rows = lambda xs: [None if x is None else x.sort(1).values for x in xs]
    for name in ("neighbors", "subsampling"):
        for x, y in zip(rows(getattr(ia, name)), rows(getattr(ib, name))):
            assert (x is None and y is None) or torch.equal(x, y)
    assert all((x is None and y is None) or torch.equal(x, y) for x, y in zip(ia.upsampling, ib.upsampling))
    # KPConv and max_pool do not depend on that order (test_kpconv_padding_is_a_shadow_point): in
    # one order and on a's points the inputs differ only in the offset, which the backbone must not read
    same = lambda i: BackboneInputs(ia.points, rows(i.neighbors), rows(i.subsampling), i.upsampling, i.offset)
    assert not torch.equal(ia.offset, ib.offset)
    with torch.no_grad():
        fa, ca = net(same(ia))
        fb, cb = net(same(ib))
    assert torch.equal(fa, fb) and torch.equal(ca, cb)


def test_backbone_config_checks():
    with pytest.raises(ConfigError, match="fine_level"):
        NetworkConfig(backbone=BackboneConfig(fine_level=5)).validate()
    with pytest.raises(ConfigError, match="group_norm"):
        NetworkConfig(backbone=BackboneConfig(init_dim=16, group_norm=32)).validate()
