"""Keyframe clouds of dipr_ros.sim.keyframes: voxel bisection to 3-5k points, integration."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dipr_ros.sim import KeyframeSpec, keyframe_cloud, voxel_to_count


def _cloud(n=60_000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-30.0, -30.0, -2.0], [30.0, 30.0, 6.0], size=(n, 3)).astype(np.float32)


@pytest.mark.parametrize("target", [(3000, 5000), (4000, 4500), (500, 800)])
def test_voxel_to_count_hits_the_band(target):
    pts, voxel = voxel_to_count(_cloud(), target)
    assert target[0] <= len(pts) <= target[1]
    assert pts.dtype == np.float32 and pts.shape[1] == 3 and voxel > 0


def test_a_small_cloud_comes_back_as_it_is():
    small = _cloud(2000)
    pts, voxel = voxel_to_count(small, (3000, 5000))
    np.testing.assert_array_equal(pts, small)
    assert voxel == 0.0


def test_bad_targets():
    with pytest.raises(ValueError, match="target"):
        voxel_to_count(_cloud(100), (500, 100))
    with pytest.raises(ValueError, match="keyframe"):
        KeyframeSpec(scans=0)


def test_keyframe_integrates_in_the_last_frame():
    world = _cloud(40_000, seed=1).astype(np.float64)
    T0, T1 = np.eye(4), np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    T1[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T1[:3, 3] = (2.0, -1.0, 0.1)
    west = world[:, 0] < 0.0  # the west half seen from T0, the east half from T1 (each in its own frame)
    in0 = world[west]
    in1 = (world[~west] - T1[:3, 3]) @ T1[:3, :3]
    pts, voxel = keyframe_cloud([in0, in1], [T0, T1])
    assert 3000 <= len(pts) <= 5000
    # the keyframe lies on the world points expressed in frame 1: centroids within a voxel
    world_in1 = (world - T1[:3, 3]) @ T1[:3, :3]
    d, _ = cKDTree(world_in1).query(pts.astype(np.float64))
    assert d.max() <= np.sqrt(3.0) * voxel
    # and covers both halves
    from0 = cKDTree((world[west] - T1[:3, 3]) @ T1[:3, :3]).query(pts)[0] <= np.sqrt(3.0) * voxel
    assert 0.3 < from0.mean() < 0.7
    with pytest.raises(ValueError, match="clouds"):
        keyframe_cloud([in0], [T0, T1])
