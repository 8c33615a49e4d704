"""dipr_ros.network.kpconv / backbone: kernel disposition, KPConv maths and padding, blocks, and the
Deeper Sampling backbone's shapes and translation equivariance."""

import numpy as np
import pytest
import torch

from dipr_ros.core.config import PyramidConfig
from dipr_ros.core.errors import ConfigError
from dipr_ros.core.pyramid import Pyramid
from dipr_ros.network.backbone import KPConvBackbone, backbone_inputs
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

pytestmark = pytest.mark.learned

# SHA-256 of the float64 little-endian bytes of the shipped disposition. Changing the kernel
# points invalidates every trained checkpoint: bump checkpoint.VERSION together with this.
KERNEL_SHA256 = "565dc4853ad6a05e599b1231722ed08952b1e97c8b6fcf8329a8e6ba224bf8c6"


def test_kernel_disposition_is_fixed():
    assert kernel_points_checksum() == KERNEL_SHA256
    assert KERNEL_POINTS.shape == (15, 3)
    assert not KERNEL_POINTS.flags.writeable
    r = np.linalg.norm(KERNEL_POINTS, axis=1)
    assert r[0] == 0.0 and np.allclose(r[1:], 0.66)
    d = np.linalg.norm(KERNEL_POINTS[:, None] - KERNEL_POINTS[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 0.6  # well spread
    conv = KPConv(4, 8, radius=2.0, sigma=1.0)
    assert torch.allclose(conv.kernel_points, torch.tensor(KERNEL_POINTS * 2.0, dtype=torch.float32))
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
    assert torch.allclose(out.double(), ref, atol=1e-5)


def test_kpconv_padding_is_a_shadow_point():
    q, s, f, idx = _random_conv_inputs(seed=1)
    conv = KPConv(5, 6, radius=1.5, sigma=0.8)
    base = conv(q, s, f, idx)
    # more padding columns change nothing
    more = torch.cat([idx, torch.full((len(idx), 5), len(s))], dim=1)
    assert torch.allclose(conv(q, s, f, more), base, atol=1e-6)
    # an all-padding row gives zeros; gather_rows maps index N to a zero row
    idx2 = idx.clone()
    idx2[0] = len(s)
    assert torch.all(conv(q, s, f, idx2)[0] == 0)
    assert torch.all(gather_rows(f, torch.tensor([[len(s), 0]]))[0, 0] == 0)


def test_kpconv_translation_equivariance():
    q, s, f, idx = _random_conv_inputs(seed=2)
    conv = KPConv(5, 6, radius=1.5, sigma=0.8)
    t = torch.tensor([12.5, -7.25, 3.0])
    assert torch.allclose(conv(q + t, s + t, f, idx), conv(q, s, f, idx), atol=1e-4)


def test_blocks_shapes_and_pooling():
    q, s, f, idx = _random_conv_inputs(seed=3, c=16)
    strided = ResidualBlock(16, 16, 1.5, 0.8, groups=4, strided=True)
    assert strided(q, s, f, idx).shape == (20, 16)
    block = ResidualBlock(16, 32, 1.5, 0.8, groups=4)
    assert block(s, s, f, torch.arange(50)[:, None].expand(50, 3)).shape == (50, 32)
    assert UnaryBlock(16, 8, groups=4)(f).shape == (50, 8)
    pooled = max_pool(f, idx)
    j = [k for k in idx[0].tolist() if k < 50]
    assert torch.allclose(pooled[0], torch.clamp(f[j].max(0).values, min=0.0))  # shadow row = 0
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


def test_backbone_translation_equivariance(small_pyramid):
    pts, pcfg = small_pyramid
    net, cfg = _tiny_backbone()
    shift = 8.0 * np.array([3.0, -2.0, 1.0])  # multiple of the coarsest voxel (8 m): same voxels
    a, b = Pyramid(pts, pcfg), Pyramid(pts + shift, pcfg)
    assert a.sizes() == b.sizes()
    with torch.no_grad():
        fa, ca = net(backbone_inputs(a, cfg))
        fb, cb = net(backbone_inputs(b, cfg))
    assert torch.allclose(fa, fb, atol=1e-4) and torch.allclose(ca, cb, atol=1e-4)


def test_backbone_config_checks():
    with pytest.raises(ConfigError, match="fine_level"):
        NetworkConfig(backbone=BackboneConfig(fine_level=5)).validate()
    with pytest.raises(ConfigError, match="group_norm"):
        NetworkConfig(backbone=BackboneConfig(init_dim=16, group_norm=32)).validate()
