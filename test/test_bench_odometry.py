"""benchmarks/odometry.py: where the dropped runs go and the drift segments of a drive."""

from __future__ import annotations

from odometry import drift_lengths, gap_plan


def test_gap_plan():
    assert gap_plan(12, [3]) == [[6, 7, 8]]
    assert gap_plan(320, [3, 4, 5]) == [[80, 81, 82], [160, 161, 162, 163], [240, 241, 242, 243, 244]]
    assert gap_plan(4, [10]) == [[2]]  # never the first or the last scan


def test_drift_lengths():
    lengths, note = drift_lengths(319.0)
    assert lengths == [100.0, 200.0, 300.0] and "KITTI" in note
    lengths, note = drift_lengths(11.0)
    assert lengths == [2.8, 5.5] and "short" in note
