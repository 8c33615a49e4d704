"""dipr_ros.network.datasets: the KITTI odometry and 3DMatch (Predator / GeoTransformer / gt.log)
layouts on tiny fixtures written here, safe unpickling, simulated pairs, and augmentation that
keeps the ground truth exact."""

import pickle

import numpy as np
import pytest
import torch

from dipr_ros.core.geometry import apply_transform
from dipr_ros.io.pairs import PairSample
from dipr_ros.network import datasets as ds

from numerics import PHYSICAL_TOLERANCE, reduction_atol, unit_roundoff

pytestmark = pytest.mark.learned

GT_LOG_DECIMALS = 9  # the gt.log written below


def _gt_atol(source, target, cond, scale=1.0, shift=0.0, depth=4):
    """Bound on |T source - target| (float64) for float32 clouds that are one rounding each of an
    exact rigid motion of one cloud: u |source| (a rotation keeps the 2-norm) + u |target|, times
    the clouds' common `scale`; plus `depth` float64 4x4 products / inverses (backward stable) of
    transforms of condition <= `cond` applied to the scaled points, shifted by <= `shift` per axis."""
    f32 = unit_roundoff(np.float32) * float(np.linalg.norm(source, axis=1).max() + np.abs(target).max())
    reach = scale * float(np.abs(source).sum(1).max() + np.abs(target).max()) + 3 * shift
    return scale * f32 + reduction_atol(np.float64, 4, cond * reach, depth)


def _pose(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def _world(n=2000, seed=0):
    return np.random.default_rng(seed).uniform(-30, 30, (n, 3))


@pytest.mark.numerics
def test_kitti_odometry_layout(tmp_path):
    # camera-frame poses 6 m apart; Tr maps velodyne -> camera (x forward -> z forward)
    Tr = np.eye(4)
    Tr[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    Tr[:3, 3] = [0.1, -0.2, 0.3]
    world_T_velo = [_pose(0.05 * k, [6.0 * k, 0.5 * k, 0.0]) for k in range(5)]
    cam = [Tr @ v @ np.linalg.inv(Tr) for v in world_T_velo]  # P_k = Tr velo_k Tr^-1
    seq = tmp_path / "sequences" / "03"
    (seq / "velodyne").mkdir(parents=True)
    (tmp_path / "poses").mkdir()
    tr = " ".join(map(str, Tr[:3].ravel()))
    (seq / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + tr + "\n")
    np.savetxt(tmp_path / "poses" / "03.txt", np.array([c[:3].ravel() for c in cam]))
    W = _world()
    for k, v in enumerate(world_T_velo):
        pts = apply_transform(W, np.linalg.inv(v)).astype(np.float32)
        np.hstack([pts, np.ones((len(pts), 1), np.float32)]).tofile(seq / "velodyne" / f"{k:06d}.bin")
    pairs = ds.KittiOdometryPairs(tmp_path, sequences=[3], min_distance=10.0)
    assert len(pairs) == 2  # 0 -> 2 (12 m), 2 -> 4
    s = pairs[1]
    assert s.id == "03_000002_000004" and s.benchmark == "KITTI" and s.source.shape == (2000, 3)
    assert np.allclose(apply_transform(s.source.astype(np.float64), s.T_target_source), s.target, atol=1e-3)
    with pytest.raises(ds.DatasetError, match="no pairs"):
        ds.KittiOdometryPairs(tmp_path, sequences=[3], min_distance=100.0)
    with pytest.raises(ds.DatasetError, match="sequences"):
        ds.KittiOdometryPairs(tmp_path / "poses")
    (seq / "velodyne" / "000004.bin").unlink()
    with pytest.raises(ds.DatasetError, match="4 scans but 5 poses"):
        ds.KittiOdometryPairs(tmp_path, sequences=[3])
    bad = tmp_path / "odd.bin"
    np.zeros(7, np.float32).tofile(bad)
    with pytest.raises(ds.DatasetError, match="multiple of 4"):
        ds.read_kitti_scan(bad)


def _fragments(root, scene="7-scenes-chess"):
    """Two fragments of one world cloud, T_0_1 (fragment 1 into fragment 0) and the largest
    condition number of the poses inverted on the way."""
    W = _world(800, 1) * 0.05
    T0, T1 = _pose(0.3, [0.1, 0.2, 0.0]), _pose(-0.4, [0.5, -0.1, 0.2])
    f0 = apply_transform(W, np.linalg.inv(T0)).astype(np.float32)
    f1 = apply_transform(W, np.linalg.inv(T1)).astype(np.float32)
    d = root / scene
    d.mkdir(parents=True)
    torch.save(f0, d / "cloud_bin_0.pth")  # GeoTransformer stores numpy arrays with torch.save
    np.save(d / "cloud_bin_1.npy", f1)
    return f0, f1, np.linalg.inv(T0) @ T1, max(np.linalg.cond(T0), np.linalg.cond(T1))


@pytest.mark.numerics
def test_3dmatch_geotransformer_and_predator_metadata(tmp_path):
    f0, f1, T, cond = _fragments(tmp_path)
    geo = [
        {
            "scene_name": "7-scenes-chess",
            "frag_id0": 0,
            "frag_id1": 1,
            "overlap": 0.6,
            "pcd0": "7-scenes-chess/cloud_bin_0.pth",
            "pcd1": "7-scenes-chess/cloud_bin_1.npy",
            "rotation": T[:3, :3],
            "translation": T[:3, 3],
        }
    ]
    (tmp_path / "train.pkl").write_bytes(pickle.dumps(geo))
    pred = {
        "src": ["7-scenes-chess/cloud_bin_1.npy"],
        "tgt": ["7-scenes-chess/cloud_bin_0.pth"],
        "rot": np.array([T[:3, :3]]),
        "trans": np.array([T[:3, 3:]]),
        "overlap": np.array([0.6]),
    }
    (tmp_path / "predator.pkl").write_bytes(pickle.dumps(pred))
    for meta in ("train.pkl", "predator.pkl"):
        pairs = ds.ThreeDMatchPairs(tmp_path, tmp_path / meta)
        assert len(pairs) == 1
        s = pairs[0]
        assert s.kind == "rgbd" and s.overlap == 0.6  # float(0.6) of the metadata, no arithmetic
        moved = apply_transform(s.source.astype(np.float64), s.T_target_source)
        assert np.allclose(moved, s.target, rtol=0, atol=_gt_atol(s.source, s.target, cond))
    assert len(ds.ThreeDMatchPairs(tmp_path, tmp_path / "train.pkl", min_overlap=0.3)) == 1
    with pytest.raises(ds.DatasetError, match="overlap"):
        ds.ThreeDMatchPairs(tmp_path, tmp_path / "train.pkl", min_overlap=0.7)


@pytest.mark.numerics
def test_3dmatch_gt_log_layout(tmp_path):
    f0, f1, T, cond = _fragments(tmp_path, "redkitchen")
    lines = ["0 1 2"] + [" ".join(f"{v:.{GT_LOG_DECIMALS}f}" for v in row) for row in T]
    (tmp_path / "redkitchen" / "gt.log").write_text("\n".join(lines) + "\n")
    pairs = ds.ThreeDMatchPairs(tmp_path)
    s = pairs[0]
    # plus T's entries written with 9 decimals: 0.5e-9 (|p|_1 + 1)
    printed = 0.5 * 10.0**-GT_LOG_DECIMALS * (np.abs(s.source).sum(1).max() + 1.0)
    atol = _gt_atol(s.source, s.target, cond) + printed
    assert np.allclose(
        apply_transform(s.source.astype(np.float64), s.T_target_source), s.target, rtol=0, atol=atol
    )
    (tmp_path / "redkitchen" / "gt.log").write_text("0 1 2\n1 0 0 0\n")
    with pytest.raises(ds.DatasetError, match="groups of 5"):
        ds.ThreeDMatchPairs(tmp_path)


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("touch EVIL_MARKER",))


def test_metadata_pickles_cannot_run_code(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps([_Evil()]))
    with pytest.raises(ds.DatasetError, match="refusing to load"):
        ds.read_3dmatch_metadata(tmp_path / "evil.pkl")
    assert not (tmp_path / "EVIL_MARKER").exists()
    torch.save({"x": _Evil()}, tmp_path / "evil.pth")
    with pytest.raises(ds.DatasetError, match="weights_only"):
        ds.read_fragment(tmp_path / "evil.pth")
    assert not (tmp_path / "EVIL_MARKER").exists()
    (tmp_path / "list.pkl").write_bytes(pickle.dumps({"src": []}))
    with pytest.raises(ds.DatasetError, match="Predator"):
        ds.read_3dmatch_metadata(tmp_path / "list.pkl")


@pytest.mark.numerics
def test_simulated_pairs_are_deterministic_and_cached():
    a = ds.SimulatedPairs("lidar", 3, seed=5, azimuth_steps=256)
    b = ds.SimulatedPairs("lidar", 3, seed=5, azimuth_steps=256)
    assert len(a) == 3 and a[1] is a[1]
    assert np.array_equal(a[1].source, b[1].source) and not np.array_equal(a[0].source, a[1].source)
    with pytest.raises(IndexError):
        a[3]
    with pytest.raises(ds.DatasetError):
        ds.SimulatedPairs("radar", 3, 0)


@pytest.mark.numerics
def test_augmentation_keeps_ground_truth_exact():
    rng = np.random.default_rng(0)
    src = rng.uniform(-20, 20, (5000, 3))
    T = _pose(0.7, [3.0, -1.0, 0.2])
    sample = PairSample(
        "t", "0", "KITTI", "lidar", src.astype(np.float32), apply_transform(src, T).astype(np.float32), T
    )
    aug = ds.Augmentation(max_points=0, noise=0.0, dropout=(0.0, 0.0), crop_prob=0.0)
    for seed in range(5):
        out = ds.augment_pair(sample, np.random.default_rng(seed), aug)
        # the float32 sample's roundings, scaled; float64 scaling, rotation, shift, T inv(A), T p
        cond = np.linalg.cond(T) * np.linalg.cond(out.T_target_source)  # >= cond of the augmentation A
        atol = _gt_atol(sample.source, sample.target, cond, max(aug.scale), aug.shift, depth=6)
        assert np.allclose(apply_transform(out.source, out.T_target_source), out.target, rtol=0, atol=atol)
        assert np.abs(out.T_target_source - T).max() > PHYSICAL_TOLERANCE  # a new source frame
    full = ds.augment_pair(sample, np.random.default_rng(1), ds.Augmentation(max_points=3000))
    assert len(full.source) <= 3000 and len(full.target) <= 3000
    # with noise and dropout the clouds still agree to within the noise after the GT transform
    from scipy.spatial import cKDTree

    d, _ = cKDTree(full.target).query(apply_transform(full.source, full.T_target_source))
    assert np.median(d) < 1.0
