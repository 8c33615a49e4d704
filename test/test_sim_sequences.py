"""Scan sequences with ground truth of dipr_ros.sim.sequences (and the routes they travel)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dipr_ros.sim import SCENE_NAMES, Sensor, sensor_sequence, sensor_sequences, vlp16
from dipr_ros.sim.routes import Route
from dipr_ros.sim.sequences import SPEED_MPS

from numerics import PHYSICAL_TOLERANCE

SMALL = Sensor("vlp16_small", vlp16(180))  # 2 deg columns keep the casts cheap


def _same(a, b):
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.stamps, b.stamps)
    for fa, fb in zip(a.scans, b.scans):
        for key in ("points", "intensity", "ring", "time"):
            np.testing.assert_array_equal(fa[key], fb[key])


@pytest.mark.parametrize("scene", SCENE_NAMES)
def test_sequences_are_deterministic_for_a_seed(scene):
    a = sensor_sequence(SMALL, scene, 10.0, num_scans=3, seed=4)
    _same(a, sensor_sequence(SMALL, scene, 10.0, num_scans=3, seed=4))
    c = sensor_sequence(SMALL, scene, 10.0, num_scans=3, seed=5)
    assert not np.array_equal(a.scans[0]["points"], c.scans[0]["points"][: len(a.scans[0]["points"])])
    # a shorter sequence is the longer one's start
    b = sensor_sequence(SMALL, scene, 10.0, num_scans=2, seed=4)
    np.testing.assert_array_equal(b.poses, a.poses[:2])
    for fa, fb in zip(a.scans, b.scans):
        np.testing.assert_array_equal(fa["points"], fb["points"])


@pytest.mark.parametrize("scene, rate", [("street", 10.0), ("campus", 20.0), ("indoor", 5.0)])
def test_poses_follow_the_route_at_the_scene_speed(scene, rate):
    seq = sensor_sequence(SMALL, scene, rate, num_scans=4, seed=1)
    assert seq.speed_mps == SPEED_MPS[scene] and seq.rate_hz == rate
    np.testing.assert_array_equal(seq.stamps, np.arange(4) / rate)
    step = np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1)
    # arc length along a gentle curve on gentle terrain: the chord within 1 %
    np.testing.assert_allclose(step, SPEED_MPS[scene] / rate, rtol=0.01)
    for frame in seq.scans:
        assert frame["points"].dtype == np.float32 and len(frame["points"]) > 500
        assert frame["time"].min() >= 0.0 and frame["time"].max() < 1.0 / rate
        assert frame["ring"].max() < 16


def test_ground_truth_aligns_consecutive_frames():
    seq = sensor_sequence(SMALL, "indoor", 10.0, num_scans=2, seed=2, deskewed=True)
    T = seq.T_target_source(1, 0)
    src, tgt = seq.scans[0]["points"].astype(np.float64), seq.scans[1]["points"].astype(np.float64)
    d_gt = cKDTree(tgt).query(src @ T[:3, :3].T + T[:3, 3])[0]
    d_id = cKDTree(tgt).query(src)[0]
    assert np.median(d_gt) < 0.1 and np.median(d_gt) < np.median(d_id)
    assert seq.meta["deskewed"]


def test_street_frames_are_skewed_by_default():
    moving = sensor_sequence(SMALL, "street", 10.0, num_scans=1, seed=3)
    still = sensor_sequence(SMALL, "street", 10.0, num_scans=1, seed=3, deskewed=True)
    np.testing.assert_array_equal(moving.poses, still.poses)
    assert not np.array_equal(moving.scans[0]["points"], still.scans[0]["points"])


def test_keyframe_sequence_has_3_to_5k_points():
    seq = sensor_sequence("vlp16_keyframe", "indoor", 10.0, num_scans=2, seed=0)
    for frame in seq.scans:
        assert 3000 <= len(frame["points"]) <= 5000
        assert frame["time"] is None and frame["ring"] is None and frame["voxel"] > 0
    assert seq.meta["keyframe"]["scans"] == 2


def test_rosette_sequence():
    seq = sensor_sequence("livox_avia", "indoor", 20.0, num_scans=2, seed=0)
    assert all(len(f["points"]) > 0.85 * 12_000 for f in seq.scans)
    assert not np.array_equal(seq.scans[0]["points"][:100], seq.scans[1]["points"][:100])


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown scene 'forest'"):
        sensor_sequence(SMALL, "forest", num_scans=1)
    with pytest.raises(ValueError, match="unknown sensor"):
        sensor_sequence("velodyne", "street", num_scans=1)
    with pytest.raises(ValueError, match="exactly one of num_scans and seconds"):
        sensor_sequence(SMALL, "street", num_scans=2, seconds=1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        sensor_sequence(SMALL, "street", 0.0, num_scans=1)
    with pytest.raises(ValueError, match="unknown scene"):
        next(sensor_sequences([SMALL], ["street", "moon"]))


def test_seconds_and_the_grid():
    seq = sensor_sequence(SMALL, "indoor", 20.0, seconds=0.15, seed=0)
    assert len(seq) == 3
    names = [s.name for s in sensor_sequences([SMALL], ["indoor"], [5.0, 20.0], num_scans=1)]
    assert names == ["vlp16_small/indoor/5hz", "vlp16_small/indoor/20hz"]


def test_route_interpolation():
    x = np.linspace(0.0, 10.0, 201)
    r = Route.from_points(np.column_stack([x, 0.5 * x]))
    tol = PHYSICAL_TOLERANCE
    assert r.length == pytest.approx(10.0 * np.hypot(1.0, 0.5), abs=tol)
    px, py, yaw = r.at(r.length / 2)
    assert px == pytest.approx(5.0, abs=tol) and py == pytest.approx(2.5, abs=tol)
    assert yaw == pytest.approx(np.arctan(0.5), abs=tol)
    with pytest.raises(ValueError, match="outside the route"):
        r.at(r.length + 1.0)


def test_pair_samples():
    seq = sensor_sequence(SMALL, "indoor", 10.0, num_scans=3, seed=0)
    pairs = seq.pair_samples(step=2)
    assert [p.id for p in pairs] == ["vlp16_small/indoor/10hz:0-2"]
    np.testing.assert_array_equal(pairs[0].T_target_source, seq.T_target_source(0, 2))
    assert pairs[0].source is seq.scans[2]["points"] and pairs[0].target is seq.scans[0]["points"]
    assert len(seq.pair_samples()) == 2
    with pytest.raises(ValueError, match="step"):
        seq.pair_samples(0)
