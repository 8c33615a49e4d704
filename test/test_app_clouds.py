"""dipr_ros.app.clouds: the registered scan and the local map of a consecutive run, throttled by
stamps, in the published odom frame (the extrinsic applied), and the kept map that `~/save_map`
writes (a path that cannot be used is an answer, never an exception)."""

from __future__ import annotations

import numpy as np
import pytest

from dipr_ros.app.clouds import RunClouds, Throttle
from dipr_ros.app.frontend import Outcome
from dipr_ros.app.jobs import Job
from dipr_ros.core.diagnostics import OK, Diagnosis
from dipr_ros.core.geometry import apply_transform, rotation_about_z

# points 10 m apart: each in a voxel of its own whatever the pose
SCAN = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]])
LOCAL = np.array([[1.0, 2.0, 3.0], [20.0, 0.0, 0.0]])


def _pose(x: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_about_z(yaw)
    T[0, 3] = x
    return T


def _outcome(stamp_s: float, index: int, T=None, points=SCAN, local=LOCAL) -> Outcome:
    ns = round(stamp_s * 1e9)
    job = Job("scan", None, ns / 1e9, f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}", "velodyne")
    out = Outcome(job, Diagnosis(OK, "", {"scan_index": str(index)}), T, "odom", "velodyne")
    out.points, out.local_map = points, local
    return out


def _clouds(**kw) -> RunClouds:
    args = dict(publish=True, scan_period=0.0, map_period=1.0, keep_map=True, map_voxel=0.5)
    return RunClouds(**{**args, "map_max_points": 1000, **kw})


def _sorted(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort(points.T[::-1])]


def test_throttle_by_stamps():
    t = Throttle(1.0)
    due = [t.due(round(s * 1e9)) for s in (0.0, 0.5, 0.999, 1.0, 1.5, 2.2, 0.1)]
    assert due == [True, False, False, True, False, True, True]  # back in time: due again
    every = Throttle(0.0)
    assert all(every.due(ns) for ns in (5, 5, 6))


def test_scan_every_time_and_map_throttled():
    c = _clouds(scan_period=0.0, map_period=1.0)
    got = [c.update(_outcome(s, i, _pose(s))) for i, s in enumerate((0.0, 0.5, 1.0, 1.4))]
    assert all(g.scan is SCAN for g in got)  # the scan as registered, in its sensor frame
    assert [g.local_map is not None for g in got] == [True, False, True, False]
    scans = _clouds(scan_period=1.0)
    assert [scans.update(_outcome(s, i, _pose(s))).scan is not None for i, s in enumerate((0, 0.5, 1))] == [
        True,
        False,
        True,
    ]


def test_extrinsic_puts_the_map_and_the_kept_map_in_the_published_odom_frame():
    """With E = base_T_sensor the published odom frame is the base at the first scan: a point p of
    the odometry's frame is E p there; the kept map holds each scan at E odom_T_sensor."""
    E = _pose(1.5, 0.3)
    E[2, 3] = 1.8
    T = _pose(4.0, 0.2)
    c = _clouds()
    got = c.update(_outcome(0.0, 0, T), E)
    # the same operations on the same numbers (one point per voxel: its barycentre is itself)
    np.testing.assert_array_equal(got.local_map, apply_transform(LOCAL, E))
    np.testing.assert_array_equal(_sorted(c.map.points()), _sorted(apply_transform(SCAN, E @ T)))


def test_kept_map_accumulates_and_a_new_trajectory_starts_a_new_one():
    c = _clouds(publish=False)
    assert c.update(_outcome(0.0, 0, _pose(0.0))).scan is None  # not published, but kept
    c.update(_outcome(1.0, 1, _pose(3.0)))
    c.update(_outcome(1.5, 2, None))  # no pose: not in the map
    assert c.map.scans == 2 and len(c.map) == 2 * len(SCAN)
    c.update(_outcome(9.0, 0, _pose(0.0)))  # scan 0 again: ~/reset or time went back
    assert c.map.scans == 1 and len(c.map) == len(SCAN)
    c.configure(True, 0.0, 1.0, keep_map=False)
    assert c.map is None
    ok, message = c.save_map("unused.ply")
    assert not ok and message.startswith("keep_map is false")


def test_empty_local_map_is_not_published():
    c = _clouds(map_period=0.0)
    got = c.update(_outcome(0.0, 0, _pose(0.0), local=np.zeros((0, 3))))
    assert got.scan is SCAN and got.local_map is None


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_save_map_writes_a_readable_file(tmp_path, suffix):
    from dipr_ros.io.readers.clouds import load_cloud

    c = _clouds()
    ok, message = c.save_map(tmp_path / f"m{suffix}")
    assert not ok and message == "no registered scan yet: the map is empty"
    for i, x in enumerate((0.0, 2.0)):
        c.update(_outcome(float(i), i, _pose(x)))
    path = tmp_path / f"m{suffix}"
    ok, message = c.save_map(str(path))
    assert ok and message == f"8 points of 2 scans (voxel 0.5 m) written to {path}"
    points, _ = load_cloud(path)
    np.testing.assert_array_equal(_sorted(points), _sorted(c.map.points().astype(np.float32)))


def test_save_map_to_a_bad_path_says_why(tmp_path):
    c = _clouds()
    c.update(_outcome(0.0, 0, _pose(0.0)))
    ok, message = c.save_map(str(tmp_path / "missing" / "m.ply"))
    assert not ok and message.startswith(f"map not saved: {tmp_path}/missing/m.ply: cannot write")
    assert "No such file or directory" in message
    ok, message = c.save_map(str(tmp_path / "m.txt"))
    assert not ok and message == f"map not saved: {tmp_path}/m.txt: map format '.txt'; expected .ply or .pcd"
    (tmp_path / "dir.ply").mkdir()
    ok, message = c.save_map(str(tmp_path / "dir.ply"))
    assert not ok and "map not saved" in message
