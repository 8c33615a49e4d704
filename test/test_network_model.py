"""dipr_ros.network.model / checkpoint and network.matcher: shapes, gradients, presets,
checkpoint round trip and refusals, and an overfit run on one simulated LiDAR pair that the
pipeline with the LearnedMatcher then registers."""

import time

import numpy as np
import pytest
import torch

from dipr_ros.core.config import load_config
from dipr_ros.core.errors import ConfigError
from dipr_ros.core.geometry import overlap_mask, relative_rotation_error, relative_translation_error
from dipr_ros.core.matchers.base import Nodes
from dipr_ros.core.matching import point_to_node_partition
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.core.pyramid import Pyramid
from dipr_ros.core.refined_nodes import refine_nodes
from dipr_ros.network import DIPRNetwork, network_preset, parameter_count
from dipr_ros.network import checkpoint as ckpt
from dipr_ros.network.config import BackboneConfig, EncoderConfig, HeadConfig, LossConfig, NetworkConfig
from dipr_ros.network.losses import stage_loss
from dipr_ros.network.matcher import LearnedMatcher
from dipr_ros.sim import lidar_pair

from numerics import gamma, unit_roundoff

pytestmark = [pytest.mark.learned, pytest.mark.usefixtures("one_thread")]  # conftest: one torch thread

VOXEL = 0.4
PIPELINE_OVERRIDES = {  # a small KITTI-like pyramid: 0.4 ... 6.4 m, fine level 2 (1.6 m)
    "pyramid.voxel_size": VOXEL,
    "pyramid.num_levels": 5,
    "pyramid.base_radius": 2.5,
    "pyramid.neighbor_limits": [24] * 5,
    "matching.points_per_patch": 32,
    "matching.num_correspondences": 64,
    "lgr.acceptance_radius": 2 * VOXEL,
    "lgr.score_threshold": 0.05,
    "refined_nodes.eps": [4 * VOXEL] * 3,
    "pipeline.min_points": 16,
}


def tiny_network_config(**encoder) -> NetworkConfig:
    enc = dict(
        hidden_dim=32, num_heads=4, blocks=["self", "cross"], sigma_d=8 * VOXEL, local_sigma_d=8 * VOXEL
    )
    enc.update(encoder)
    return NetworkConfig(
        name="tiny",
        backbone=BackboneConfig(num_levels=5, voxel_size=VOXEL, base_radius=2.5, init_dim=16, group_norm=4),
        encoder=EncoderConfig(**enc),
        head=HeadConfig(sinkhorn_iterations=10),
        loss=LossConfig(positive_radius=2 * VOXEL, num_node_samples=32),
    ).validate()


@pytest.fixture(scope="module")
def pair():
    p = lidar_pair(3, azimuth_steps=256)
    for k in ("source", "target"):  # keep 25 m around each sensor: a small pair
        x = p[k]
        p[k] = x[np.linalg.norm(x[:, :2], axis=1) < 25.0].astype(np.float64)
    cfg = load_config("kitti", PIPELINE_OVERRIDES)
    p["cfg"] = cfg
    p["ref_pyr"] = Pyramid(p["target"], cfg.pyramid)
    p["src_pyr"] = Pyramid(p["source"], cfg.pyramid)
    return p


def _nodes(cloud, points, k, index=None):
    masks, idx, kmask = point_to_node_partition(cloud.fine_points, points, k)
    return Nodes(points, index, masks, idx, kmask)


def _local_indices(pair):
    """Teacher-forced refined nodes: Refined Nodes on the fine points inside the GT overlap."""
    cfg, T = pair["cfg"], pair["T_target_source"]
    fr, fs = pair["ref_pyr"].points[2], pair["src_pyr"].points[2]
    ref_in = overlap_mask(fr, fs, np.linalg.inv(T), 4 * VOXEL)
    src_in = overlap_mask(fs, fr, T, 4 * VOXEL)
    rng = np.random.default_rng(0)
    out = []
    for pts, mask, pyr in ((fr, ref_in, pair["ref_pyr"]), (fs, src_in, pair["src_pyr"])):
        rn = refine_nodes(
            pts[mask], np.ones(int(mask.sum())), pts, len(pyr.points[-1]), 1, cfg.refined_nodes, rng
        )
        out.append(torch.from_numpy(rn.indices))
    return out


def _losses(net, pair, local_idx, generator):
    k = pair["cfg"].matching.points_per_patch
    T = torch.tensor(pair["T_target_source"], dtype=torch.float32)
    ref, src = net.cloud_features(pair["ref_pyr"]), net.cloud_features(pair["src_pyr"])
    with torch.no_grad():
        rn0, sn0 = _nodes(ref, ref.node_points, k), _nodes(src, src.node_points, k)
        ri, si = local_idx
        rn1, sn1 = _nodes(ref, ref.fine_points[ri], k, ri), _nodes(src, src.fine_points[si], k, si)
    l0 = stage_loss(net, 0, ref, src, rn0, sn0, T, generator=generator)
    l1 = stage_loss(net, 1, ref, src, rn1, sn1, T, generator=generator)
    return l0, l1


# ---------------------------------------------------------------------------------------------
# shapes, gradients, presets


@pytest.mark.numerics
def test_forward_shapes_and_gradients(pair):
    torch.manual_seed(0)
    net = DIPRNetwork(tiny_network_config())
    ref = net.cloud_features(pair["ref_pyr"])
    sizes = pair["ref_pyr"].sizes()
    assert ref.fine_points.shape == (sizes[2], 3) and ref.fine_feats.shape == (sizes[2], 256)
    assert ref.node_points.shape == (sizes[-1], 3)
    assert ref.extra["node_feats"].shape == (sizes[-1], 16 * 16)
    # own frame: the pyramid's float64 points cast to float32, one rounding
    assert np.allclose(
        ref.fine_points.numpy(), pair["ref_pyr"].points[2], rtol=unit_roundoff(np.float32), atol=0
    )
    src = net.cloud_features(pair["src_pyr"])
    n0 = _nodes(ref, ref.node_points, 32)
    m0 = _nodes(src, src.node_points, 32)
    rf, sf = net.encode_nodes(0, ref, src, n0, m0)
    assert rf.shape == (sizes[-1], 256) and sf.shape == (len(src.node_points), 256)
    # F.normalize: a sum of 256 squares (gamma(256), halved by the root), the root, the division;
    # then this norm again: gamma(256 + 3) of 1
    assert torch.allclose(
        rf.norm(dim=1), torch.ones(len(rf)), rtol=0, atol=gamma(rf.shape[1] + 3, torch.float32)
    )
    idx = torch.arange(0, 40)
    rl, sl = net.encode_nodes(
        1, ref, src, _nodes(ref, ref.fine_points[idx], 32, idx), _nodes(src, src.fine_points[idx], 32, idx)
    )
    assert rl.shape == (40, 256) and sl.shape == (40, 256)
    la = net.match_patches(
        torch.randn(5, 32, 256),
        torch.randn(5, 30, 256),
        torch.ones(5, 32, dtype=torch.bool),
        torch.ones(5, 30, dtype=torch.bool),
    )
    assert la.shape == (5, 33, 31)
    # every parameter is reached by the global + local stage losses
    l0, l1 = _losses(net, pair, _local_indices(pair), torch.Generator().manual_seed(0))
    assert l0["num_node_pairs"] > 10 and l1["num_node_pairs"] > 10
    (l0["loss"] + l1["loss"]).backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing


def test_encoder_variants(pair):
    shared = DIPRNetwork(tiny_network_config(shared_encoder=True))
    separate = DIPRNetwork(tiny_network_config())
    assert shared.local_encoder is None and shared.local_in_proj is not None
    assert parameter_count(shared) < parameter_count(separate)
    glob = DIPRNetwork(tiny_network_config(local_stages=False))
    ref = glob.cloud_features(pair["ref_pyr"])
    idx = torch.arange(10)
    nodes = _nodes(ref, ref.fine_points[idx], 32, idx)
    with torch.no_grad():
        cloud = shared.cloud_features(pair["ref_pyr"])
        assert shared.encode_nodes(1, cloud, cloud, nodes, nodes)[0].shape == (10, 256)
        with pytest.raises(RuntimeError, match="no local encoder"):
            glob.encode_nodes(1, ref, ref, nodes, nodes)


def test_presets():
    for name in ("kitti", "3dmatch", "geotransformer-kitti", "geotransformer-3dmatch"):
        cfg = network_preset(name)
        assert NetworkConfig.from_dict(cfg.to_dict()) == cfg
    k, m = network_preset("kitti"), network_preset("3dmatch")
    assert k.backbone.coarse_dim == 64 * 32 and m.backbone.coarse_dim == 64 * 16
    assert k.backbone.start_level == 1 and network_preset("geotransformer-kitti").backbone.start_level == 0
    assert (k.encoder.hidden_dim, m.encoder.hidden_dim) == (128, 256)
    # GeoTransformer's 3DMatch model has 9.83 M parameters; the baseline preset reproduces it
    n = parameter_count(DIPRNetwork(network_preset("geotransformer-3dmatch")))
    assert n == pytest.approx(9.83e6, rel=1e-3)
    with pytest.raises(ConfigError, match="unknown network preset"):
        network_preset("nope")


# ---------------------------------------------------------------------------------------------
# checkpoints and the matcher's refusals


@pytest.mark.numerics
def test_checkpoint_round_trip(tmp_path, pair):
    torch.manual_seed(1)
    net = DIPRNetwork(tiny_network_config()).eval()
    path = ckpt.save_checkpoint(tmp_path / "w.pt", net, {"epoch": 3, "dataset": "sim", "rr": [0.5, 0.9]})
    raw = torch.load(path, weights_only=True)  # plain data only
    assert raw["architecture"] == ckpt.ARCHITECTURE and raw["version"] == ckpt.VERSION
    net2, meta = ckpt.load_checkpoint(path)
    assert meta == {"epoch": 3, "dataset": "sim", "rr": [0.5, 0.9]}
    assert net2.cfg == net.cfg and not net2.training
    with torch.no_grad():
        a = net.cloud_features(pair["ref_pyr"]).fine_feats
        b = net2.cloud_features(pair["ref_pyr"]).fine_feats
    assert torch.equal(a, b)
    with pytest.raises(TypeError, match="plain value"):
        ckpt.save_checkpoint(tmp_path / "bad.pt", net, {"when": object()})


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("architecture", "geotransformer", "architecture"),
        ("version", ckpt.VERSION + 1, "version"),
        ("format", "something", "not a dipr_ros"),
        ("kernel_points_sha256", "0" * 64, "kernel"),
    ],
)
def test_checkpoint_refuses_other_architectures(tmp_path, field, value, match):
    net = DIPRNetwork(tiny_network_config())
    path = ckpt.save_checkpoint(tmp_path / "w.pt", net)
    data = torch.load(path, weights_only=True)
    data[field] = value
    torch.save(data, tmp_path / "other.pt")
    with pytest.raises(ckpt.CheckpointError, match=match):
        ckpt.load_checkpoint(tmp_path / "other.pt")


def test_checkpoint_refuses_pickles_and_missing_files(tmp_path):
    torch.save(torch.nn.Linear(2, 2), tmp_path / "module.pt")  # a pickled object, not plain data
    with pytest.raises(ckpt.CheckpointError, match="weights_only"):
        ckpt.load_checkpoint(tmp_path / "module.pt")
    with pytest.raises(ckpt.CheckpointError, match="no such"):
        ckpt.load_checkpoint(tmp_path / "absent.pt")
    net = DIPRNetwork(tiny_network_config())
    data = torch.load(ckpt.save_checkpoint(tmp_path / "w.pt", net), weights_only=True)
    data["state_dict"].pop("sinkhorn.alpha")
    torch.save(data, tmp_path / "partial.pt")
    with pytest.raises(ckpt.CheckpointError, match="do not fit"):
        ckpt.load_checkpoint(tmp_path / "partial.pt")


def test_learned_matcher_needs_weights_and_the_right_pyramid(tmp_path, monkeypatch):
    import dipr_ros.network.matcher as learned

    cfg = load_config("kitti", PIPELINE_OVERRIDES)
    monkeypatch.setattr(learned, "SHIPPED_WEIGHTS", {})  # as for a preset without shipped weights
    for weights in (None, ""):
        with pytest.raises(ConfigError, match="needs trained weights"):
            LearnedMatcher(cfg, torch.device("cpu"), weights)
    path = ckpt.save_checkpoint(tmp_path / "w.pt", DIPRNetwork(tiny_network_config()))
    with pytest.raises(ConfigError, match="voxel_size"):
        LearnedMatcher(load_config("kitti", {**PIPELINE_OVERRIDES, "pyramid.voxel_size": 0.3}), "cpu", path)
    glob = ckpt.save_checkpoint(tmp_path / "g.pt", DIPRNetwork(tiny_network_config(local_stages=False)))
    with pytest.raises(ConfigError, match="max_local_iterations"):
        LearnedMatcher(cfg, "cpu", glob)
    LearnedMatcher(
        load_config("kitti", {**PIPELINE_OVERRIDES, "pipeline.max_local_iterations": 0}), "cpu", glob
    )


# ---------------------------------------------------------------------------------------------
# overfit one pair, then register it with the pipeline

STEPS = 100


@pytest.fixture(scope="module")
def trained(pair, tmp_path_factory):
    torch.manual_seed(0)
    net = DIPRNetwork(tiny_network_config())
    local_idx = _local_indices(pair)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    warmup = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / 20))
    history = []
    t0 = time.perf_counter()
    _train(net, pair, local_idx, opt, warmup, history)
    path = ckpt.save_checkpoint(
        tmp_path_factory.mktemp("weights") / "overfit.pt",
        net,
        {"steps": STEPS, "pair": "lidar_pair(3, azimuth_steps=256), 25 m crop"},
    )
    return np.array(history), path, time.perf_counter() - t0


def _train(net, pair, local_idx, opt, warmup, history):
    for _ in range(STEPS):
        l0, l1 = _losses(net, pair, local_idx, torch.Generator().manual_seed(0))  # same GT samples each step
        loss = 0.5 * (l0["loss"] + l1["loss"])
        opt.zero_grad()
        loss.backward()
        opt.step()
        warmup.step()
        parts = (loss, l0["coarse"], l0["fine"], l1["coarse"], l1["fine"])
        history.append([float(x.detach()) for x in parts])


def test_overfit_one_pair_loss_drops(trained):
    history, _, seconds = trained
    first, last = history[0], history[-5:].mean(axis=0)
    print(
        f"overfit: {STEPS} steps in {seconds:.1f} s; loss {first[0]:.3f} -> {last[0]:.3f}; "
        f"global coarse/fine {last[1]:.3f}/{last[2]:.3f}, local {last[3]:.3f}/{last[4]:.3f}"
    )
    assert np.isfinite(history).all()
    assert last[0] < first[0] / 4  # the total loss falls by a large factor
    assert last[2] < first[2] / 5 and last[4] < first[4] / 5  # point matching NLL, both stages
    assert last[1] < 0.6 * first[1] and last[3] < 0.6 * first[3]  # circle loss (floor ~0.15 here)


def test_pipeline_with_learned_matcher_registers_the_pair(pair, trained):
    _, path, _ = trained
    pipe = DiprPipeline(pair["cfg"])
    pipe.matcher = LearnedMatcher(pipe.cfg, pipe.device, path)
    assert pipe.matcher.metadata["steps"] == STEPS
    res = pipe.register(pair["source"], pair["target"])
    T = pair["T_target_source"]
    assert res.success, res.failure_reason
    rre, rte = relative_rotation_error(res.transform, T), relative_translation_error(res.transform, T)
    print(
        f"learned pipeline on the overfit pair: {res.exit_stage}, RRE {rre:.2f} deg, RTE {rte:.3f} m, "
        f"{res.stages[0].num_inliers} global inliers"
    )
    assert rre < 2.0 and rte < 0.3


def test_network_presets_are_built_on_the_pipeline_presets_pyramids():
    """(levels, voxel, radius, fine level) of each network preset: the pipeline preset's pyramid,
    one level fewer without Deeper Sampling."""
    from dipr_ros.network.config import NETWORK_PRESETS, network_preset

    expected = {
        "kitti": (6, 0.3, 4.25, 2),
        "geotransformer-kitti": (5, 0.3, 4.25, 1),
        "3dmatch": (5, 0.025, 2.5, 2),
        "geotransformer-3dmatch": (4, 0.025, 2.5, 1),
    }
    for name in NETWORK_PRESETS:
        b = network_preset(name).backbone
        got = (b.num_levels, b.voxel_size, b.base_radius, b.fine_level)
        assert got == expected[name.removesuffix("-small")], name
        assert b.start_level == (0 if name.startswith("geotransformer") else 1)
