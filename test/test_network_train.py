"""dipr_ros.network.train and dipr_train: epochs with validation, checkpoints, resume, seeded
determinism, local-stage node selection, and a two-process DistributedDataParallel run (gloo)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dipr_ros.core.config import load_config
from dipr_ros.network import DIPRNetwork
from dipr_ros.network import checkpoint as ckpt
from dipr_ros.network.datasets import Augmentation, SimulatedPairs
from dipr_ros.network.train import PairLoss, TrainConfig, Trainer, _matched_points, export_weights, model_card

from numerics import unit_roundoff
from test_network_model import PIPELINE_OVERRIDES, VOXEL, tiny_network_config

pytestmark = [pytest.mark.learned, pytest.mark.usefixtures("one_thread")]  # conftest: one torch thread

ROOT = Path(__file__).resolve().parents[1]

# float32 -> float16 -> float32 (round to nearest): u16 relatively, and half the spacing of the
# float16 subnormals below its smallest normal
F16 = torch.finfo(torch.float16)
F16_RTOL = unit_roundoff(torch.float16)
F16_ATOL = F16.smallest_normal * F16.eps / 2


@pytest.fixture(scope="module")
def data():
    return (
        SimulatedPairs("lidar", 2, seed=11, azimuth_steps=256, baseline=(2.0, 5.0)),
        SimulatedPairs("lidar", 1, seed=12, azimuth_steps=256, baseline=(2.0, 5.0)),
    )


def _trainer(out, data, epochs=2, steps=2, seed=0, **kw):
    torch.manual_seed(seed)
    cfg = load_config("kitti", PIPELINE_OVERRIDES)
    tc = TrainConfig(
        epochs=epochs,
        steps_per_epoch=steps,
        lr=1e-3,
        seed=seed,
        max_points=8000,
        lr_decay=0.5,
        lr_decay_epochs=1,
        **kw,
    )
    return Trainer(
        DIPRNetwork(tiny_network_config()),
        cfg,
        tc,
        data[0],
        data[1],
        out,
        "cpu",
        Augmentation(shift=1.0),
        {"data": "sim test", "command": f"train {epochs}"},
        progress=False,
        log=lambda *_: None,
    )


def test_epochs_checkpoints_and_resume(tmp_path, data):
    t = _trainer(tmp_path, data)
    res = t.run()
    assert [e["epoch"] for e in res.log] == [1, 2]
    for e in res.log:
        assert e["steps"] == 2 and np.isfinite(e["loss"]) and 0.0 <= e["val_rr"] <= 1.0
    assert res.log[1]["lr"] == 0.5 * res.log[0]["lr"]  # step decay per epoch (x 0.5: exact)
    lines = (tmp_path / "train_log.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == [1, 2]
    raw = torch.load(res.last, weights_only=True)
    assert raw["training_state"]["epoch"] == 2 and raw["metadata"]["data"] == "sim test"
    assert res.best is not None and "training_state" not in torch.load(res.best, weights_only=True)
    # resume: the schedule, weights and history continue
    t2 = _trainer(tmp_path, data, epochs=3)
    t2.resume(res.last)
    assert t2.epoch == 2 and len(t2.history) == 2
    for a, b in zip(t2.network.parameters(), t.network.parameters()):
        assert torch.equal(a, b)
    res2 = t2.run()
    assert [e["epoch"] for e in res2.log] == [1, 2, 3]
    assert res2.log[2]["lr"] == 0.25 * res.log[0]["lr"]
    # weights-only export loads as a matcher checkpoint, cannot resume
    w = export_weights(res2.last, tmp_path / "w.pt", {"note": "test"})
    net, meta = ckpt.load_checkpoint(w)
    assert meta["note"] == "test" and meta["epoch"] == 3
    assert meta["commands"] == ["train 2"] and meta["command"] == "train 3"  # both segments recorded
    half = export_weights(res2.last, tmp_path / "h.pt", half=True)  # the shipped size
    net_h, meta_h = ckpt.load_checkpoint(half)
    assert meta_h["stored_parameters"] == "float16" and half.stat().st_size < 0.75 * w.stat().st_size
    for (name, a), b in zip(net.named_parameters(), net_h.parameters()):
        assert b.dtype == torch.float32 and torch.allclose(a, b, rtol=F16_RTOL, atol=F16_ATOL), name
    card = model_card(w)
    assert "| 3 | " in card and "earlier segment: `train 2`" in card and "val RR" in card
    with pytest.raises(ValueError, match="weights only"):
        _trainer(tmp_path / "x", data).resume(w)


@pytest.mark.numerics
def test_training_is_seeded(tmp_path, data):
    a = _trainer(tmp_path / "a", data, epochs=1, steps=1).train_epoch()
    b = _trainer(tmp_path / "b", data, epochs=1, steps=1).train_epoch()
    c = _trainer(tmp_path / "c", data, epochs=1, steps=1, seed=3).train_epoch()
    assert a["loss"] == b["loss"] and a["loss"] != c["loss"]


def test_local_stages_from_the_pairs_own_result(data):
    """Refined nodes come from the global stage's inliers; wrong matches trigger teacher forcing."""
    cfg = load_config("kitti", PIPELINE_OVERRIDES)
    torch.manual_seed(0)
    loss = PairLoss(DIPRNetwork(tiny_network_config()), cfg, TrainConfig(local_stages=2))
    s = data[0][0]
    out = loss(s, np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert out["stages"] == 3 and len(out["coarse"]) == 3 and torch.isfinite(out["loss"])
    # _matched_points: a result whose inliers agree with the GT is used as is
    src = np.random.default_rng(1).uniform(-10, 10, (50, 3))
    T = np.eye(4)
    T[:3, 3] = [1.0, 0.0, 0.0]

    class Res:  # the LGRResult fields _matched_points reads
        valid = True
        ref_corr_points = torch.from_numpy(src + [1.0, 0.0, 0.0])
        src_corr_points = torch.from_numpy(src)
        corr_scores = torch.ones(50)
        inlier_masks = torch.ones(50, dtype=torch.bool)

    rp, sp, sc, forced = _matched_points(Res, T, src + [1.0, 0.0, 0.0], src, 2 * VOXEL, 10)
    assert not forced and len(rp) == 50
    rp, sp, sc, forced = _matched_points(Res, np.eye(4), src + [1.0, 0.0, 0.0], src, 2 * VOXEL, 10)
    assert forced and sc is None  # every match is 1 m off under this GT: GT overlap instead


def test_train_config_validation():
    from dipr_ros.core.errors import ConfigError

    with pytest.raises(ConfigError, match="local_stages"):
        TrainConfig.from_dict({"local_stages": 9})
    assert TrainConfig.from_dict({"epochs": 3}).epochs == 3


TINY = [
    "--preset",
    "kitti",
    "--network",
    "kitti-small",
    "--data",
    "sim",
    "--train-pairs",
    "2",
    "--val-pairs",
    "1",
    "--epochs",
    "1",
    "--steps-per-epoch",
    "2",
    "--threads",
    "1",
    "--no-progress",
    "--set",
    f"network.backbone.voxel_size={VOXEL}",
    "--set",
    "network.backbone.num_levels=5",
    "--set",
    "network.backbone.base_radius=2.5",
    "--set",
    "network.backbone.group_norm=4",
    "--set",
    "network.encoder.hidden_dim=32",
    "--set",
    "network.encoder.blocks=[self, cross]",
    "--set",
    "pyramid.neighbor_limits=[24, 24, 24, 24, 24]",
    "--set",
    "matching.points_per_patch=32",
    "--set",
    "matching.num_correspondences=64",
    "--set",
    "train.max_points=6000",
]


def _env():
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    env.pop("WORLD_SIZE", None)
    return env


def test_dipr_train_cli(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "dipr_ros.tools.train",
            *TINY,
            "--out",
            str(out),
            "--export",
            str(tmp_path / "w.pt"),
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "epoch   1" in r.stdout and "val RR" in r.stdout and "1 process(es)" in r.stdout
    net, meta = ckpt.load_checkpoint(tmp_path / "w.pt")
    assert meta["command"].startswith("dipr_train --preset kitti") and meta["epoch"] == 1
    assert net.cfg.backbone.voxel_size == VOXEL and net.cfg.head.sinkhorn_iterations == 20
    bad = subprocess.run(
        [sys.executable, "-m", "dipr_ros.tools.train", "--data", "kitti", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=120,
    )
    assert bad.returncode == 2 and "sequences" in bad.stderr


def test_torchrun_data_parallel(tmp_path):
    """Two gloo processes under torchrun: each takes half of the epoch's pairs, rank 0 writes."""
    out = tmp_path / "ddp"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--master_port",
            str(29500 + os.getpid() % 1000),
            "-m",
            "dipr_ros.tools.train",
            *TINY,
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "2 process(es)" in r.stdout
    log = [json.loads(x) for x in (out / "train_log.jsonl").read_text().splitlines()]
    assert len(log) == 1 and log[0]["steps"] == 1  # 2 pairs over 2 ranks
    assert (out / "last.pt").is_file()
