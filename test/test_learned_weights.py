"""The checkpoint shipped in dipr_ros/weights: found by `matcher: learned` without a path, loaded
weights-only, documented (command, per-epoch log), and registering held-out simulated LiDAR pairs."""

import numpy as np
import pytest
import torch

from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.network import checkpoint as ckpt
from dipr_ros.network.matcher import SHIPPED_WEIGHTS, WEIGHTS_DIR, default_weights
from dipr_ros.sim.samples import simulated_pairs

pytestmark = pytest.mark.learned


@pytest.mark.parametrize("preset,network", [("kitti", "kitti-small"), ("3dmatch", "3dmatch-small")])
def test_shipped_checkpoint_is_documented_and_small(preset, network):
    if default_weights(preset) is None:
        pytest.skip(f"no shipped {preset} checkpoint")
    path = WEIGHTS_DIR / SHIPPED_WEIGHTS[preset]
    assert path.stat().st_size < 20e6
    raw = torch.load(path, weights_only=True)
    assert "training_state" not in raw  # weights only, no optimizer state
    meta = raw["metadata"]
    assert meta["command"].startswith("dipr_train ") and meta["network_preset"] == network
    hist = meta["history"]
    assert len(hist) == meta["epoch"] and all(np.isfinite(e["loss"]) for e in hist)
    assert all(0.0 <= e["val_rr"] <= 1.0 for e in hist)
    assert (WEIGHTS_DIR / "README.md").is_file()
    net, _ = ckpt.load_checkpoint(path)
    assert net.cfg.name == network
    pipe = DiprPipeline(preset, {"matcher.name": "learned"})  # found without a path
    assert pipe.cfg.matcher.weights == str(path) and pipe.matcher.network.cfg.name == network


@pytest.fixture(scope="module")
def threads():
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(n)


@pytest.mark.skipif(default_weights("kitti") is None, reason="no shipped kitti checkpoint")
def test_learned_preset_registers_held_out_sim_pairs(threads):
    pipe = DiprPipeline("kitti", {"matcher.name": "learned"})  # no path: the shipped checkpoint
    assert pipe.cfg.matcher.weights.endswith(SHIPPED_WEIGHTS["kitti"])
    pairs = simulated_pairs("lidar", 3, seed=777, baseline=(2.0, 8.0), max_yaw_deg=45.0)  # not in training
    ok = []
    for s in pairs:
        res = pipe.register(s.source, s.target)
        ev = evaluate(res.transform, s.T_target_source, "KITTI", registered=res.success)
        ok.append(ev["success"])
        if ev["success"]:
            assert ev["rre_deg"] < 5.0 and ev["rte_m"] < 2.0
    assert sum(ok) >= 2, ok
