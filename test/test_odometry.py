"""ScanOdometry on a simulated drive: accumulated poses, keyframe policies, failures, reset."""

import numpy as np
import pytest

from dipr_ros.core.errors import ConfigError, InputError
from dipr_ros.core.geometry import inverse_transform, relative_rotation_error
from dipr_ros.core.odometry import ScanOdometry
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.sim import lidar_drive


@pytest.fixture(scope="module")
def drive():
    return lidar_drive(seed=3, num_scans=5, speed_mps=10.0, rate_hz=4.0)  # 2.5 m steps


@pytest.fixture(scope="module")
def pipe():
    return DiprPipeline("kitti")


def _gt(drive, k):
    return inverse_transform(drive["poses"][0]) @ drive["poses"][k]


@pytest.mark.parametrize("policy, expected_keyframes", [("always", 5), ("distance", 5), ("angle", 1)])
def test_trajectory_and_keyframes(drive, pipe, policy, expected_keyframes):
    odo = ScanOdometry(pipe, keyframe_policy=policy, keyframe_distance=2.0, keyframe_angle_deg=30.0)
    ups = [odo.step(s) for s in drive["scans"]]
    assert ups[0].keyframe and ups[0].result is None and np.allclose(ups[0].pose, np.eye(4))
    assert all(u.registered for u in ups)
    assert sum(u.keyframe for u in ups) == expected_keyframes
    err = [np.linalg.norm(u.pose[:3, 3] - _gt(drive, k)[:3, 3]) for k, u in enumerate(ups)]
    assert max(err) < 0.5, err
    assert relative_rotation_error(ups[-1].pose, _gt(drive, 4)) < 1.0
    # with the 'angle' policy every scan is registered against scan 0 (straight drive)
    if policy == "angle":
        np.testing.assert_allclose(ups[2].relative, ups[2].pose)


def test_bad_scan_keeps_state_and_reset(drive, pipe):
    odo = ScanOdometry(pipe, keyframe_policy="always")
    with pytest.raises(InputError):
        odo.step(np.zeros((0, 3)))
    assert odo.count == 0  # a bad first scan is not a keyframe
    odo.step(drive["scans"][0])
    odo.step(drive["scans"][1])
    pose = odo.pose.copy()
    with pytest.raises(InputError):
        odo.step(np.full((100, 3), np.nan))
    np.testing.assert_array_equal(odo.pose, pose)
    plane = np.c_[np.random.default_rng(0).uniform(-30, 30, (20000, 2)), np.zeros(20000)]
    up = odo.step(plane)  # degenerate: registered=False, pose held, keyframe kept
    assert not up.registered and not up.keyframe and np.allclose(up.pose, pose)
    odo.reset()
    assert odo.count == 0 and np.allclose(odo.step(drive["scans"][2]).pose, np.eye(4))


def test_invalid_policy(pipe):
    with pytest.raises(ConfigError, match="keyframe_policy"):
        ScanOdometry(pipe, keyframe_policy="sometimes")
