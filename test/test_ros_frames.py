"""dipr_ros.ros.frames: REP 105 odom -> base from sensor odometry and a base -> sensor extrinsic."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dipr_ros.app.frontend import twist_between
from dipr_ros.app.settings import extrinsic_problem
from dipr_ros.core.covariance import change_frame
from dipr_ros.ros import frames


def _transform(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


# a LiDAR 1.2 m ahead of and 1.8 m above base_link, pitched down 5 deg and yawed 90 deg
E = _transform(Rotation.from_euler("xyz", [0.0, 0.087, np.pi / 2]).as_rotvec(), [1.2, 0.0, 1.8])


def _world_T_base(t: float) -> np.ndarray:
    """A robot driving a left curve at 2 m/s, 0.3 rad/s, on a slight slope."""
    return _transform(
        [0.0, 0.02 * t, 0.3 * t], [2.0 * np.sin(0.3 * t) / 0.3, 2.0 * (1 - np.cos(0.3 * t)) / 0.3, 0.1 * t]
    )


def test_base_pose_from_sensor_odometry():
    w_b0, w_s0 = _world_T_base(0.0), _world_T_base(0.0) @ E
    for t in (0.0, 0.5, 3.0, 7.5):
        odom_T_sensor = np.linalg.inv(w_s0) @ _world_T_base(t) @ E  # what the odometry yields
        expected = np.linalg.inv(w_b0) @ _world_T_base(t)  # odom = the base at the first scan
        np.testing.assert_allclose(frames.base_pose(odom_T_sensor, E), expected, atol=1e-12)
    np.testing.assert_allclose(frames.base_pose(odom_T_sensor, np.eye(4)), odom_T_sensor)


def test_base_twist_matches_finite_differences_of_base_poses():
    dt, t = 1e-4, 2.0
    w_s0 = _world_T_base(0.0) @ E
    sensor = [np.linalg.inv(w_s0) @ _world_T_base(x) @ E for x in (t, t + dt)]
    base = [frames.base_pose(S, E) for S in sensor]
    lin, ang = frames.base_twist(twist_between(sensor[0], sensor[1], dt), E)
    lin_ref, ang_ref = twist_between(base[0], base[1], dt)
    np.testing.assert_allclose(lin, lin_ref, atol=1e-3)
    np.testing.assert_allclose(ang, ang_ref, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(lin), np.hypot(2.0, 0.1), atol=1e-3)  # base speed
    assert frames.base_twist(None, E) is None


def test_base_covariance_is_the_adjoint_change():
    c = np.diag([1e-2, 2e-2, 3e-2, 1e-3, 2e-3, 3e-3])
    np.testing.assert_allclose(frames.base_covariance(c, E), change_frame(c, E))
    assert frames.base_covariance(None, E) is None
    np.testing.assert_allclose(frames.base_covariance(c, np.eye(4)), c)


def test_extrinsic_parameter_forms_agree():
    rpy = [0.1, -0.2, 0.3]
    q = Rotation.from_euler("xyz", rpy).as_quat()  # x, y, z, w
    a = frames.extrinsic_matrix([1.0, 2.0, 3.0] + rpy)
    b = frames.extrinsic_matrix([1.0, 2.0, 3.0] + list(2.0 * q))  # normalised
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(a[:3, 3], [1, 2, 3])
    # fixed axes (tf2's setRPY): R = Rz(yaw) Ry(pitch) Rx(roll)
    Rz, Ry, Rx = (Rotation.from_rotvec(np.eye(3)[i] * rpy[i]).as_matrix() for i in (2, 1, 0))
    np.testing.assert_allclose(a[:3, :3], Rz @ Ry @ Rx, atol=1e-12)


@pytest.mark.parametrize(
    "values,words",
    [
        ([], ""),
        ([0.0] * 6, ""),
        (
            [0.0] * 7 + [1.0],
            "8 values given, expected 6 values (x, y, z, roll, pitch, yaw (m, rad)) "
            "or 7 values (x, y, z, qx, qy, qz, qw)",
        ),
        ([0.0, 0.0, 1.0, 0.0, 0.0, float("nan")], "non-finite"),
        ([0.0] * 7, "quaternion [0.0, 0.0, 0.0, 0.0] has zero length"),
    ],
)
def test_extrinsic_problems(values, words):
    reason = extrinsic_problem(values)
    assert (reason == "") == (words == "")
    assert words in reason
