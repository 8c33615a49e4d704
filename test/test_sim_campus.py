"""The open campus scene of dipr_ros.sim.campus."""

import numpy as np
import pytest

from dipr_ros.sim import make_campus_scene, raycast, sensor_pose


@pytest.fixture(scope="module")
def campus():
    return make_campus_scene(0)


def test_campus_is_deterministic():
    a, b, c = make_campus_scene(5), make_campus_scene(5), make_campus_scene(6)
    for fam in ("boxes", "cylinders", "ellipsoids"):
        for key, value in getattr(a, fam).__dict__.items():
            np.testing.assert_array_equal(value, getattr(b, fam).__dict__[key])
    np.testing.assert_array_equal(a.meta["route"], b.meta["route"])
    assert not np.array_equal(a.meta["route"], c.meta["route"])


def test_campus_is_open_and_sparse(campus):
    route = campus.meta["route"]
    assert route[0, 0] == 0.0 and route[-1, 0] == pytest.approx(300.0, abs=0.05)
    # nothing on the path: every primitive's footprint at least a metre from it
    for x, y in route[::100]:
        assert campus.clearance(x, y) >= 1.0
    # large buildings, set back: none nearer than 15 m to the path
    b = campus.boxes
    big = np.nonzero(b.half[:, 0] >= 8.0)[0]
    assert len(big) >= 4
    d = np.min(
        np.hypot(
            route[None, ::20, 0] - b.center[big, None, 0], route[None, ::20, 1] - b.center[big, None, 1]
        ),
        1,
    )
    assert np.all(d >= 15.0)
    assert len(campus.cylinders) > 100 and len(campus.ellipsoids) > 100  # trees and posts


def test_campus_rays_hit_ground_and_far_structure(campus):
    x, y = campus.meta["route"][2000]
    pose = sensor_pose(campus, x, y, 0.0, campus.meta["sensor_height"])
    rng = np.random.default_rng(0)
    az = rng.uniform(-np.pi, np.pi, 4000)
    el = rng.uniform(np.radians(-15.0), np.radians(10.0), 4000)
    dirs = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    hits = raycast(campus, pose[:3, 3], dirs, t_max=120.0)
    down, up = el < np.radians(-5.0), el > np.radians(2.0)
    assert np.isfinite(hits.t[down]).mean() > 0.95  # the ground
    assert 0.05 < np.isfinite(hits.t[up]).mean() < 0.8  # open sky between sparse structures
    assert np.median(hits.t[up & np.isfinite(hits.t)]) > 10.0  # large distances
