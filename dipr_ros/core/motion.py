"""Constant-velocity motion model: the next pose predicted from the last two (SE(3) exp / log)."""

from __future__ import annotations

import numpy as np

from .geometry import inverse_transform


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 transform of the twist xi = (rho (3,), phi (3,)) (translation part first)."""
    rho, phi = np.asarray(xi[:3], dtype=np.float64), np.asarray(xi[3:], dtype=np.float64)
    theta = float(np.linalg.norm(phi))
    K = _hat(phi)
    if theta < 1e-9:
        R, V = np.eye(3) + K, np.eye(3) + 0.5 * K
    else:
        a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta**2
        R = np.eye(3) + a * K + b * K @ K
        V = np.eye(3) + b * K + (1.0 - a) / theta**2 * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, V @ rho
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist (6,) = (rho, phi) with se3_exp(se3_log(T)) == T (rotation angle < pi)."""
    R, t = np.asarray(T, dtype=np.float64)[:3, :3], np.asarray(T, dtype=np.float64)[:3, 3]
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos))
    if theta < 1e-9:
        phi = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        K = _hat(phi)
        V_inv = np.eye(3) - 0.5 * K
    else:
        phi = (
            theta
            / (2.0 * np.sin(theta))
            * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        )
        K = _hat(phi)
        a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta**2
        V_inv = np.eye(3) - 0.5 * K + (1.0 - a / (2.0 * b)) / theta**2 * K @ K
    return np.concatenate([V_inv @ t, phi])


class ConstantVelocity:
    """Predicts the pose at a stamp from the last two (stamp, pose) samples, moving at their twist.

    Stamps are seconds (or scan indices when the caller has none); a prediction needs two samples
    with increasing stamps and a later query stamp.
    """

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self._samples: list[tuple[float, np.ndarray]] = []

    def update(self, stamp: float, pose: np.ndarray) -> None:
        """Record the pose (4, 4) estimated at `stamp`."""
        self._samples = (self._samples + [(float(stamp), np.asarray(pose, dtype=np.float64).copy())])[-2:]

    def velocity(self) -> tuple[np.ndarray, float] | None:
        """(twist per second (6,), stamp of the last sample), or None without two samples."""
        if len(self._samples) < 2:
            return None
        (t0, p0), (t1, p1) = self._samples
        if not t1 > t0:
            return None
        return se3_log(inverse_transform(p0) @ p1) / (t1 - t0), t1

    def predict(self, stamp: float) -> np.ndarray | None:
        """The pose (4, 4) expected at `stamp`, or None when there is no usable velocity."""
        vel = self.velocity()
        if vel is None or not float(stamp) > vel[1]:
            return None
        twist, last = vel
        return self._samples[-1][1] @ se3_exp(twist * (float(stamp) - last))
