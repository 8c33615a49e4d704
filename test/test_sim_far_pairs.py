"""Far pairs of dipr_ros.sim.far_pairs: pairs by separation, revisits the other way, negatives."""

import numpy as np
import pytest

from dipr_ros.core.geometry import relative_rotation_error
from dipr_ros.sim import Sensor, negative_pairs, opposite_pairs, sensor_sequence, separation_pairs, vlp16
from dipr_ros.sim.far_pairs import bucket_of, reversed_pose, reversed_scan, separation

from numerics import PHYSICAL_TOLERANCE

SMALL = Sensor("vlp16_small", vlp16(180))  # 2 deg columns keep the casts cheap


@pytest.fixture(scope="module", name="drive")
def far_drive():
    """A 2 Hz street drive: frames 5 m apart over 20 m, cast from still poses."""
    return sensor_sequence(SMALL, "street", 2.0, num_scans=5, seed=3, deskewed=True)


def test_bucket_of():
    assert bucket_of(10.4, (5.0, 10.0), 1.0) == 10.0
    assert bucket_of(7.5, (5.0, 10.0), 1.0) is None
    assert bucket_of(5.0, (5.0, 10.0), 0.0) == 5.0


def test_separation_pairs_are_the_frames_that_far_apart(drive):
    buckets = separation_pairs(drive, separations=(5.0, 10.0, 20.0), tolerance=0.5)
    assert sorted(buckets) == [5.0, 10.0, 20.0]
    assert [len(buckets[b]) for b in (5.0, 10.0, 20.0)] == [4, 3, 1]
    for b, pairs in buckets.items():
        for p in pairs:
            i, j = (int(x) for x in p.id.rsplit(":", 1)[1].split("-"))
            assert i < j and abs(separation(drive, i, j) - b) <= 0.5
            np.testing.assert_array_equal(p.source, drive.points[j])
            np.testing.assert_array_equal(p.target, drive.points[i])
            expected = np.linalg.inv(drive.poses[i]) @ drive.poses[j]
            np.testing.assert_allclose(p.T_target_source, expected, rtol=0, atol=PHYSICAL_TOLERANCE)


def test_per_bucket_keeps_pairs_spread_over_the_drive(drive):
    all_5 = separation_pairs(drive, separations=(5.0,), tolerance=0.5)[5.0]
    two = separation_pairs(drive, separations=(5.0,), tolerance=0.5, per_bucket=2)[5.0]
    assert [p.id for p in two] == [all_5[0].id, all_5[-1].id]
    with pytest.raises(ValueError, match="per_bucket"):
        separation_pairs(drive, per_bucket=0)
    with pytest.raises(ValueError, match="tolerance"):
        separation_pairs(drive, tolerance=-1.0)


def test_a_reversed_scan_looks_the_other_way(drive):
    pose = reversed_pose(drive.poses[2])
    np.testing.assert_allclose(pose[:3, 3], drive.poses[2][:3, 3], rtol=0, atol=PHYSICAL_TOLERANCE)
    assert abs(relative_rotation_error(pose, drive.poses[2]) - 180.0) < PHYSICAL_TOLERANCE
    points, same = reversed_scan(drive, 2, seed=1)
    np.testing.assert_array_equal(same, pose)
    again, _ = reversed_scan(drive, 2, seed=1)
    np.testing.assert_array_equal(points, again)  # deterministic for the seed
    # the same surfaces from the same spot: put into the forward frame, the reversed scan lies
    # on the forward scan's points
    from scipy.spatial import cKDTree

    T = np.linalg.inv(drive.poses[2]) @ pose
    moved = points @ T[:3, :3].T + T[:3, 3]
    dist, _ = cKDTree(drive.points[2]).query(moved)
    assert np.median(dist) < 0.5


def test_opposite_pairs_register_the_reversed_scan_onto_the_target(drive):
    pairs = opposite_pairs(drive, separations=(10.0,), tolerance=0.5, seed=1)[10.0]
    assert len(pairs) == 3 and all(p.id.endswith("r") for p in pairs)
    p = pairs[0]
    i, j = (int(x) for x in p.id[:-1].rsplit(":", 1)[1].split("-"))
    points, pose = reversed_scan(drive, j, seed=1)
    np.testing.assert_array_equal(p.source, points)
    expected = np.linalg.inv(drive.poses[i]) @ pose
    np.testing.assert_allclose(p.T_target_source, expected, rtol=0, atol=PHYSICAL_TOLERANCE)
    # a half turn between the two sensors (the drive's heading barely changes over 10 m)
    assert relative_rotation_error(p.T_target_source, np.eye(4)) > 170.0


def test_a_recording_has_no_reversed_scans(drive):
    import dataclasses

    recording = dataclasses.replace(drive, sensor=None, scene=None)
    with pytest.raises(ValueError, match="recording"):
        reversed_scan(recording, 0)
    assert separation_pairs(recording, separations=(5.0,), tolerance=0.5)[5.0]  # pairs still work


def test_negative_pairs_have_no_transform(drive):
    other = sensor_sequence(SMALL, "street", 2.0, num_scans=3, seed=4, deskewed=True)
    neg = negative_pairs(drive, other, 3)
    assert len(neg) == 3 and all(p.T_target_source is None for p in neg)
    np.testing.assert_array_equal(neg[0].target, drive.points[0])
    np.testing.assert_array_equal(neg[0].source, other.points[-1])
    with pytest.raises(ValueError, match="count"):
        negative_pairs(drive, other, 0)
