"""REP 105 frames for consecutive mode (ROS-free): the odometry registers sensor scans, so it
yields odom_T_sensor with the sensor frame of the first scan as the origin; a robot publishes
odom -> base_frame instead. With the extrinsic E = base_T_sensor (static, from TF or a parameter)
the base pose is odom_T_base = E odom_T_sensor E^-1 (the odom frame is the base frame at the
first scan), and twists and covariances change frame by the adjoint of E.
"""

from __future__ import annotations

import numpy as np

from ..core.covariance import adjoint, change_frame
from ..core.geometry import inverse_transform


def extrinsic_matrix(values) -> np.ndarray:
    """base_T_sensor of a base_to_sensor parameter (checked by settings.extrinsic_problem):
    x y z roll pitch yaw (fixed axes, as tf2's setRPY) or x y z qx qy qz qw."""
    from scipy.spatial.transform import Rotation

    v = np.asarray(list(values), dtype=np.float64)
    T = np.eye(4)
    T[:3, 3] = v[:3]
    rot = Rotation.from_euler("xyz", v[3:]) if len(v) == 6 else Rotation.from_quat(v[3:])
    T[:3, :3] = rot.as_matrix()
    return T


def base_pose(odom_T_sensor: np.ndarray, E: np.ndarray) -> np.ndarray:
    """odom_T_base of a sensor pose, for base_T_sensor = E."""
    return E @ odom_T_sensor @ inverse_transform(E)


def base_twist(twist: tuple | None, E: np.ndarray) -> tuple | None:
    """(linear, angular) velocity of the base in its own frame from the sensor's in its frame."""
    if twist is None:
        return None
    v = adjoint(E) @ np.concatenate([np.asarray(twist[0], float), np.asarray(twist[1], float)])
    return v[:3], v[3:]


def base_covariance(cov: np.ndarray | None, E: np.ndarray) -> np.ndarray | None:
    """A sensor pose's (left) or twist covariance as the base's."""
    return None if cov is None else change_frame(cov, E)
