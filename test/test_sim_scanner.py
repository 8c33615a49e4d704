"""The Scanner interface and the ray-cast frame of dipr_ros.sim.scanner: one pose or a motion."""

import numpy as np
import pytest

from dipr_ros.core.deskew import deskew
from dipr_ros.sim import Ground, LidarModel, Scanner, Scene, livox_avia, make_street_scene, sensor_pose, vlp16
from dipr_ros.sim.scanner import CHUNK_S, scan

from numerics import PHYSICAL_TOLERANCE, elementwise_rtol


def test_both_sensor_kinds_are_scanners():
    assert isinstance(vlp16(), Scanner) and isinstance(livox_avia(), Scanner)
    with pytest.raises(TypeError, match="expected a Scanner"):
        scan(Scene.from_primitives(Ground.flat()), np.eye(4), "vlp16")


def test_a_pose_must_be_4x4():
    with pytest.raises(ValueError, match="4x4"):
        scan(Scene.from_primitives(Ground.flat()), np.eye(3), vlp16(32))


def test_a_still_motion_is_the_single_pose_scan():
    street = make_street_scene(0)
    pose = sensor_pose(street, 90.0, 0.5, 0.1)
    model = vlp16(256)
    still = scan(street, pose, model, np.random.default_rng(3))
    # cast per 5 ms chunk from the same pose: the ray caster's result does not depend on how the
    # rays are grouped (its culling only drops candidates), the noise draws are the same
    moving = scan(street, lambda t: pose, model, np.random.default_rng(3))
    for key in still:
        np.testing.assert_array_equal(still[key], moving[key])


def test_a_moving_sensor_sees_the_skew():
    # one horizontal beam, no noise, no dropout, driving at 10 m/s towards a wall 20 m ahead
    model = LidarModel("one", (0.0,), 720, min_range=0.1, max_range=100.0, range_noise=0.0, dropout=0.0)
    wall = (20.0, 0.0, 1.0, 0.1, 30.0, 3.0, 0.0, 0.5)  # face at x = 19.9
    scene = Scene.from_primitives(None, boxes=[wall])
    speed = 10.0

    def pose_at(t):
        T = np.eye(4)
        T[0, 3] = speed * t
        return T

    out = scan(scene, pose_at, model, np.random.default_rng(0))
    front = np.abs(np.degrees(np.arctan2(out["points"][:, 1], out["points"][:, 0]))) < 45.0
    x, t = out["points"][front, 0].astype(np.float64), out["time"][front].astype(np.float64)
    assert len(x) > 100
    # each ray leaves from the pose at its chunk's middle: within half a chunk of its own time
    err = np.abs(x - (19.9 - speed * t))
    slack = speed * 0.5 * CHUNK_S + elementwise_rtol(np.float32, 4) * 20.0
    assert err.max() <= slack
    assert x.max() - x.min() > 0.2  # 45 deg each side: 0.025 s of the sweep, 0.25 m of travel
    # from the stamp's pose alone the wall is at one distance
    flat = scan(scene, pose_at(0.0), model, np.random.default_rng(0))
    front0 = np.abs(np.degrees(np.arctan2(flat["points"][:, 1], flat["points"][:, 0]))) < 45.0
    assert np.ptp(flat["points"][front0, 0]) <= PHYSICAL_TOLERANCE


def test_chunk_must_be_positive():
    with pytest.raises(ValueError, match="chunk_s"):
        scan(Scene.from_primitives(Ground.flat()), lambda t: np.eye(4), vlp16(16), chunk_s=0.0)


def test_core_deskew_undoes_the_skew():
    # the conventions match dipr_ros.core.deskew: times after the stamp, the pose at the stamp
    model = LidarModel("one", (0.0,), 720, min_range=0.1, max_range=100.0, range_noise=0.0, dropout=0.0)
    scene = Scene.from_primitives(None, boxes=[(20.0, 0.0, 1.0, 0.1, 30.0, 3.0, 0.0, 0.5)])
    speed = 10.0

    def pose_at(t):
        T = np.eye(4)
        T[0, 3] = speed * t
        return T

    out = scan(scene, pose_at, model, np.random.default_rng(0))
    fixed = deskew(out["points"], out["time"], np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0]))
    front = np.abs(np.degrees(np.arctan2(fixed[:, 1], fixed[:, 0]))) < 45.0
    slack = speed * 0.5 * CHUNK_S + elementwise_rtol(np.float32, 4) * 20.0
    assert np.abs(fixed[front, 0] - 19.9).max() <= slack  # the wall from the stamp's pose
